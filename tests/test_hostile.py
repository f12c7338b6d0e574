"""A hostile world (issue #21): scripted cases, each with the exit status and the words its one-line error
must have. Cases run the real command line in a subprocess (time-limited; in-process where a case only reads a
crafted file, to keep the suite fast), and nothing they were given may change. Cases that need a privilege this machine lacks (mounting a full or read-only file system) skip.

The counts are in docs/reliability.md: `python -m pytest tests/test_hostile.py
-m 'slow or not slow' -q`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import SAMPLE, assert_bad_input

TIMEOUT = 120


def mcaplace(*args, cwd=None, timeout=TIMEOUT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mcaplace", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def refused(r: subprocess.CompletedProcess, *words: str) -> None:
    """Exit 2, one error line on stderr (beside the log's info lines), no traceback, the words in it."""
    err = r.stderr.strip()
    assert r.returncode == 2, (r.returncode, err)
    errors = [line for line in err.splitlines() if line.startswith("mcaplace: error:")]
    assert len(errors) == 1 and "Traceback" not in err and "internal error" not in err, err
    err = errors[0]
    for w in words:
        assert w in err, (w, err)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """40 real Nordland frames."""
    d = tmp_path_factory.mktemp("frames") / "summer"
    d.mkdir()
    for p in sorted((SAMPLE / "summer").glob("*.png"))[:40]:
        shutil.copyfile(p, d / p.name)
    return d


@pytest.fixture(scope="module")
def recording(folder, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "s.mcap"
    assert mcaplace("convert", folder, "-o", out, "--fps", "1", "-q").returncode == 0
    return out


@pytest.fixture(scope="module")
def model(recording, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m.mcap"
    assert mcaplace("train", recording, "-o", out, "-q").returncode == 0
    return out


def _crafted_model(model: Path, dst: Path, change) -> Path:
    """The model with its description changed by `change(description) -> text`."""
    from mcaplace.io import open_recording
    from mcaplace.io.writer import RecordingWriter

    with open_recording(model) as rec:
        att = {a.name: a.data for a in rec.attachments()}
    with RecordingWriter(dst) as w:
        w.attach("model.json", "application/json", change(json.loads(att["model.json"])).encode())
        w.attach("arrays.npz", "application/x-npz", att["arrays.npz"])
    return dst


SLOW = pytest.mark.slow  # cases beyond the few the default run keeps of a kind: run by .ci/run


# -- 5. outputs inside inputs, 6. special files -----------------------------------------------------------------
@pytest.mark.slow  # end to end, near 3 s: run by .ci/run (python -m pytest -m slow)
def test_an_output_inside_the_folder_being_read(folder, tmp_path):
    before = sorted(p.name for p in folder.iterdir())
    refused(mcaplace("convert", folder, "-o", folder / "out.mcap"), "inside the input folder")
    refused(mcaplace("run", folder, folder, "-o", folder / "out"), "inside the input folder")
    assert sorted(p.name for p in folder.iterdir()) == before


def test_a_device_is_never_an_output(folder):
    refused(mcaplace("convert", folder, "-o", "/dev/null", "--overwrite"), "neither a regular file nor a folder")
    assert Path("/dev/null").is_char_device()


def test_a_pipe_nobody_writes_to_does_not_hang(tmp_path):
    pipe = tmp_path / "pipe.mcap"
    os.mkfifo(pipe)
    for command in (["info", pipe], ["train", pipe, "-o", tmp_path / "m.mcap"]):
        refused(mcaplace(*command, timeout=30), "pipe.mcap", "neither a regular file nor a folder")


# -- 10. options beyond what the machine or the library takes ------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["train", "{rec}", "-o", "{tmp}/m.mcap", "--seed", "4294967296"], "--seed: must be at most 4294967295"),
    (["train", "{rec}", "-o", "{tmp}/m.mcap", "--jobs", "10000"], "--jobs: must be at most 128"),
    (["batch", "{tmp}/m.toml", "-o", "{tmp}/b", "--workers", "1024"], "--workers: must be at most 128"),
    (["batch", "{tmp}/m.toml", "-o", "{tmp}/b", "--worker-timeout", "1e308"], "--worker-timeout: must be at most"),
])
def test_options_out_of_range(recording, tmp_path, args, words):
    (tmp_path / "m.toml").write_text(f'[[route]]\nname = "a"\nreference = "{recording}"\nqueries = ["{recording}"]\n')
    refused(mcaplace(*[a.format(rec=recording, tmp=tmp_path) for a in args]), words)
    assert not (tmp_path / "b").exists() and not (tmp_path / "m.mcap").exists()


# -- 2. bombs and crafted sizes --------------------------------------------------------------------------------
def test_an_image_claiming_ten_billion_pixels(folder, tmp_path):
    bomb = tmp_path / "frames"
    shutil.copytree(folder, bomb)
    data = bytearray((bomb / "0010.png").read_bytes())
    data[16:24] = (100000).to_bytes(4, "big") * 2  # the IHDR's width and height
    (bomb / "0010.png").write_bytes(bytes(data))
    refused(mcaplace("convert", bomb, "-o", tmp_path / "x.mcap"), "0010.png", "100000 x 100000")
    r = mcaplace("convert", bomb, "-o", tmp_path / "x.mcap", "--skip-bad", "-q")
    assert r.returncode == 0 and "skipped 1" in r.stderr


def test_images_too_large_to_be_frames(folder, tmp_path, run_cli):
    """Issue #35 item 16: a sparse file of 5 GiB named .png is refused from its size, never read; a 16-bit
    RGBA PNG under the pixel limit but of 800 MB decoded is refused from its header, never decoded."""
    import cv2

    sparse = tmp_path / "sparse"
    shutil.copytree(folder, sparse)
    with open(sparse / "0010.png", "r+b") as f:
        f.truncate(5 << 30)  # no blocks on disk: a read would take 5 GiB of memory
    assert_bad_input(run_cli("convert", sparse, "-o", tmp_path / "x.mcap"), "0010.png", "5368709120 bytes")
    deep = tmp_path / "deep"
    shutil.copytree(folder, deep)
    ok, png = cv2.imencode(".png", np.zeros((4, 4, 4), np.uint16))
    data = bytearray(png.tobytes())
    assert data[24:26] == bytes([16, 6])  # 16 bits a sample, RGBA
    data[16:24] = (10000).to_bytes(4, "big") * 2  # 10^8 pixels: under 2^27, but 8 bytes each
    (deep / "0010.png").write_bytes(bytes(data))
    assert_bad_input(run_cli("convert", deep, "-o", tmp_path / "x.mcap"), "0010.png", "800000000 bytes decoded")


@pytest.mark.parametrize("name, change, words", [
    ("infinity", lambda d: json.dumps(d).replace('"C": 1.0', '"C": Infinity', 1), "Infinity"),
    ("huge-preprocessing", lambda d: json.dumps({**d, "conf": {**d["conf"], "preprocess": {
        **d["conf"]["preprocess"], "size": [100000, 100000]}}}), "100000 x 100000"),
    ("size-against-dimension", lambda d: json.dumps({**d, "conf": {**d["conf"], "preprocess": {
        **d["conf"]["preprocess"], "size": [32, 16]}}}), "not the 32 x 16"),
    ("nested", lambda d: "[" * 100000 + "]" * 100000, "refused model"),
])
def test_crafted_model_descriptions(model, recording, tmp_path, name, change, words):
    bad = _crafted_model(model, tmp_path / f"{name}.mcap", change)
    refused(mcaplace("match", bad, recording, "-o", tmp_path / "x.mcap"), f"{name}.mcap", words)
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("name, change, words", [
    ("gist-of-2048", lambda d: {**d, "conf": {**d["conf"], "descriptor": "gist", "preprocess": {
        **d["conf"]["preprocess"], "size": [2048, 2048]}}}, "outside 8 to 512"),
    pytest.param("gist-of-1", lambda d: {**d, "conf": {**d["conf"], "descriptor": "gist", "preprocess": {
        **d["conf"]["preprocess"], "size": [1, 1]}}}, "outside 8 to 512", marks=SLOW),
    pytest.param("size-in-words", lambda d: {**d, "conf": {**d["conf"], "preprocess": {
        **d["conf"]["preprocess"], "size": ["64", "48"]}}}, "not two whole numbers", marks=SLOW),
    pytest.param("gist-of-raw-pixels", lambda d: {**d, "conf": {**d["conf"], "descriptor": "gist"}},
                 "not GIST's 512", marks=SLOW),
    pytest.param("unknown-descriptor", lambda d: {**d, "conf": {**d["conf"], "descriptor": "sift"}}, "'sift' is none of", marks=SLOW),
    pytest.param("unknown-interpolation", lambda d: {**d, "conf": {**d["conf"], "preprocess": {
        **d["conf"]["preprocess"], "interpolation": "lanczos9"}}}, "no known interpolation", marks=SLOW),
    ("unknown-scaling", lambda d: {**d, "conf": {**d["conf"], "scaling": "log"}}, "scaling must be one of"),
    pytest.param("given-of-another-size", lambda d: {**d, "conf": {**d["conf"], "descriptor": "given", "given": {
        "name": "net", "dim": 7, "hash": ""}}}, "given descriptors are declared 7-D", marks=SLOW),
    ("million-scales", lambda d: {**d, "scales": [1] * 1_500_000, "support_vectors": [0] * 1_500_000},
     "1500000 scales (at most 256)"),
    pytest.param("10^12-candidates", lambda d: {**d, "params": {**d["params"], "track": {**d["params"]["track"],
                                                                              "candidates": 10**12}}}, "at most 1024", marks=SLOW),
    pytest.param("no-reference", lambda d: {k: v for k, v in d.items() if k != "reference"}, "incomplete", marks=SLOW),
    ("an-extra-array", lambda d: {**d, "arrays": {**d["arrays"], "bomb": {"dtype": "float64", "shape": [700_000_000]}}},
     "do not match its description: bomb"),
])
def test_model_descriptions_beyond_their_kind(model, recording, tmp_path, run_cli, name, change, words):
    """Issue #35 items 9 and 14: what a model may hold follows from its own kind and counts, checked before
    an array is read (a declared 5 GB array, a million scales) or a frame described (a GIST of 2048 pixels a
    side)."""
    bad = _crafted_model(model, tmp_path / f"{name}.mcap", lambda d: json.dumps(change(d)))
    assert_bad_input(run_cli("match", bad, recording, "-o", tmp_path / "x.mcap"), f"{name}.mcap", words)
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("array, value, words", [
    ("scale0_dual", 1e308, "scale0_dual holds values beyond +-1e+15"),
    ("pca_components", 1e300, "pca_components holds values beyond +-1e+15"),
    pytest.param("scale_width", 1e-300, "widths below 1e-12", marks=SLOW),
])
def test_model_values_that_would_overflow(model, recording, tmp_path, run_cli, array, value, words):
    """Issue #35 item 14: finite values no fit gives (a dual of 1e308, a width of 1e-300) refuse the model
    in one line, instead of overflowing in the arithmetic (ZeroDivisionError, inf scores)."""
    from mcaplace.io import open_recording
    from mcaplace.io.arrays import npz_bytes, read_npz

    with open_recording(model) as rec:
        z = read_npz(next(a.data for a in rec.attachments() if a.name == "arrays.npz"), 1 << 30)
    z[array] = np.full_like(z[array], value)
    bad = _with_attachment(model, tmp_path / "overflow.mcap", "arrays.npz", npz_bytes(z))
    assert_bad_input(run_cli("match", bad, recording, "-o", tmp_path / "x.mcap"), "overflow.mcap", words)


def _archive_with(original: bytes, extra: dict[str, int], replace: bool = False) -> bytes:
    """An .npz: `original`'s members (left out where `replace` and named in `extra`), then `extra`'s members
    of zeros, deflated ({name: MiB})."""
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(original)) as src, zipfile.ZipFile(out, "w") as dst:
        for m in src.infolist():
            if not (replace and m.filename[:-4] in extra):
                dst.writestr(m, src.read(m))
        for name, mib in extra.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.zeros(mib << 17), allow_pickle=False)
            dst.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0)), buffer.getvalue(),
                         compress_type=zipfile.ZIP_DEFLATED, compresslevel=9)
    return out.getvalue()


