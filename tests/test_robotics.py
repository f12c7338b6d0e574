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
from plain import DEFS, HEADER, IMAGE_DEF, POSE_DEF  # noqa: E402 (shared with the benchmarks)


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


def _frames(n: int, season: str = "summer") -> list[np.ndarray]:
    pngs = sorted((SAMPLE / season).glob("*.png"))[:n]
    return [cv2.resize(cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR), (64, 32))
            for p in pngs]


def write_bag(folder: Path, n: int = 40, splits: int = 2, encoding: str = "bayer_rggb8",
              season: str = "summer") -> list[np.ndarray]:
    """A ROS 2 bag folder as `ros2 bag record -s mcap` writes it: metadata.yaml and split files, images,
    two pose topics (/odom_a along x, /odom_b twice as fast) and header stamps 0.1 s before the log times."""
    from mcap_ros2.writer import Writer

    folder.mkdir(parents=True)
    images = _frames(n, season)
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
    from mcaplace.outputs.modelfile import read_model

    bag = tmp_path / "bag"
    write_bag(bag, n=60)
    for topic, speed in (("/odom_a", 1.0), ("/odom_b", 2.0)):
        model = tmp_path / f"m{topic[-1]}.mcap"
        r = run_cli("train", bag, "-o", model, "--odometry-topic", topic, "--segment-by", "distance", "-q")
        assert r.code == 0, r.err
        m = read_model(model)
        assert m.reference.sources["odometry_topic"] == topic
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


def test_a_bag_metadata_file_is_read_as_yaml(tmp_path, run_cli):
    """metadata.yaml is YAML (rosbag2 writes it with a YAML emitter: flow lists, quotes and comments are
    its right): the splits it lists are read in its order, however it is written; one that is not YAML is
    bad input naming it."""
    bag = tmp_path / "bag"
    write_bag(bag, n=8, splits=2)
    (bag / "metadata.yaml").write_text("# written by hand\nrosbag2_bagfile_information:\n  version: 8\n"
                                       "  relative_file_paths: ['bag_0.mcap', \"bag_1.mcap\"]  # both\n")
    assert run_cli("convert", bag, "-o", tmp_path / "o.mcap", "-q").code == 0
    with open_recording(tmp_path / "o.mcap") as rec:
        assert len(list(rec.iter_frames())) == 8
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    assert_bad_input(run_cli("convert", bag, "-o", tmp_path / "p.mcap"), "metadata.yaml", "not YAML")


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
def _gist(recording: Path):
    from mcaplace.features import get_conf
    from mcaplace.traverse import load_traverse

    return load_traverse(recording, get_conf("gist"), cache=False)


def _gist_table(recording: Path, path: Path, key: str = "frame_index", dim_cut: int | None = None) -> None:
    t = _gist(recording)
    d = t.descriptors if dim_cut is None else t.descriptors[:, :dim_cut]
    keys = np.arange(len(d)) if key == "frame_index" else t.times
    pq.write_table(pa.table({key: keys, "gist": pa.FixedSizeListArray.from_arrays(pa.array(d.ravel()), d.shape[1])}),
                   path)


@pytest.mark.slow  # over 4 s: run by .ci/run (python -m pytest -m slow)
def test_descriptors_from_a_table_give_the_same_model(tmp_path, run_cli, sample_summer, sample_winter):
    from mcaplace.outputs.modelfile import read_model

    own, table_model = tmp_path / "own.mcap", tmp_path / "table.mcap"
    assert run_cli("train", sample_summer, "-o", own, "--features", "gist", "-q").code == 0
    table = tmp_path / "summer.parquet"
    _gist_table(sample_summer, table)
    assert run_cli("train", sample_summer, "-o", table_model, "--features", "gist", "--descriptors", table, "-q").code == 0
    a, b = read_model(own), read_model(table_model)
    assert b.conf.descriptor == "given" and b.conf.given.name == "gist" and b.conf.given.dim == 512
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


