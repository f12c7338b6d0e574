"""`mcaplace convert` and the I/O layer: what a user relies on, on real frames and made-up inputs."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from conftest import NORDLAND, SAMPLE, assert_bad_input
from mcaplace.io import open_recording
from mcaplace.io.schemas import CompressedImage, json_schema, json_schema_names
from mcaplace.tracks import haversine_path


def messages(path, topic):
    with open_recording(path) as rec:
        return [(m.log_time, m.data) for _, _, m in rec.iter_messages([topic])]


def test_folder_frames_times_and_bytes_pass_through(sample_summer):
    with open_recording(sample_summer) as rec:
        chans = {c.topic: c for c in rec.channels()}
        assert chans["/camera/image/compressed"].schema_name == "foxglove.CompressedImage"
        assert chans["/camera/image/compressed"].schema_encoding == "protobuf"
        assert chans["/gps"].schema_name == "foxglove.LocationFix"
        assert chans["/mcaplace/odometer"].schema_name == "mcaplace.Odometer"
        frames = list(rec.iter_frames())
        meta = rec.metadata()["mcaplace.recording"]
    assert len(frames) == 300
    assert [f.log_time for f in frames] == [i * 1_000_000_000 for i in range(300)]
    for i in (0, 17, 299):  # PNG bytes stored as they are
        assert frames[i].data == (SAMPLE / "summer" / f"{i:04d}.png").read_bytes()
        assert frames[i].format == "png"
    assert frames[5].image.shape == (32, 64)
    assert meta["frame_count"] == "300" and meta["name"] == "nordland-summer"
    assert meta["distance_source"] == "gps"


def test_distance_from_gps_matches_haversine_of_the_route(sample_summer):
    with open(SAMPLE / "gps.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    lat = np.array([float(r["latitude"]) for r in rows])
    lon = np.array([float(r["longitude"]) for r in rows])
    expected = haversine_path(lat, lon)
    odo = [json.loads(d) for _, d in messages(sample_summer, "/mcaplace/odometer")]
    got = np.array([o["distance_m"] for o in odo])
    np.testing.assert_allclose(got, expected, atol=1e-3)
    # The route file's own distance column agrees to a few metres per kilometre.
    route = np.array([float(r["distance_m"]) for r in rows])
    assert abs((route[-1] - route[0]) - got[-1]) < 0.01 * got[-1]
    schema = json_schema("mcaplace.Odometer")
    for o in odo[:5]:
        jsonschema.validate(o, schema)
    with open_recording(sample_summer) as rec:
        d, source = rec.distances(rec.message_times("/camera/image/compressed"))
    np.testing.assert_allclose(d, got)
    assert source == "odometer"


def test_natural_order_and_lossless_other_formats(tmp_path, run_cli):
    folder = tmp_path / "imgs"
    folder.mkdir()
    rng = np.random.default_rng(0)
    images = {}
    for i in (10, 2, 1):
        img = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / f"{i}.bmp"), img)
        images[i] = img
    out = tmp_path / "o.mcap"
    r = run_cli("convert", folder, "-o", out, "--fps", "2", "--start-time", "2024-01-01T00:00:00Z", "-q")
    assert r.code == 0, r.err
    with open_recording(out) as rec:
        frames = list(rec.iter_frames())
    assert [f.format for f in frames] == ["png"] * 3
    for frame, i in zip(frames, (1, 2, 10)):
        np.testing.assert_array_equal(frame.image, images[i])
    t0 = 1704067200 * 10**9
    assert [f.log_time for f in frames] == [t0, t0 + 500_000_000, t0 + 1_000_000_000]


def test_timestamps_csv_by_file_name_every_and_max_frames(tmp_path, run_cli):
    ts = tmp_path / "t.csv"
    ts.write_text("file,time_ns\n" + "".join(f"{i:04d}.png,{1000 + i * 7}\n" for i in range(300)))
    out = tmp_path / "o.mcap"
    r = run_cli("convert", SAMPLE / "winter", "-o", out, "--timestamps", ts, "--every", "3", "--max-frames", "10", "-q")
    assert r.code == 0, r.err
    times = [t for t, _ in messages(out, "/camera/image/compressed")]
    assert times == [1000 + i * 3 * 7 for i in range(10)]


def _write_video(path: Path, n: int, fps: float = 10.0) -> list[np.ndarray]:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48))
    frames = []
    for i in range(n):
        img = np.full((48, 64, 3), (i * 10) % 255, np.uint8)
        cv2.putText(img, str(i), (5, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
        writer.write(img)
        frames.append(img)
    writer.release()
    return frames


def test_video_frames_and_container_times(tmp_path, run_cli):
    video = tmp_path / "v.avi"
    _write_video(video, 20)
    out = tmp_path / "v.mcap"
    assert run_cli("convert", video, "-o", out, "-q").code == 0
    with open_recording(out) as rec:
        frames = list(rec.iter_frames())
    assert len(frames) == 20
    assert frames[0].format == "jpeg"
    np.testing.assert_allclose(np.diff([f.log_time for f in frames]), 100_000_000, atol=1_000_000)
    out2 = tmp_path / "v2.mcap"
    assert run_cli("convert", video, "-o", out2, "--every", "2", "--lossless", "-q").code == 0
    with open_recording(out2) as rec:
        frames2 = list(rec.iter_frames())
    assert len(frames2) == 10 and frames2[0].format == "png"
    np.testing.assert_allclose(np.diff([f.log_time for f in frames2]), 200_000_000, atol=1_000_000)


def _write_ros2_bag(path: Path, n: int = 6, raw: bool = True):
    from mcap_ros2.writer import Writer as Ros2Writer

    image_def = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                 "uint32 step\nuint8[] data\n================================================================================\n"
                 "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
                 "================================================================================\n"
                 "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
    comp_def = image_def.replace("uint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n",
                                 "string format\n")
    string_def = "string data\n"
    images = []
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        s_img = w.register_msgdef("sensor_msgs/msg/Image" if raw else "sensor_msgs/msg/CompressedImage",
                                  image_def if raw else comp_def)
        s_str = w.register_msgdef("std_msgs/msg/String", string_def)
        for i in range(n):
            t = 5_000_000_000 + i * 250_000_000
            img = np.random.default_rng(i).integers(0, 255, (8, 10, 3), dtype=np.uint8)
            images.append(img)
            header = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "cam"}
            if raw:
                msg = {"header": header, "height": 8, "width": 10, "encoding": "rgb8", "is_bigendian": 0,
                       "step": 30, "data": img[:, :, ::-1].tobytes()}  # RGB bytes of a BGR image
            else:
                msg = {"header": header, "format": "png", "data": cv2.imencode(".png", img)[1].tobytes()}
            w.write_message("/cam/image", s_img, msg, log_time=t, publish_time=t)
            w.write_message("/chatter", s_str, {"data": f"hello {i}"}, log_time=t + 1, publish_time=t + 1)
        w.finish()
    return images


@pytest.mark.parametrize("raw", [True, False])
def test_ros2_recording_images_and_pass_through(tmp_path, run_cli, raw):
    bag = tmp_path / "bag.mcap"
    images = _write_ros2_bag(bag, raw=raw)
    out = tmp_path / "o.mcap"
    r = run_cli("convert", bag, "-o", out, "-q")
    assert r.code == 0, r.err
    with open_recording(out) as rec:
        frames = list(rec.iter_frames())
        meta = rec.metadata()["mcaplace.recording"]
    assert len(frames) == 6 and meta["source_image_topic"] == "/cam/image"
    assert [f.log_time for f in frames] == [5_000_000_000 + i * 250_000_000 for i in range(6)]
    for frame, img in zip(frames, images):
        np.testing.assert_array_equal(frame.image, img)
    assert messages(out, "/chatter") == messages(bag, "/chatter")
    # A ROS 2 bag stays one: its profile and its own camera channel, beside mcaplace's (it still replays).
    assert messages(out, "/cam/image") == messages(bag, "/cam/image")
    with open_recording(out) as rec:
        assert rec.header()[1] == "ros2" and rec.image_topic() == "/camera/image/compressed"


def test_foxglove_raw_image_json_input(tmp_path, run_cli):
    import base64

    from mcaplace.io.writer import RecordingWriter

    src = tmp_path / "raw.mcap"
    img = np.arange(6 * 5, dtype=np.uint8).reshape(6, 5)
    with RecordingWriter(src) as w:
        sid = w._schema("foxglove.RawImage", "jsonschema", b"{}")
        w._channel("/raw", "json", sid, {})
        for i in range(3):
            w.write("/raw", i + 1, {"width": 5, "height": 6, "encoding": "mono8", "step": 5,
                                     "data": base64.b64encode(img.tobytes()).decode()})
    out = tmp_path / "o.mcap"
    assert run_cli("convert", src, "-o", out, "-q").code == 0
    with open_recording(out) as rec:
        frames = list(rec.iter_frames())
    assert len(frames) == 3
    np.testing.assert_array_equal(frames[0].image, img)


def test_odometry_by_time_interpolated_to_frames(tmp_path, run_cli):
    odo = tmp_path / "odo.csv"
    # 1 m/s along x, sampled every 2 s; frames at 1 Hz get every metre.
    odo.write_text("time,x,y,yaw\n" + "".join(f"{t},{t},0,0\n" for t in range(0, 20, 2)))
    out = tmp_path / "o.mcap"
    r = run_cli("convert", SAMPLE / "summer", "-o", out, "--odometry", odo, "--max-frames", "15", "-q")
    assert r.code == 0, r.err
    d = [json.loads(x)["distance_m"] for _, x in messages(out, "/mcaplace/odometer")]
    np.testing.assert_allclose(d, np.arange(15.0), atol=1e-6)
    with open_recording(out) as rec:
        chans = {c.topic: c.schema_name for c in rec.channels()}
    assert chans["/odom/pose"] == "foxglove.PoseInFrame" and chans["/tf"] == "foxglove.FrameTransform"
    assert len(messages(out, "/odom/pose")) == 8  # rows at t = 0..14 s


def test_info_on_any_mcap(tmp_path, run_cli, sample_summer):
    r = run_cli("info", sample_summer, "--json")
    assert r.code == 0
    info = json.loads(r.out)
    counts = {c["topic"]: c["message_count"] for c in info["channels"]}
    assert counts == {"/camera/image/compressed": 300, "/gps": 300, "/mcaplace/odometer": 300}
    assert info["duration_s"] == pytest.approx(299.0)
    assert "mcaplace.recording" in info["metadata"]
    bag = tmp_path / "bag.mcap"
    _write_ros2_bag(bag)
    r = run_cli("info", bag)
    assert r.code == 0 and "sensor_msgs/msg/Image" in r.out and "/chatter" in r.out


def test_json_schemas_are_valid():
    assert "mcaplace.Odometer" in json_schema_names()
    for name in json_schema_names():
        schema = json_schema(name)
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["title"] == name and isinstance(schema["x-mcaplace-version"], int)


# -- bad input ------------------------------------------------------------------------------------------
def test_bad_sources(tmp_path, run_cli):
    out = tmp_path / "o.mcap"
    assert_bad_input(run_cli("convert", tmp_path / "nope", "-o", out), "nope", "no such")
    (tmp_path / "empty").mkdir()
    assert_bad_input(run_cli("convert", tmp_path / "empty", "-o", out), "empty", "no images")
    bad = tmp_path / "bad"
    shutil.copytree(SAMPLE / "summer", bad)
    (bad / "0003.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    assert_bad_input(run_cli("convert", bad, "-o", out), "0003.png", "unreadable")
    assert not out.exists()
    r = run_cli("convert", bad, "-o", out, "--skip-bad")
    assert r.code == 0 and "skipped 1" in r.err
    with open_recording(out) as rec:
        assert len(list(rec.iter_frames())) == 299
    assert_bad_input(run_cli("convert", bad, "-o", out), "o.mcap", "exists", "--overwrite")
    assert not list(tmp_path.glob(".o.mcap*")), "no temporary file left behind"


def test_bad_videos(tmp_path, run_cli):
    out = tmp_path / "o.mcap"
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    assert_bad_input(run_cli("convert", empty, "-o", out), "empty.mp4")
    video = tmp_path / "v.avi"
    _write_video(video, 60)
    data = video.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    r = run_cli("convert", cut, "-o", out)
    assert_bad_input(r, "cut.avi")
    assert not out.exists()


@pytest.mark.parametrize("content,words", [
    ("frame,y\n0,1\n", ["missing column 'x'"]),
    ("x,y\n0,1\n", ["missing key column"]),
    ("frame,x,y\n0,1,abc\n", ["line 2", "cannot parse"]),
    ("time,x,y\n5,0,0\n3,1,1\n", ["line 3", "backwards"]),
])
def test_bad_odometry_csv(tmp_path, run_cli, content, words):
    odo = tmp_path / "odo.csv"
    odo.write_text(content)
    out = tmp_path / "o.mcap"
    assert_bad_input(run_cli("convert", SAMPLE / "summer", "-o", out, "--odometry", odo), "odo.csv", *words)
    assert not out.exists()


def test_bad_timestamps(tmp_path, run_cli):
    ts = tmp_path / "t.csv"
    ts.write_text("frame,time\n0,5\n1,4\n")
    assert_bad_input(run_cli("convert", SAMPLE / "summer", "-o", tmp_path / "o.mcap", "--timestamps", ts),
                     "t.csv", "backwards")
    ts.write_text("frame,time\n0,5\n1,6\n")
    assert_bad_input(run_cli("convert", SAMPLE / "summer", "-o", tmp_path / "o.mcap", "--timestamps", ts),
                     "t.csv", "no time for frame 2")


def test_mcap_topic_problems(tmp_path, run_cli, sample_summer):
    out = tmp_path / "o.mcap"
    # No image topic: a recording of strings only.
    from mcaplace.io.writer import RecordingWriter
    plain = tmp_path / "plain.mcap"
    with RecordingWriter(plain) as w:
        sid = w._schema("x.Text", "jsonschema", b"{}")
        w._channel("/text", "json", sid, {})
        w.write("/text", 1, {"a": 1})
    assert_bad_input(run_cli("convert", plain, "-o", out), "plain.mcap", "no image topic")
    # Several image topics and no --topic.
    two = tmp_path / "two.mcap"
    with open_recording(sample_summer) as rec, RecordingWriter(two) as w:
        w.copy_channels(rec)
        w.protobuf_channel("/camera2", CompressedImage)
        w.write("/camera2", 1, CompressedImage(data=b"", format="png"))
    assert_bad_input(run_cli("convert", two, "-o", out), "two.mcap", "several image topics", "--topic")
    assert run_cli("convert", two, "-o", out, "--topic", "/camera/image/compressed", "-q").code == 0
    assert_bad_input(run_cli("convert", two, "-o", tmp_path / "p.mcap", "--topic", "/nope"), "no topic '/nope'")


def test_truncated_mcap_is_read_up_to_the_damage(tmp_path, run_cli, sample_summer):
    data = sample_summer.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "o.mcap"
    r = run_cli("convert", cut, "-o", out)
    assert r.code == 0
    assert "cut.mcap" in r.err and "truncated" in r.err
    with open_recording(out) as rec:
        n = len(list(rec.iter_frames()))
    assert 50 < n < 300
    cut.write_bytes(data[:20])
    assert_bad_input(run_cli("convert", cut, "-o", tmp_path / "p.mcap"), "cut.mcap")
    notmcap = tmp_path / "x.mcap"
    notmcap.write_bytes(b"hello world, not an mcap")
    assert_bad_input(run_cli("info", notmcap), "x.mcap", "not an MCAP")


def test_cli_bad_input_has_no_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mcaplace", "convert", str(tmp_path / "missing"), "-o",
                        str(tmp_path / "o.mcap")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr


@pytest.mark.slow
@pytest.mark.skipif(not NORDLAND.is_dir(), reason="../shared Nordland data not present")
def test_full_nordland_route_gps_converts_as_it_is(tmp_path, run_cli):
    out = tmp_path / "summer.mcap"
    r = run_cli("convert", NORDLAND / "summer", "-o", out, "--gps", NORDLAND / "gps" / "route_approx.csv", "-q")
    assert r.code == 0, r.err
    with open(NORDLAND / "gps" / "route_approx.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open_recording(out) as rec:
        counts = {c.topic: c.message_count for c in rec.channels()}
        d = [json.loads(m.data)["distance_m"] for _, _, m in rec.iter_messages(["/mcaplace/odometer"])]
    fixes = sum(1 for r in rows if r["latitude"])
    assert counts["/camera/image/compressed"] == 3576 and counts["/gps"] == fixes
    assert d[0] == 0.0 and np.all(np.diff(d) >= 0)
    route = [float(r["distance_m"]) for r in rows if r["distance_m"]]
    assert abs(d[-1] - (route[-1] - route[0])) < 0.02 * d[-1]


def test_a_gps_time_beyond_any_clock_is_bad_input(tmp_path, run_cli):
    """A time of 1e300 s in a GPS table is a line of bad input, not an overflow (issue #35)."""
    from conftest import SAMPLE, assert_bad_input

    gps = tmp_path / "g.csv"
    gps.write_text("time,latitude,longitude\n0,65.0,13.0\n1e300,65.1,13.1\n")
    assert_bad_input(run_cli("convert", SAMPLE / "summer", "-o", tmp_path / "o.mcap", "--gps", gps), "g.csv",
                     "line 3", "outside 1970 to 2262")