def _with_attachment(src: Path, dst: Path, name: str, data: bytes, messages=None) -> Path:
    """`src` with its attachment `name` replaced by `data` and, with `messages(topic, data) -> data`, its
    messages' bytes changed."""
    from mcaplace.io import open_recording
    from mcaplace.io.writer import RecordingWriter

    with open_recording(src) as rec, RecordingWriter(dst) as out:
        for schema, channel, message in rec.iter_messages():
            if messages is not None:
                message = dataclasses.replace(message, data=messages(channel.topic, message.data))
            out.copy_message(schema, channel, message)
        for a in rec.attachments():
            out.attach(a.name, a.media_type, data if a.name == name else a.data, a.log_time)
        for key, value in rec.metadata().items():
            out.add_metadata(key, value)
    return dst


@pytest.fixture(scope="module")
def matches(model, recording, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("matches") / "matches.mcap"
    assert mcaplace("match", model, recording, "-o", out, "-q").returncode == 0
    return out


def test_an_archive_member_that_would_expand_a_thousandfold(model, recording, matches, tmp_path, run_cli):
    """Issue #35 item 9: a model or a matches file whose arrays.npz / scores.npz holds 64 MiB of deflated
    zeros (a few hundred kB in the file): refused from the archive's directory, before a byte of it is
    decompressed, whether the member is declared or not."""
    from mcaplace.io import open_recording

    with open_recording(model) as rec:
        arrays = next(a.data for a in rec.attachments() if a.name == "arrays.npz")
    undeclared = _with_attachment(model, tmp_path / "undeclared.mcap", "arrays.npz", _archive_with(arrays, {"bomb": 64}))
    assert_bad_input(run_cli("match", undeclared, recording, "-o", tmp_path / "x.mcap"), "undeclared.mcap", "would expand")
    with open_recording(matches) as rec:
        scores = next(a.data for a in rec.attachments() if a.name == "scores.npz")
    bombed = _with_attachment(matches, tmp_path / "bombed.mcap", "scores.npz", _archive_with(scores, {"query_times": 64}, True))
    assert_bad_input(run_cli("evaluate", bombed, "-o", tmp_path / "report"), "bombed.mcap", "would expand")
    assert not (tmp_path / "report").exists()


def _scores_with(arrays: dict, **changes) -> bytes:
    from mcaplace.io.arrays import npz_bytes

    return npz_bytes({k: v for k, v in {**arrays, **changes}.items() if v is not None})


@pytest.mark.parametrize("name, change, words", [
    ("short-features", lambda z: {"query_features": z["query_features"][:-1]}, "query_features is float"),
    pytest.param("features-in-3d", lambda z: {"query_features": z["query_features"][:, :, None]}, "not a 40xN array", marks=SLOW),
    pytest.param("times-backwards", lambda z: {"query_times": z["query_times"][::-1].copy()}, "query_times does not increase", marks=SLOW),
    pytest.param("times-as-words", lambda z: {"query_times": z["query_times"].astype(str)}, "not a N array of whole numbers", marks=SLOW),
    pytest.param("bounds-past-the-end", lambda z: {"scale0_query_bounds": z["scale0_query_bounds"] + 5}, "do not run from 0", marks=SLOW),
    ("candidates-out-of-range", lambda z: {"place_candidates": z["place_candidates"] + 10**9}, "outside -1.."),
    pytest.param("confidence-of-7", lambda z: {"place_confidence": z["place_confidence"] * 0 + 7}, "outside 0..1", marks=SLOW),
    pytest.param("unknown-decision", lambda z: {"decision": np.array(["guess"])}, "'guess' is none of", marks=SLOW),
    ("no-answers", lambda z: {"place_candidates": None, "place_confidence": None}, "holds no answers"),
    pytest.param("no-times", lambda z: {"query_times": None}, "has no query_times", marks=SLOW),
])
def test_scores_that_do_not_fit(matches, tmp_path, run_cli, name, change, words):
    """Issue #35 item 14: scores.npz is read as strictly as a model: every array evaluation reads of the
    kind, dimension, length and range it must have; anything else is one line naming the file."""
    from mcaplace.io import open_recording
    from mcaplace.io.arrays import read_npz

    with open_recording(matches) as rec:
        z = read_npz(next(a.data for a in rec.attachments() if a.name == "scores.npz"), 1 << 30)
    bad = _with_attachment(matches, tmp_path / f"{name}.mcap", "scores.npz", _scores_with(z, **change(z)))
    assert_bad_input(run_cli("evaluate", bad, "-o", tmp_path / "report"), f"{name}.mcap", words)
    assert not (tmp_path / "report").exists()


def test_a_line_searchs_confidence_is_a_margin_not_a_probability(matches, tmp_path, run_cli):
    """`--decision lines` answers with the margin of its best line's score over the next place's, which may
    be above 1 (on full Nordland it is): evaluation reads it; a negative one is refused."""
    from mcaplace.io import open_recording
    from mcaplace.io.arrays import read_npz

    with open_recording(matches) as rec:
        z = read_npz(next(a.data for a in rec.attachments() if a.name == "scores.npz"), 1 << 30)
    from mcaplace.outputs.channels import MATCH_TOPIC

    def margin_of(value: float):  # the messages say what the scores say
        return lambda topic, data: json.dumps({**json.loads(data), "confidence": value}).encode() \
            if topic == MATCH_TOPIC else data

    for margin, code in ((7.0, 0), (-1.0, 2)):
        crafted = _with_attachment(matches, tmp_path / f"margin{margin}.mcap", "scores.npz", _scores_with(
            z, decision=np.array(["sequence"]), place_confidence=z["place_confidence"] * 0 + margin), margin_of(margin))
        r = run_cli("evaluate", crafted, "-o", tmp_path / f"report{margin}")
        assert r.code == code, r.err
    assert "place_confidence is negative" in r.err


@pytest.mark.parametrize("name, change, words", [
    ("not-json", lambda m: b"{not json", "is not JSON"),
    pytest.param("a-list", lambda m: b"[1, 2]", "not an object with a frame_index", marks=SLOW),
    pytest.param("no-frame-index", lambda m: json.dumps({k: v for k, v in json.loads(m).items() if k != "frame_index"}).encode(),
     "not an object with a frame_index", marks=SLOW),
    ("confidence-in-words", lambda m: json.dumps({**json.loads(m), "confidence": "high"}).encode(),
     "confidence is 'high'"),
    pytest.param("frame-index-twice", lambda m: json.dumps({**json.loads(m), "frame_index": 0}).encode(), "comes twice", marks=SLOW),
])
def test_match_messages_that_do_not_fit(matches, tmp_path, run_cli, name, change, words):
    """Issue #35 item 14: /mcaplace/match messages that are not JSON objects with a frame_index, or whose
    fields evaluation reads are not of their types, are refused in one line naming the file and the message."""
    from mcaplace.io import open_recording
    from mcaplace.outputs.channels import MATCH_TOPIC

    with open_recording(matches) as rec:
        scores = next(a.data for a in rec.attachments() if a.name == "scores.npz")
    bad = _with_attachment(matches, tmp_path / f"{name}.mcap", "scores.npz", scores,
                           lambda topic, data: change(data) if topic == MATCH_TOPIC else data)
    assert_bad_input(run_cli("evaluate", bad, "-o", tmp_path / "report"), f"{name}.mcap", MATCH_TOPIC, words)
    assert not (tmp_path / "report").exists()


# -- 3. malformed content: camera messages and message definitions ------------------------------------------
_ROS2_COMPRESSED = ("std_msgs/Header header\nstring format\nuint8[] data\n" + "=" * 80 + "\nMSG: std_msgs/Header\n"
                    "builtin_interfaces/Time stamp\nstring frame_id\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n"
                    "int32 sec\nuint32 nanosec\n")
_FF = b"\xff" * 200


@pytest.mark.parametrize("name, schema, encoding, definition, payload, words", [
    ("ros2-garbage-definition", "sensor_msgs/msg/Image", "cdr", "this is ::: not a definition\n!!!", _FF,
     "the ROS 2 message definition of 'sensor_msgs/msg/Image' cannot be read"),
    ("ros2-ff", "sensor_msgs/msg/CompressedImage", "cdr", _ROS2_COMPRESSED, _FF, "/cam message at log time"),
    ("protobuf-ff", "foxglove.CompressedImage", "protobuf", "", _FF, "damaged foxglove.CompressedImage message"),
    ("json-deep", "foxglove.CompressedImage", "json", "{}", b"[" * 100000 + b"]" * 100000, "nested too deeply"),
    ("json-list", "foxglove.CompressedImage", "json", "{}", b"[1, 2]", "must be an object, not list"),
    ("json-number-data", "foxglove.CompressedImage", "json", "{}", b'{"data": 5}', "/cam message at log time"),
])
def test_camera_messages_that_are_not_images(tmp_path, run_cli, name, schema, encoding, definition, payload, words):
    from mcap.writer import Writer

    path = tmp_path / f"{name}.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(schema, {"cdr": "ros2msg", "protobuf": "protobuf", "json": "jsonschema"}[encoding],
                                definition.encode())
        cid = w.register_channel("/cam", encoding, sid)
        for i in range(20):
            w.add_message(cid, (i + 1) * 10**9, payload, (i + 1) * 10**9)
        w.finish()
    assert run_cli("info", path).code == 0  # what the file holds can be told; its frames cannot be read
    for args in (["convert", path, "-o", tmp_path / "c.mcap"], ["train", path, "-o", tmp_path / "m.mcap", "--no-cache"]):
        assert_bad_input(run_cli(*args, "-q"), f"{name}.mcap", words)  # in-process: six cases, a second each
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


