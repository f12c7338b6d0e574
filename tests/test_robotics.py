"""Fits the robotics stack (issue #15): ROS 2 bag folders, outputs that still replay, topic and clock choices,
more image encodings, descriptors made elsewhere, the Python API, `locate`."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from conftest import SAMPLE, assert_bad_input
from mcaplace.io import open_recording

ROOT = Path(__file__).resolve().parents[1]
HEADER = ("std_msgs/Header header\n")
DEFS = ("================================================================================\nMSG: std_msgs/Header\n"
        "builtin_interfaces/Time stamp\nstring frame_id\n"
        "================================================================================\nMSG: builtin_interfaces/Time\n"
        "int32 sec\nuint32 nanosec\n")
IMAGE_DEF = HEADER + "uint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n" + DEFS
POSE_DEF = (HEADER + "geometry_msgs/Pose pose\n" + DEFS
            + "================================================================================\nMSG: geometry_msgs/Pose\n"
              "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
              "================================================================================\nMSG: geometry_msgs/Point\n"
              "float64 x\nfloat64 y\nfloat64 z\n"
              "================================================================================\nMSG: geometry_msgs/Quaternion\n"
              "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n")


def _mosaic(bgr: np.ndarray) -> np.ndarray:
    """An RGGB Bayer mosaic of a BGR image."""
    m = np.zeros(bgr.shape[:2], np.uint8)
    m[0::2, 0::2], m[0::2, 1::2] = bgr[0::2, 0::2, 2], bgr[0::2, 1::2, 1]
    m[1::2, 0::2], m[1::2, 1::2] = bgr[1::2, 0::2, 1], bgr[1::2, 1::2, 0]
    return m


def _uyvy(bgr: np.ndarray) -> np.ndarray:
    yuv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV)
    h, w = bgr.shape[:2]
    out = np.empty((h, w, 2), np.uint8)
    out[:, 0::2, 0] = yuv[:, :, 1].reshape(h, w // 2, 2).mean(axis=2)
    out[:, 1::2, 0] = yuv[:, :, 2].reshape(h, w // 2, 2).mean(axis=2)
    out[:, :, 1] = yuv[:, :, 0]
    return out


def _gray(image: np.ndarray) -> np.ndarray:
    return (image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)).astype(int)


def _frames(n: int) -> list[np.ndarray]:
    pngs = sorted((SAMPLE / "summer").glob("*.png"))[:n]
    return [cv2.resize(cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR), (64, 32))
            for p in pngs]


def write_bag(folder: Path, n: int = 40, splits: int = 2, encoding: str = "bayer_rggb8") -> list[np.ndarray]:
    """A ROS 2 bag folder as `ros2 bag record -s mcap` writes it: metadata.yaml and split files, images,
    two pose topics (/odom_a along x, /odom_b twice as fast) and header stamps 0.1 s before the log times."""
    from mcap_ros2.writer import Writer

    folder.mkdir()
    images = _frames(n)
    names = [f"bag_{k}.mcap" for k in range(splits)]
    per = -(-n // splits)
    for k, name in enumerate(names):
        with open(folder / name, "wb") as f:
            w = Writer(f)
            s_img, s_pose = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_DEF), \
                w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_DEF)
            for i in range(k * per, min(n, (k + 1) * per)):
                log = 10_000_000_000 + i * 500_000_000
                stamp = log - 100_000_000
                header = {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9}, "frame_id": "cam"}
                data = _mosaic(images[i]) if encoding.startswith("bayer") else _uyvy(images[i])
                step = 64 * (1 if encoding.startswith("bayer") else 2)
                w.write_message("/camera/raw", s_img, {"header": header, "height": 32, "width": 64, "encoding": encoding,
                                                       "is_bigendian": 0, "step": step, "data": data.tobytes()},
                                log_time=log, publish_time=log)
                for topic, speed in (("/odom_a", 1.0), ("/odom_b", 2.0)):
                    pose = {"position": {"x": speed * i, "y": 0.0, "z": 0.0},
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
                    w.write_message(topic, s_pose, {"header": {**header, "frame_id": "odom"}, "pose": pose},
                                    log_time=log + 1, publish_time=log + 1)
            w.finish()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n"
                                          "  relative_file_paths:\n" + "".join(f"    - {n}\n" for n in names)
                                          + "  duration:\n    nanoseconds: 1\n")
    return images


def test_a_split_bag_folder_is_one_recording_and_stays_a_ros2_bag(tmp_path, run_cli):
    bag = tmp_path / "bag"
    images = write_bag(bag)
    out = tmp_path / "out.mcap"
    r = run_cli("convert", bag, "-o", out, "--odometry-topic", "/odom_b", "--time", "header")
    assert r.code == 0, r.err
    with open_recording(out) as rec:
        frames = list(rec.iter_frames())
        meta = rec.metadata()["mcaplace.recording"]
        topics = set(rec.topics())
        assert rec.header()[1] == "ros2"
    assert len(frames) == 40
    assert [f.log_time for f in frames] == [9_900_000_000 + i * 500_000_000 for i in range(40)]  # header stamps
    assert meta["time"] == "header" and meta["odometry_topic"] == "/odom_b"
    assert {"/camera/raw", "/odom_a", "/odom_b", "/camera/image/compressed"} <= topics  # the bag's own, beside
    for frame, image in zip(frames[2:5], images[2:5]):  # Bayer demosaicked
        assert np.abs(_gray(frame.image) - _gray(image)).mean() < 12
    info = run_cli("info", out).out
    assert "profile 'ros2'" in info and "/odom_b" in info and "/camera/raw" in info


def test_training_on_a_bag_folder_follows_the_chosen_odometry(tmp_path, run_cli):
    from mcaplace.io.modelfile import read_model

    bag = tmp_path / "bag"
    write_bag(bag, n=60)
    for topic, speed in (("/odom_a", 1.0), ("/odom_b", 2.0)):
        model = tmp_path / f"m{topic[-1]}.mcap"
        r = run_cli("train", bag, "-o", model, "--odometry-topic", topic, "--segment-by", "distance", "-q")
        assert r.code == 0, r.err
        m = read_model(model)
        assert m.reference["sources"]["odometry_topic"] == topic
        assert np.isclose(m.reference_distances[-1], speed * 59, atol=0.5)
    assert_bad_input(run_cli("train", bag, "-o", tmp_path / "x.mcap", "--odometry-topic", "/nowhere"),
                     "no odometry topic", "/odom_a")


def test_missing_and_damaged_splits(tmp_path, run_cli):
    bag = tmp_path / "bag"
    write_bag(bag)
    broken = tmp_path / "broken"
    broken.mkdir()
    for p in bag.iterdir():
        (broken / p.name).write_bytes(p.read_bytes())
    (broken / "bag_1.mcap").unlink()
    assert_bad_input(run_cli("convert", broken, "-o", tmp_path / "o.mcap"), "bag_1.mcap", "missing")
    data = (bag / "bag_1.mcap").read_bytes()
    (broken / "bag_1.mcap").write_bytes(data[: len(data) // 2])
    r = run_cli("convert", broken, "-o", tmp_path / "o.mcap")
    assert r.code == 0 and "bag_1.mcap" in r.err and "damaged" in r.err  # a warning that names what was read


@pytest.mark.parametrize("encoding", ["yuv422", "uyvy"])
def test_yuv_images(tmp_path, run_cli, encoding):
    bag = tmp_path / "bag"
    images = write_bag(bag, n=6, splits=1, encoding=encoding)
    out = tmp_path / "o.mcap"
    assert run_cli("convert", bag, "-o", out, "-q").code == 0
    with open_recording(out) as rec:
        frames = list(rec.iter_frames())
    assert np.abs(_gray(frames[3].image) - _gray(images[3])).mean() < 8


def test_an_unknown_encoding_is_named(tmp_path, run_cli):
    bag = tmp_path / "bag"
    write_bag(bag, n=4, splits=1, encoding="nv21")
    assert_bad_input(run_cli("convert", bag, "-o", tmp_path / "o.mcap"), "nv21", "unsupported raw image encoding")


# -- descriptors made elsewhere -----------------------------------------------------------------------------
def _gist_table(recording: Path, path: Path, key: str = "frame_index", dim_cut: int | None = None) -> None:
    from mcaplace.features import get_conf
    from mcaplace.stages.features import load_traverse

    t = load_traverse(recording, get_conf("gist"), cache=False)
    d = t.descriptors if dim_cut is None else t.descriptors[:, :dim_cut]
    keys = np.arange(len(d)) if key == "frame_index" else t.times
    pq.write_table(pa.table({key: keys, "gist": pa.FixedSizeListArray.from_arrays(pa.array(d.ravel()), d.shape[1])}),
                   path)


def test_descriptors_from_a_table_give_the_same_model(tmp_path, run_cli, sample_summer, sample_winter):
    from mcaplace.io.modelfile import read_model

    own, table_model = tmp_path / "own.mcap", tmp_path / "table.mcap"
    assert run_cli("train", sample_summer, "-o", own, "--features", "gist", "-q").code == 0
    table = tmp_path / "summer.parquet"
    _gist_table(sample_summer, table)
    assert run_cli("train", sample_summer, "-o", table_model, "--features", "gist", "--descriptors", table, "-q").code == 0
    a, b = read_model(own), read_model(table_model)
    assert b.conf["descriptor"] == "given" and b.conf["given"]["name"] == "gist" and b.conf["given"]["dim"] == 512
    for x, y in zip(a.arrays, b.arrays):
        assert np.array_equal(x.support_frames, y.support_frames) and np.allclose(x.dual, y.dual)
    assert np.allclose(a.reference_features, b.reference_features, atol=1e-5)
    # The query: by time this once; refused without descriptors, or with others.
    query = tmp_path / "winter.arrow"
    _gist_table(sample_winter, tmp_path / "w.parquet", key="time_ns")
    pq.write_table(pq.read_table(tmp_path / "w.parquet"), query)  # Parquet under another name reads too
    out = tmp_path / "x.mcap"
    assert run_cli("match", table_model, sample_winter, "-o", out, "--descriptors", query, "-q").code == 0
    assert_bad_input(run_cli("match", table_model, sample_winter, "-o", tmp_path / "y.mcap"), "gist", "--descriptors")
    short = tmp_path / "short.parquet"
    _gist_table(sample_winter, short, dim_cut=100)
    assert_bad_input(run_cli("match", table_model, sample_winter, "-o", tmp_path / "y.mcap", "--descriptors", short),
                     "dimension 100", "512")


# -- the Python API and locate ------------------------------------------------------------------------------
def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    code = re.search(r"<!-- api-example -->\n```python\n(.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 12
    monkeypatch.chdir(tmp_path)
    namespace = {"SAMPLE": SAMPLE}
    exec(compile(code, "README example", "exec"), namespace)
    places = namespace["places"]
    assert len(places) == 300 and np.mean(np.abs(places.frame - np.arange(300)) <= 2) > 0.9
    assert (tmp_path / "model.mcap").is_file()


def test_locate_prints_places(tmp_path, run_cli, sample_default):
    model, _ = sample_default
    clip = tmp_path / "clip"
    clip.mkdir()
    for p in sorted((SAMPLE / "winter").glob("*.png"))[100:140]:
        (clip / p.name).write_bytes(p.read_bytes())
    r = run_cli("locate", model, clip, "--json")
    assert r.code == 0, r.err
    rows = json.loads(r.out)
    assert len(rows) == 40 and {"place_frame", "time", "latitude", "longitude", "confidence"} <= set(rows[0])
    assert np.mean([abs(row["place_frame"] - (100 + k)) <= 2 for k, row in enumerate(rows)]) >= 0.9
    table = run_cli("locate", model, clip / "0120.png").out
    assert "place_frame" in table.splitlines()[0] and "0120.png" in table
    assert_bad_input(run_cli("locate", model, tmp_path / "nothing.png"), "nothing.png")