def _with_channel(src: Path, dst: Path, topic: str, encoding: str, schema: tuple[str, str, bytes] | None,
                  messages: list[tuple[int, bytes]]) -> None:
    """A copy of recording `src` with one more channel (schema: name, encoding, data; None: none)."""
    from mcap.writer import Writer

    from mcaplace.io.reader import open_recording

    with open_recording(src) as rec, open(dst, "wb") as f:
        w = Writer(f)
        w.start(*reversed(rec.header()))
        ids: dict = {}
        items = list(rec.iter_messages())
        for sch, ch, _ in items:
            if ch.id not in ids:
                sid = w.register_schema(sch.name, sch.encoding, sch.data) if sch else 0
                ids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
        extra = w.register_channel(topic, encoding, w.register_schema(*schema) if schema else 0)
        merged = [(m.log_time, ids[ch.id], m.data) for _, ch, m in items] + [(t, extra, d) for t, d in messages]
        for log_time, cid, data in sorted(merged, key=lambda x: x[0]):
            w.add_message(cid, log_time, data, log_time)
        for name, meta in rec.metadata().items():
            w.add_metadata(name, meta)
        w.finish()


def _same_model(a: Path, b: Path) -> None:
    from mcaplace.outputs.modelfile import read_model

    x, y = read_model(a), read_model(b)
    for p, q in zip(x.arrays, y.arrays):
        assert np.array_equal(p.support_frames, q.support_frames) and np.allclose(p.dual, q.dual)
    assert np.allclose(x.reference_features, y.reference_features, atol=1e-5)


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_descriptors_from_a_json_channel_give_the_same_model(tmp_path, run_cli, sample_summer):
    t = _gist(sample_summer)
    # A script that described each frame and wrote the result 7 ms after it, with the frame's time inside.
    messages = [(int(log) + 7_000_000, json.dumps({"timestamp": {"sec": int(log) // 10**9, "nsec": int(log) % 10**9},
                                                   "gist": d.tolist(), "norm": [float(np.linalg.norm(d))]}).encode())
                for log, d in zip(t.log_times, t.descriptors)]
    rec = tmp_path / "summer.mcap"
    _with_channel(sample_summer, rec, "/vpr/gist", "json", ("vpr.Gist", "jsonschema", b"{}"), messages)
    own, given = tmp_path / "own.mcap", tmp_path / "given.mcap"
    assert run_cli("train", sample_summer, "-o", own, "--features", "gist", "-q").code == 0
    assert_bad_input(run_cli("train", rec, "-o", given, "--features", "gist", "--descriptor-topic", "/vpr/gist"),
                     "/vpr/gist", "2 arrays of numbers (gist, norm)", "--descriptor-column")
    assert_bad_input(run_cli("train", rec, "-o", given, "--descriptor-topic", "/camera/image/compressed"),
                     "no array of numbers", "not a descriptor channel")
    r = run_cli("train", rec, "-o", given, "--features", "gist", "--descriptor-topic", "/vpr/gist",
                "--descriptor-column", "gist")
    assert r.code == 0, r.err
    assert "matched to the frames by stamp" in r.err
    _same_model(own, given)
    from mcaplace.outputs.modelfile import read_model

    assert (read_model(given).conf.given.name, read_model(given).conf.given.dim) == ("/vpr/gist:gist", 512)
    assert_bad_input(run_cli("train", rec, "-o", tmp_path / "x.mcap", "--descriptor-topic", "/vpr/gist",
                             "--descriptors", tmp_path / "t.parquet"), "--descriptor-topic", "not both")
    # Without their own time (a Float32MultiArray has none), each is the one message after its frame.
    bare = [(log, json.dumps({"gist": json.loads(d)["gist"]}).encode()) for log, d in messages]
    _with_channel(sample_summer, tmp_path / "bare.mcap", "/vpr/gist", "json", ("vpr.Gist", "jsonschema", b"{}"), bare)
    r = run_cli("train", tmp_path / "bare.mcap", "-o", tmp_path / "bare-model.mcap", "--features", "gist",
                "--descriptor-topic", "/vpr/gist")
    assert r.code == 0 and "by the next message" in r.err, r.err
    _same_model(own, tmp_path / "bare-model.mcap")
    # A channel that misses frames is refused, naming how many.
    _with_channel(sample_summer, tmp_path / "short.mcap", "/vpr/gist", "json", ("vpr.Gist", "jsonschema", b"{}"),
                  messages[:250])
    assert_bad_input(run_cli("train", tmp_path / "short.mcap", "-o", tmp_path / "x.mcap", "--descriptor-topic",
                             "/vpr/gist", "--descriptor-column", "gist"), "50 of 300 frames", "/vpr/gist")


DESC_DEF = HEADER + "float32[] values\n" + DEFS


def test_a_ros2_descriptor_channel_without_its_definition(tmp_path, run_cli, sample_summer):
    """A CDR channel whose schema is missing (schema id 0) cannot be decoded: one line, not a traceback."""
    rec = tmp_path / "s.mcap"
    _with_channel(sample_summer, rec, "/vpr/desc", "cdr", None, [(k * 10**9, b"\x00" * 16) for k in range(300)])
    assert_bad_input(run_cli("train", rec, "-o", tmp_path / "m.mcap", "--descriptor-topic", "/vpr/desc"),
                     "/vpr/desc", "without a message definition")


def test_descriptors_from_a_ros2_channel_published_late(tmp_path, run_cli):
    """A node that copies the image's header and publishes 0.8 s later (after the next frame, in a split of
    its own): the stamp says which frame."""
    from mcap_ros2.writer import Writer

    bag = tmp_path / "bag"
    write_bag(bag, n=30, splits=1)
    with open_recording(bag) as rec:
        stamps = rec.message_times("/camera/raw", "header")
    rng = np.random.default_rng(0)
    desc = rng.normal(size=(30, 16)).astype(np.float32)
    with open(bag / "bag_0.mcap", "rb") as f:
        original = f.read()
    extra = tmp_path / "desc.mcap"
    with open(extra, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef("vpr_msgs/msg/Descriptor", DESC_DEF)
        for stamp, d in zip(stamps, desc):
            header = {"stamp": {"sec": int(stamp) // 10**9, "nanosec": int(stamp) % 10**9}, "frame_id": "cam"}
            w.write_message("/vpr/desc", s, {"header": header, "values": d.tolist()},
                            log_time=int(stamp) + 800_000_000, publish_time=int(stamp) + 800_000_000)
        w.finish()
    (bag / "desc_0.mcap").write_bytes(extra.read_bytes())  # a second split holding the descriptors
    (bag / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace(
        "    - bag_0.mcap\n", "    - bag_0.mcap\n    - desc_0.mcap\n"))
    assert (bag / "bag_0.mcap").read_bytes() == original
    model = tmp_path / "m.mcap"
    r = run_cli("train", bag, "-o", model, "--descriptor-topic", "/vpr/desc")
    assert r.code == 0, r.err
    assert "by stamp" in r.err
    from mcaplace.outputs.modelfile import read_model

    m = read_model(model)
    assert (m.conf.given.name, m.conf.given.dim) == ("/vpr/desc:values", 16)
    out = tmp_path / "o.mcap"
    r = run_cli("match", model, bag, "-o", out, "--descriptor-topic", "/vpr/desc", "-q")
    assert r.code == 0, r.err
    with open_recording(out) as rec:
        places = [json.loads(msg.data)["place_frame"] for _, _, msg in rec.iter_messages(["/mcaplace/match"])]
    assert np.mean(np.abs(np.array(places) - np.arange(30)) <= 1) >= 0.9  # self-match on its own descriptors
    assert_bad_input(run_cli("match", model, bag, "-o", tmp_path / "p.mcap"), "--descriptor-topic")


def test_descriptors_from_a_protobuf_channel(tmp_path, run_cli, sample_summer):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    fd = descriptor_pb2.FileDescriptorProto(name="vpr.proto", package="vpr", syntax="proto3",
                                            dependency=["google/protobuf/timestamp.proto"])
    msg = fd.message_type.add(name="Descriptor")
    msg.field.add(name="timestamp", number=1, type=descriptor_pb2.FieldDescriptorProto.TYPE_MESSAGE,
                  type_name=".google.protobuf.Timestamp", label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    msg.field.add(name="values", number=2, type=descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT,
                  label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED)
    files = descriptor_pb2.FileDescriptorSet()
    files.file.add().CopyFrom(fd)  # the dependency listed after its user: read in any order
    timestamp_pb2.DESCRIPTOR.CopyToProto(files.file.add())
    pool = descriptor_pool.DescriptorPool()
    pool.Add(files.file[1])
    pool.Add(files.file[0])
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("vpr.Descriptor"))
    t = _gist(sample_summer)
    messages = []
    for log, d in zip(t.log_times, t.descriptors):
        m = cls(values=d.tolist())
        m.timestamp.seconds, m.timestamp.nanos = int(log) // 10**9, int(log) % 10**9
        messages.append((int(log), m.SerializeToString()))
    rec = tmp_path / "summer.mcap"
    _with_channel(sample_summer, rec, "/vpr/gist", "protobuf",
                  ("vpr.Descriptor", "protobuf", files.SerializeToString()), messages)
    own, given = tmp_path / "own.mcap", tmp_path / "given.mcap"
    assert run_cli("train", sample_summer, "-o", own, "--features", "gist", "-q").code == 0
    r = run_cli("train", rec, "-o", given, "--features", "gist", "--descriptor-topic", "/vpr/gist", "-q")
    assert r.code == 0, r.err
    _same_model(own, given)


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_run_with_a_descriptor_table_per_recording(tmp_path, run_cli, sample_summer, sample_winter):
    for rec, name in ((sample_summer, "summer"), (sample_winter, "winter")):
        _gist_table(rec, tmp_path / f"{name}.parquet")
    out = tmp_path / "out"
    args = ("run", SAMPLE / "summer", SAMPLE / "winter", "-o", out, "--fps", "1", "--tolerance", "2",
            "--features", "gist", "--no-baselines")
    assert_bad_input(run_cli(*args, "--descriptors", tmp_path / "summer.parquet"), "{stem}")
    r = run_cli(*args, "--descriptors", tmp_path / "{stem}.parquet", "-q")
    assert r.code == 0, r.err
    metrics = json.loads((out / "report" / "metrics.json").read_text())["methods"]["mcaplace"]
    assert metrics["recall_at_1"] > 0.6
    assert_bad_input(run_cli(*args, "--descriptors", tmp_path / "{stem}.x.parquet", "-o", tmp_path / "o2"),
                     "summer.x.parquet", "no such descriptor table")


# -- the Python API and locate ------------------------------------------------------------------------------
def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    code = re.search(r"<!-- api-example -->\n```python\n(.*?)```", text, re.S).group(1)
    page = re.search(r"<!-- api-example -->\n```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)
    assert page and page.group(1) == code, "docs/api.md's example differs from the README's"
    assert len(code.strip().splitlines()) <= 12
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "README example", "exec"), namespace)  # as printed: nothing given to it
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
    # Online, as a robot gets it: from no statistics of this query, right within 10 frames and after.
    right = np.array([abs(row["place_frame"] - (100 + k)) <= 2 for k, row in enumerate(rows)])
    assert right[:11].any() and right[10:].mean() >= 0.95, right
    assert all(row["latitude"] is None for row, ok in zip(rows, right) if row["place_frame"] < 0)
    table = run_cli("locate", model, clip / "0120.png").out
    assert "place_frame" in table.splitlines()[0] and "0120.png" in table
    assert_bad_input(run_cli("locate", model, tmp_path / "nothing.png"), "nothing.png")


def _another_place(n: int) -> list[np.ndarray]:
    """Frames of a place no Nordland route shows: a smooth random texture passing sideways, as from a car."""
    rng = np.random.default_rng(0)
    wall = cv2.GaussianBlur(rng.random((64, 4 * n + 64)).astype(np.float32), (0, 0), 3)
    wall = (255 * (wall - wall.min()) / np.ptp(wall)).astype(np.uint8)
    return [cv2.cvtColor(cv2.resize(wall[:, 4 * k:4 * k + 64], (64, 32)), cv2.COLOR_GRAY2BGR) for k in range(n)]


def test_images_of_another_place_are_not_on_the_route(sample_default):
    """Issue #19: a query of a place the reference never saw gets "not on this route" (place -1, with the
    probability of that), online after a few frames and smoothed throughout, while the route's own
    frames keep their places."""
    from mcaplace.api import PlaceRecognizer

    recognizer = PlaceRecognizer.load(sample_default[0])
    other = _another_place(120)
    winter = _frames(300, "winter")
    smoothed, online = recognizer.match(other), recognizer.match(other, online=True)
    assert (smoothed.frame < 0).mean() >= 0.95 and (online.frame[30:] < 0).mean() >= 0.95
    assert ((online.not_on_route >= 0) & (online.not_on_route <= 1)).all() and (online.confidence[online.frame < 0] == 0).all()
    for on in (False, True):
        places = recognizer.match(winter, online=on)
        # (The sample's first summer frames are black: "not on this route" is a fair answer there.)
        assert (places.frame[20:] < 0).mean() < 0.02 and np.mean(np.abs(places.frame - np.arange(300)) <= 2) > 0.9


def test_the_recognizer_keeps_its_options_as_an_estimator_does(tmp_path):
    """scikit-learn's way: the constructor stores, fit checks, get_params / set_params, and save / load
    keep every option that decides the model."""
    from mcaplace.api import PARAMS, PlaceRecognizer
    from mcaplace.options import OptionError

    lazy = PlaceRecognizer(config="paper", sequence_length=5)  # stored as given: checked by fit
    assert lazy.get_params()["sequence_length"] == 5
    with pytest.raises(OptionError, match="--sequence-length: applies to the default recogniser"):
        lazy.fit(descriptors=np.random.default_rng(0).normal(size=(40, 8)))
    with pytest.raises(TypeError, match="unknown option"):
        PlaceRecognizer(scale=(10,))
    params = dict(config="paper", scales=(4, 8), grid="coarse", negatives=3, seed=7, folds=3, firing="platt",
                  pca_components=6)
    recognizer = PlaceRecognizer(**params)
    assert recognizer.set_params(seed=11) is recognizer and recognizer.get_params()["seed"] == 11
    assert set(recognizer.get_params()) == set(PARAMS)
    recognizer.fit(descriptors=np.random.default_rng(1).normal(size=(64, 12)))
    path = recognizer.save(tmp_path / "m.mcap")
    loaded = PlaceRecognizer.load(path)
    keep = {k: v for k, v in recognizer.get_params().items() if k not in ("jobs", "threads")}
    assert {k: v for k, v in loaded.get_params().items() if k in keep} == keep


def test_online_recognition_uses_no_later_frame_and_is_what_step_gives(sample_default):
    """The online recogniser (match --online, live): a frame's answer is the same whether the query goes on
    or stops there, or whatever comes after it; and matching a whole query online is stepping its frames."""
    from mcaplace.api import PlaceRecognizer
    from mcaplace.features import describe
    from mcaplace.recognition.online import OnlineRecogniser

    recognizer = PlaceRecognizer.load(sample_default[0])
    winter = _frames(300, "winter")
    whole = recognizer.match(winter, online=True)
    cut = recognizer.match(winter[:150] + _another_place(90), online=True)
    assert np.array_equal(whole.frame[:150], cut.frame[:150])
    assert np.array_equal(whole.confidence[:150], cut.confidence[:150])
    assert (cut.frame[-30:] < 0).all()  # and the other place is not on the route, once the filter has seen it
    engine = OnlineRecogniser(recognizer.model)
    for k, d in enumerate(describe(winter[:60], recognizer.model.conf)):
        step = engine.step(d, k * 1_000_000_000)
        assert (step.index, step.place, step.confidence) == (k, whole.frame[k], whole.confidence[k])
    assert np.mean(np.abs(whole.frame - np.arange(300)) <= 2) > 0.9