# -- 9. messages ------------------------------------------------------------------------------------------------
def test_a_newline_in_a_file_name_stays_one_line(tmp_path):
    odd = tmp_path / "two\nlines.mcap"
    odd.write_bytes(b"not an mcap file")
    refused(mcaplace("info", odd), "two\\nlines.mcap")


# -- 7. a training worker killed while the main process lives ---------------------------------------------------
def _workers_of(proc: subprocess.Popen, count: int, seconds: float = 120.0) -> list[str]:
    """Wait until `proc` has `count` child processes (its pool is up); their pids. The test fails if the
    command ends first: it has seconds of work, and a run that ends before its workers exist is wrong."""
    deadline = time.monotonic() + seconds
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    while time.monotonic() < deadline:
        workers = children.read_text().split() if children.exists() else []
        if len(workers) >= count:
            return workers
        assert proc.poll() is None, ("ended before its workers could be seen", proc.communicate())
        time.sleep(0.01)
    raise AssertionError("no worker processes within the time limit")


def _sleep_long(x):
    time.sleep(60)
    return x


@pytest.mark.timeout(60)
def test_a_pool_whose_idle_workers_are_killed_ends_at_once():
    """The hang of issue #35 item 10 at its root: an idle pool worker holds the task queue's lock while it
    waits for a task, and one killed then left the pool's own terminate (and join) waiting for ever. With
    one task for three workers, two are idle; all three are killed: refused within seconds, no hang."""
    from mcaplace.errors import McaplaceError
    from mcaplace.parallel import process_map

    me = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children")

    def kill_the_workers():
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(me.read_text().split()) < 3:
            time.sleep(0.01)  # the event: the pool's three workers exist
        time.sleep(0.2)  # and wait for tasks (one of them in the queue's lock)
        for pid in me.read_text().split():
            os.kill(int(pid), signal.SIGKILL)

    import threading

    threading.Thread(target=kill_the_workers, daemon=True).start()
    with pytest.raises(McaplaceError, match="worker process was killed"):
        list(process_map(_sleep_long, [1], 3))


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
@pytest.mark.parametrize("after", [0.0, 0.5], ids=["as-it-starts", "midway"])
def test_a_killed_training_worker_is_noticed(sample_summer, tmp_path, after):
    """A training worker killed (as the OOM killer does) as it starts, or midway through the grid search:
    the command notices within seconds, says so in one line (exit 2) and writes nothing (issue #35 item 10:
    killed as it started, the pool replaced it and waited for its task for ever)."""
    out = tmp_path / "m.mcap"
    # The paper's grid search on 300 frames: seconds of work in both workers.
    proc = subprocess.Popen([sys.executable, "-m", "mcaplace", "train", str(sample_summer), "-o", str(out), "--config",
                             "paper", "--jobs", "2", "--no-cache", "-q"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        workers = _workers_of(proc, 2)
        time.sleep(after)  # the moment of the kill is what varies here, not a wait for an event
        for pid in workers:
            os.kill(int(pid), signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 2 and "worker process was killed" in err and "SIGKILL" in err, err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.timeout(60)
def test_workers_end_with_a_process_killed_outright(tmp_path):
    """SIGKILL to the process whose pool lost its idle workers (no handler runs): the workers the pool
    started in their place wait on the queue's lock a dead worker held, and stayed behind as orphans for
    ever; they end with the process now (found after the hang of issue #35 item 10)."""
    script = tmp_path / "pool.py"
    script.write_text("import sys, time\nsys.path.insert(0, sys.argv[1])\nfrom test_hostile import _sleep_long\n"
                      "from mcaplace.parallel import process_map\nlist(process_map(_sleep_long, [1], 3))\n")
    proc = subprocess.Popen([sys.executable, str(script), str(Path(__file__).parent)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        first = _workers_of(proc, 3)
        time.sleep(0.2)  # the idle two wait for tasks, one of them in the queue's lock
        for pid in first:
            os.kill(int(pid), signal.SIGKILL)
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # the event: the pool has started others in their place
            later = [p for p in children.read_text().split() if p not in first]
            if len(later) >= 3:
                break
            time.sleep(0.01)
        proc.kill()
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    deadline = time.monotonic() + 10
    alive = later
    while alive and time.monotonic() < deadline:  # the event: each of them gone (or a zombie)
        alive = [w for w in later if Path(f"/proc/{w}").exists()
                 and "Z" not in Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[-1][:3]]
        time.sleep(0.05)
    for w in alive:
        os.kill(int(w), signal.SIGKILL)
    assert later and not alive, "workers outlived the process"


@pytest.mark.parametrize("delay", [0.0, pytest.param(1.5, marks=pytest.mark.slow)])  # each over 4 s
def test_terminating_the_group_after_a_worker_died(sample_summer, tmp_path, delay):
    """What `timeout` does: SIGTERM to the whole process group, here after one training worker was
    killed (at once, and after the main process has noticed). Everything ends; nothing is written."""
    out = tmp_path / "m.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "mcaplace", "train", str(sample_summer), "-o", str(out), "--config",
                             "paper", "--jobs", "2", "--no-cache", "-q"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        workers = _workers_of(proc, 2)
        time.sleep(0.3)
        os.kill(int(workers[0]), signal.SIGKILL)
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    # 143: cleaned up and terminated; 2: it had noticed the dead worker; -15: the signal came while it exited.
    assert proc.returncode in (143, 2, -signal.SIGTERM) and "Traceback" not in err, (proc.returncode, err)
    time.sleep(0.5)
    assert not [w for w in workers if Path(f"/proc/{w}").exists() and "Z" not in
                Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[-1][:3]], "workers outlived the command"
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


# -- 1. the file system says no ---------------------------------------------------------------------------------
def _tmpfs(folder: Path, options: str, what: str):
    """A tmpfs mounted at `folder` for the test (root only; skipped where it cannot be mounted)."""
    folder.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True).returncode != 0:
        pytest.skip(f"cannot mount {what} here")
    yield folder
    subprocess.run(["umount", str(folder)], capture_output=True)


@pytest.fixture
def full_disk(tmp_path):
    yield from _tmpfs(tmp_path / "disk", "size=48k", "a small file system")


@pytest.fixture
def read_only(tmp_path):
    yield from _tmpfs(tmp_path / "ro", "size=1m,ro", "a read-only file system")


@pytest.mark.slow  # four commands on a full disk, over 5 s: run by .ci/run
def test_a_full_disk(folder, recording, model, full_disk):
    (full_disk / "m.mcap").write_bytes(b"an older output")
    for args in (["convert", folder, "-o", full_disk / "c.mcap"], ["train", recording, "-o", full_disk / "m.mcap",
                                                                  "--overwrite", "--no-cache"],
                 ["match", model, recording, "-o", full_disk / "x.mcap"], ["run", folder, folder, "-o", full_disk / "r"]):
        refused(mcaplace(*args, "-q"), "No space left on device")
    assert (full_disk / "m.mcap").read_bytes() == b"an older output"  # the previous output, intact
    assert sorted(p.name for p in full_disk.iterdir()) == ["m.mcap"]  # nothing half-written


@pytest.mark.slow  # over 4 s: run by .ci/run (python -m pytest -m slow)
def test_a_read_only_folder(folder, recording, read_only):
    for args in (["convert", folder, "-o", read_only / "c.mcap"], ["train", recording, "-o", read_only / "m.mcap"],
                 ["run", folder, folder, "-o", read_only / "r"]):
        refused(mcaplace(*args, "-q"), "Read-only file system")


def test_the_cache_gives_up_with_a_warning(recording, tmp_path, monkeypatch, caplog):
    """A feature cache that cannot be written (a full disk beside the recording): training goes on and says so."""
    from mcaplace.features import get_conf
    from mcaplace.traverse import cache, load_traverse

    rec = tmp_path / "s.mcap"
    shutil.copyfile(recording, rec)

    def no_space(self, times, desc):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cache._CacheFile, "write", no_space)
    traverse = load_traverse(rec, get_conf("pca"))
    assert traverse.descriptors.shape[0] == 40
    assert "cannot write the feature cache" in caplog.text and "No space left on device" in caplog.text
    assert not list(tmp_path.glob("*.features.arrow")) and not list(tmp_path.glob(".*"))


# -- 0. silent data loss --------------------------------------------------------------------------------------
def test_a_chunk_that_cannot_be_decoded_is_not_silently_skipped(recording, tmp_path):
    """An indexed recording whose first chunk names an unknown compression: the library skips the chunk;
    mcaplace counts against the index and refuses, instead of working on what is left."""
    data = bytearray(recording.read_bytes())
    at = data.find(b"zstd")  # the first chunk's compression
    assert at > 0
    data[at:at + 4] = b"zzzz"
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    for args in (["convert", bad, "-o", tmp_path / "c.mcap"], ["train", bad, "-o", tmp_path / "m.mcap", "--no-cache"]):
        refused(mcaplace(*args, "-q"), "bad.mcap", "unknown compression 'zzzz'")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]


# -- 2. bombs: chunks that expand beyond what a recording holds ---------------------------------------------------
def _tiny_messages(n: int) -> bytes:
    from mcap.data_stream import RecordBuilder
    from mcap.records import Message

    b = RecordBuilder()
    Message(channel_id=1, sequence=0, log_time=0, publish_time=0, data=b"").write(b)
    return b.end() * n  # 31 bytes each


def _unindexed(path: Path, compression: str, data: bytes, claimed: int) -> Path:
    """A recording cut short while it was written (no summary, so read linearly) whose one chunk holds
    `data`, compressed as `compression`, claiming `claimed` bytes uncompressed."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Chunk, Header

    b = RecordBuilder()
    Header(profile="", library="hostile").write(b)
    Channel(id=1, topic="/x", message_encoding="json", schema_id=0, metadata={}).write(b)
    Chunk(message_start_time=0, message_end_time=0, uncompressed_size=claimed, uncompressed_crc=0,
          compression=compression, data=data).write(b)
    path.write_bytes(b"\x89MCAP0\r\n" + b.end())
    return path


def _bomb(compression: str, mib: int) -> bytes:
    """`mib` MiB of tiny message records, compressed a MiB at a time (never held whole)."""
    block = _tiny_messages((1 << 20) // 31)
    if compression == "zstd":
        import zstandard

        c = zstandard.ZstdCompressor(level=1).compressobj()
        return b"".join(c.compress(block) for _ in range(mib)) + c.flush()
    import lz4.frame

    c = lz4.frame.LZ4FrameCompressor()
    return c.begin() + b"".join(c.compress(block) for _ in range(mib)) + c.flush()


@pytest.mark.parametrize("compression, claimed, words", [
    ("zstd", 4096, "zstd data of a chunk expands to more than the 268435456 bytes"),   # a lie the stream tells
    ("lz4", 4096, "lz4 data of a chunk expands to more than the 268435456 bytes"),
    ("zstd", 1 << 30, "claims 1073741824 bytes uncompressed, more than the 268435456"),
])
def test_a_decompression_bomb_in_a_recording_without_an_index(tmp_path, run_cli, compression, claimed, words):
    """300 MiB of tiny records in a few KB (zstd) or a MB (lz4): refused at the limit, not decompressed
    whole and never turned into millions of records."""
    bomb = _unindexed(tmp_path / "bomb.mcap", compression, _bomb(compression, 300), claimed)
    assert bomb.stat().st_size < 2 << 20
    for args in (["info", bomb], ["train", bomb, "-o", tmp_path / "m.mcap", "--no-cache"]):
        assert_bad_input(run_cli(*args), "bomb.mcap", words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bomb.mcap"]


def test_a_chunk_of_too_many_records(tmp_path, monkeypatch):
    """A chunk of more records than a recording's chunk holds, with or without an index (the limit is
    lowered so that 2,000 records stand in for millions)."""
    from mcap.writer import CompressionType, Writer

    from mcaplace.errors import McaplaceError
    from mcaplace.io import chunks, reader

    monkeypatch.setattr(chunks, "MAX_CHUNK_RECORDS", 1000)
    plain = _unindexed(tmp_path / "plain.mcap", "", _tiny_messages(2000), 2000 * 31)
    with pytest.raises(McaplaceError, match="more than the 1000 records"):
        reader.open_recording(plain)
    indexed = tmp_path / "indexed.mcap"
    with open(indexed, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=1 << 24)
        w.start()
        cid = w.register_channel("/x", "json", 0)
        for i in range(2000):
            w.add_message(cid, i, b"{}", i)
        w.finish()
    with reader.open_recording(indexed) as rec, pytest.raises(McaplaceError, match="more than the 1000 records"):
        list(rec.iter_messages())
    monkeypatch.setattr(chunks, "MAX_CHUNK_RECORDS", 1 << 20)
    with reader.open_recording(indexed) as rec:  # within the limit, every message in log-time order
        assert [m.log_time for _, _, m in rec.iter_messages()] == list(range(2000))


# -- 3., 4. values beyond what they can be ----------------------------------------------------------------------
@pytest.mark.parametrize("column, value, words", [
    ("latitude", "95.0", "latitude 95.0 is not a finite number within -90 to 90"),
    ("longitude", "200", "longitude 200 is not a finite number within -180 to 180"),
    ("latitude", "1e308", "within -90 to 90"),
    ("latitude", "inf", "not a finite number"),
    ("frame_index", "1000000000000000000000000000000", "frame index beyond 2^62"),
])
def test_gps_values_that_cannot_be(folder, tmp_path, column, value, words):
    rows = (SAMPLE / "gps.csv").read_text().splitlines()
    header = rows[0].split(",")
    first = rows[1].split(",")
    first[header.index(column)] = value
    gps = tmp_path / "gps.csv"
    gps.write_text("\n".join([rows[0], ",".join(first), *rows[2:]]) + "\n")
    refused(mcaplace("convert", folder, "-o", tmp_path / "x.mcap", "--fps", "1", "--gps", gps), "gps.csv", "line 2", words)
    assert not (tmp_path / "x.mcap").exists()


def test_times_beyond_2262(folder, tmp_path):
    times = tmp_path / "t.csv"
    times.write_text("file,time_ns\n" + "".join(f"{p.name},{2**64 + i}\n" for i, p in enumerate(sorted(folder.iterdir()))))
    refused(mcaplace("convert", folder, "-o", tmp_path / "x.mcap", "--timestamps", times), "t.csv", "outside 1970 to 2262")


@pytest.mark.slow  # four commands end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_non_ascii_names_under_an_ascii_locale(folder, tmp_path):
    """Issue #35 item 16: under LANG=C (Python's file names then surrogate-escaped, no UTF-8 mode) a folder,
    a recording and a report folder named in Norwegian go through every stage, their names written as
    UTF-8 where MCAP, protobuf and Arrow want it."""
    env = {**os.environ, "LANG": "C", "LC_ALL": "C", "PYTHONUTF8": "0"}
    frames = tmp_path / "vår"
    shutil.copytree(folder, frames)
    (frames / "0009.png").rename(frames / "ødegård.png")
    for command in (["convert", frames, "-o", tmp_path / "vår.mcap"], ["train", tmp_path / "vår.mcap", "-o", tmp_path / "m.mcap"],
                    ["match", tmp_path / "m.mcap", tmp_path / "vår.mcap", "-o", tmp_path / "treff.mcap"],
                    ["evaluate", tmp_path / "treff.mcap", "-o", tmp_path / "rapport-ø"]):
        r = subprocess.run([sys.executable, "-m", "mcaplace", *map(str, command), "-q"], env=env, capture_output=True,
                           timeout=TIMEOUT)
        assert r.returncode == 0, (command, r.stderr.decode(errors="replace"))
    from mcaplace.io import open_recording

    with open_recording(tmp_path / "treff.mcap") as rec:
        assert "vår" in rec.metadata()["mcaplace.match"]["query"]
    assert (tmp_path / "rapport-ø" / "per_query.parquet").is_file()


def test_log_times_near_two_to_the_sixty_four(recording, tmp_path, run_cli):
    """Issue #35 item 16: MCAP's log times are unsigned 64-bit; a camera logged near 2^64 ns (a clock gone
    wrong) is bad input naming the topic and the time, for every command that reads frame times."""
    from mcaplace.io import open_recording
    from mcaplace.io.writer import RecordingWriter

    late = tmp_path / "late.mcap"
    with open_recording(recording) as rec, RecordingWriter(late) as out:
        for schema, channel, message in rec.iter_messages():
            t = message.log_time + 2**64 - 10**12
            out.copy_message(schema, channel, dataclasses.replace(message, log_time=t, publish_time=t))
    for command in (["train", late, "-o", tmp_path / "m.mcap"], ["convert", late, "-o", tmp_path / "c.mcap"]):
        assert_bad_input(run_cli(*command), "late.mcap", "outside 1970 to 2262")


def test_a_ground_truth_index_of_ten_to_the_thirty(tmp_path):
    from mcaplace.errors import McaplaceError
    from mcaplace.evaluate.evaluation import read_truth_table

    truth = tmp_path / "truth.csv"
    truth.write_text("query,reference\n0,1000000000000000000000000000000\n")
    with pytest.raises(McaplaceError, match="beyond 2"):
        read_truth_table(truth)


@pytest.mark.slow  # end to end, near 3 s: run by .ci/run (python -m pytest -m slow)
def test_every_frame_at_one_log_time(recording, folder, tmp_path):
    """A recording (written by another tool) whose frames all share one log time."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    same = tmp_path / "same.mcap"
    with open(recording, "rb") as f, open(same, "wb") as g:
        w, ids = Writer(g), {}
        w.start()
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.id not in ids:
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                     w.register_schema(schema.name, schema.encoding, schema.data))
            w.add_message(ids[channel.id], log_time=5, data=message.data, publish_time=5)
        w.finish()
    refused(mcaplace("convert", same, "-o", tmp_path / "c.mcap"), "same.mcap", "times go backwards", "--fps")
    refused(mcaplace("train", same, "-o", tmp_path / "m.mcap"), "same.mcap", "frame times must increase")
    refused(mcaplace("convert", folder, "-o", tmp_path / "c.mcap", "--fps", "1e-300"), "--fps: must be at least")


def test_a_chunk_claiming_more_than_a_recording_holds(recording, monkeypatch):
    """A decompression bomb (32 KB of zstd claiming a gigabyte): refused from the index, before decompressing.
    The limit is lowered here so that a real recording's chunk stands in for the bomb."""
    from mcaplace.errors import McaplaceError
    from mcaplace.io import chunks, reader

    monkeypatch.setattr(chunks, "MAX_CHUNK_BYTES", 1000)
    with pytest.raises(McaplaceError, match="uncompressed, more than the 1000"):
        reader.open_recording(recording)


def test_photos_taken_in_the_year_9999(tmp_path):
    """EXIF times past any datetime (9999-12-31 23:59:59 and a fraction) are no times: the frame rate stands in."""
    from PIL import Image

    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(5):
        image = Image.fromarray((np.random.default_rng(i).random((32, 64, 3)) * 255).astype(np.uint8))
        exif = Image.Exif()
        exif[0x0132] = "9999:12:31 23:59:59"
        exif.get_ifd(0x8769)[0x9003] = "9999:12:31 23:59:59"
        exif.get_ifd(0x8769)[0x9291] = "999"
        image.save(photos / f"{i:03d}.jpg", exif=exif)
    r = mcaplace("convert", photos, "-o", tmp_path / "p.mcap")
    assert r.returncode == 0 and "assuming 1 frame/s" in r.stderr, r.stderr


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_a_batch_output_inside_or_holding_its_inputs(folder, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(folder, data / "summer")
    manifest = tmp_path / "m.toml"
    manifest.write_text('[[route]]\nname = "a"\nreference = "data/summer"\nqueries = ["data/summer"]\n')
    (tmp_path / "link").symlink_to(data / "summer")
    for out, words in ((data / "summer" / "out", "inside the input folder"), (data / "summer", "inside the input folder"),
                       (tmp_path / "link", "inside the input folder"), (data, "holds the input")):
        refused(mcaplace("batch", manifest, "-o", out), words)
    assert sorted(p.name for p in (data / "summer").iterdir()) == sorted(p.name for p in folder.iterdir())
    # A file an option names is an input too (issue #35 item 16): an output folder holding the GPS table.
    (tmp_path / "gps").mkdir()
    shutil.copyfile(SAMPLE / "gps.csv", tmp_path / "gps" / "route.csv")
    manifest.write_text('[defaults]\ngps = "gps/route.csv"\n'
                        '[[route]]\nname = "a"\nreference = "data/summer"\nqueries = ["data/summer"]\n')
    refused(mcaplace("batch", manifest, "-o", tmp_path / "gps"), "holds the input", "route.csv")
    assert (tmp_path / "gps" / "route.csv").read_bytes() == (SAMPLE / "gps.csv").read_bytes()


# -- 3. manifests: symlink loops and deep nesting ---------------------------------------------------------------
@pytest.mark.parametrize("name, body, words", [
    ("loop-reference", 'name = "a"\nreference = "loop.mcap"\nqueries = ["{rec}"]\n', "line 3: reference: "),
    ("loop-query", 'name = "a"\nreference = "{rec}"\nqueries = ["loop.mcap"]\n', "line 4: queries: "),
    ("loop-gps", 'name = "a"\nreference = "{rec}"\nqueries = ["{rec}"]\ngps = "loop.mcap"\n', "line 5: gps: "),
    ("nested-value", 'name = "a"\nreference = "{rec}"\nqueries = ["{rec}"]\nscales = ' + "[" * 500 + "]" * 500 + "\n",
     "nested too deeply to be a manifest"),
    ("nested-deeper", 'x = ' + "[" * 100000 + "]" * 100000 + "\n", "nested too deeply to be a manifest"),
])
def test_manifests_with_symlink_loops_or_deep_nesting(recording, tmp_path, name, body, words):
    (tmp_path / "loop.mcap").symlink_to("loop.mcap")
    manifest = tmp_path / f"{name}.toml"
    manifest.write_text(("" if body.startswith("x") else "[[route]]\n") + body.replace("{rec}", str(recording)))
    refused(mcaplace("batch", manifest, "-o", tmp_path / "out"), f"{name}.toml", words,
            *(["is a symlink loop"] if name.startswith("loop") else []))
    assert not (tmp_path / "out").exists()
