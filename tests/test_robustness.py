"""Hostile and broken inputs never crash or hang; crashes and Ctrl-C lose nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from conftest import SAMPLE
from mcaplace.cli import main as cli_main

# Random damage on a developer's machine finds new cases; CI replays a fixed draw, so that a landing
# does not depend on luck (a case found is pinned below with @example).
FUZZ = settings(max_examples=25, deadline=10_000, derandomize=bool(os.environ.get("CI")),
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def run(capsys, *args):
    capsys.readouterr()
    code = cli_main([str(a) for a in args])
    err = capsys.readouterr().err
    assert code in (0, 2), (code, err)
    assert "Traceback" not in err and "internal error" not in err, err
    if code == 2:
        assert len([x for x in err.splitlines() if x.startswith("mcaplace: error:")]) == 1, err
    return code


class Blob:
    """Bytes with a short repr (hypothesis prints the arguments of a failing example)."""

    def __init__(self, data: bytes):
        self.data = data

    def __repr__(self):
        return f"<{len(self.data)} bytes>"


def fresh(folder: Path) -> None:
    """Each example starts without the outputs of the one before."""
    for p in folder.iterdir():
        if p.is_file() and (p.name.startswith(".") or p.name.startswith(("out", "m.", "o."))):
            p.unlink()


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory) -> Blob:
    out = tmp_path_factory.mktemp("small") / "s.mcap"
    assert cli_main(["convert", str(SAMPLE / "summer"), "-o", str(out), "--fps", "2", "--max-frames", "40",
                     "--gps", str(SAMPLE / "gps.csv"), "-q"]) == 0
    return Blob(out.read_bytes())


@pytest.fixture(scope="module")
def small_model(tmp_path_factory, small_recording) -> Path:
    d = tmp_path_factory.mktemp("model")
    rec = d / "r.mcap"
    rec.write_bytes(small_recording.data)
    model = d / "m.mcap"
    assert cli_main(["train", str(rec), "-o", str(model), "--scales", "10", "--grid", "coarse",
                     "--negatives", "3", "-q"]) == 0
    return model


def _mutations():
    return st.one_of(
        st.tuples(st.just("truncate"), st.floats(0, 1)),
        st.tuples(st.just("flip"), st.lists(st.tuples(st.floats(0, 1), st.integers(0, 7)), min_size=1, max_size=8)),
        st.tuples(st.just("random"), st.binary(min_size=0, max_size=2000)),
    )


def mutate(data: bytes, how) -> bytes:
    kind, arg = how
    if kind == "truncate":
        return data[: int(len(data) * arg)]
    if kind == "random":
        return b"\x89MCAP0\r\n" + arg if arg[:1] == b"\x00" else arg
    buf = bytearray(data)
    for where, bit in arg:
        i = min(int(where * len(buf)), len(buf) - 1)
        buf[i] ^= 1 << bit
    return bytes(buf)


@FUZZ
@given(how=_mutations())
@example(how=("flip", [(0.7788021831890117, 4)]))  # an odometer message's JSON broken: was an internal error
@example(how=("flip", [(0.038526762945588995, 0)]))  # a CompressedImage's protobuf broken: was an internal error
def test_damaged_recordings(tmp_path, capsys, small_recording, how):
    fresh(tmp_path)
    src = tmp_path / "in.mcap"
    src.write_bytes(mutate(small_recording.data, how))
    run(capsys, "info", src)
    out = tmp_path / "out.mcap"
    if run(capsys, "convert", src, "-o", out, "--overwrite") == 2:
        assert not out.exists()
    out2 = tmp_path / "m.mcap"
    if run(capsys, "train", src, "-o", out2, "--scales", "10", "--negatives", "3", "--grid", "coarse",
           "--overwrite", "--no-cache") == 2:
        assert not out2.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "temporary files left behind"


@FUZZ
@given(how=_mutations())
@example(how=("flip", [(0.0031086056231313117, 0)]))  # an .npy header broken so that numpy's tokenize fails: was an internal error
def test_damaged_models_are_refused_or_work(tmp_path, capsys, small_model, small_recording, how):
    fresh(tmp_path)
    model = tmp_path / "model.mcap"
    model.write_bytes(mutate(small_model.read_bytes(), how))
    query = tmp_path / "q.mcap"
    query.write_bytes(small_recording.data)
    out = tmp_path / "o.mcap"
    if run(capsys, "match", model, query, "-o", out, "--overwrite", "--no-cache") == 2:
        assert not out.exists()


@FUZZ
@given(images=st.lists(st.binary(max_size=400), min_size=1, max_size=5), skip=st.booleans())
def test_broken_images(tmp_path, capsys, images, skip):
    fresh(tmp_path)
    folder = tmp_path / "imgs"
    folder.mkdir(exist_ok=True)
    for p in folder.iterdir():
        p.unlink()
    good = (SAMPLE / "summer" / "0000.png").read_bytes()
    (folder / "0.png").write_bytes(good)
    for i, data in enumerate(images, start=1):
        (folder / f"{i}.png").write_bytes(data[:2] + good[2:] if data[:1] == b"\x00" else data)
    out = tmp_path / "o.mcap"
    args = ["convert", folder, "-o", out, "--overwrite"] + (["--skip-bad"] if skip else [])
    if run(capsys, *args) == 2:
        assert not out.exists()


@FUZZ
@given(text=st.text(alphabet="0123456789.,-\ntimeframexylatlong_ns", max_size=300))
def test_random_csv_tables(tmp_path, capsys, text):
    fresh(tmp_path)
    csv_path = tmp_path / "t.csv"
    csv_path.write_text(text)
    out = tmp_path / "o.mcap"
    for flag in ("--gps", "--odometry", "--timestamps"):
        if run(capsys, "convert", SAMPLE / "summer", "-o", out, flag, csv_path, "--max-frames", "5",
               "--overwrite", "-q") == 2:
            assert not out.exists()


@FUZZ
@given(data=st.binary(max_size=3000))
def test_random_videos(tmp_path, capsys, data):
    fresh(tmp_path)
    video = tmp_path / "v.mp4"
    video.write_bytes(data)
    out = tmp_path / "o.mcap"
    if run(capsys, "convert", video, "-o", out, "--overwrite") == 2:
        assert not out.exists()


# -- crashes and interrupts -------------------------------------------------------------------------------
def _big_folder(tmp_path: Path, n: int = 30000) -> Path:
    folder = tmp_path / "big"
    folder.mkdir()
    frames = sorted((SAMPLE / "summer").glob("*.png"))
    for i in range(n):
        os.link(frames[i % len(frames)], folder / f"{i:05d}.png")
    return folder


def _kill_midway(cmd: list[str], dest: Path, sig=signal.SIGKILL, after: float = 1.0, cwd=None):
    """Start `cmd`, wait until it has started writing (a temporary file beside `dest`), then signal it."""
    proc = subprocess.Popen([sys.executable, "-m", "mcaplace", *map(str, cmd)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if any(p.name.startswith(f".{dest.name}.") for p in dest.parent.iterdir()):
            break
        time.sleep(0.02)
    time.sleep(after)
    assert proc.poll() is None, "finished before it could be interrupted"
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, err


@pytest.mark.slow  # three kills and reruns, over 15 s: run by .ci/run (python -m pytest -m slow)
@pytest.mark.parametrize("stage", ["convert", "train", "match"])
def test_sigkill_loses_nothing(tmp_path, stage, sample_summer, sample_winter):
    old = b"an older output that must survive"
    dest = tmp_path / f"{stage}.mcap"
    dest.write_bytes(old)
    if stage == "convert":
        cmd = ["convert", _big_folder(tmp_path), "-o", dest, "--overwrite", "--fps", "5"]
        after = 0.1
    elif stage == "train":
        cmd = ["train", sample_summer, "-o", dest, "--overwrite", "--config", "paper", "--scales", "10,20,40",
               "--no-cache", "--jobs", "2"]
        after = 0.0
    else:
        model = tmp_path / "model.mcap"
        assert cli_main(["train", str(sample_summer), "-o", str(model), "--scales", "10,20", "--grid", "coarse",
                         "-q"]) == 0
        cmd = ["match", model, sample_winter, "-o", dest, "--overwrite", "--reference", sample_summer, "--no-cache"]
        after = 0.0
    if stage == "train":
        # Training writes its output only at the end: kill it while it fits the SVMs.
        proc = subprocess.Popen([sys.executable, "-m", "mcaplace", *map(str, cmd)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        # Killed once its training workers exist (the SVMs are being fitted), not after a guessed delay:
        # on a fast machine the whole training takes about two seconds.
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        deadline = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < deadline and not (children.exists() and children.read_text().split()):
            time.sleep(0.02)
        assert proc.poll() is None
        proc.kill()
        proc.wait()
    else:  # killed while its output is being written
        code, _ = _kill_midway(cmd, dest, after=after)
        assert code == -signal.SIGKILL
    assert dest.read_bytes() == old  # the older output is intact, never a partial file
    rerun = subprocess.run([sys.executable, "-m", "mcaplace", *map(str, cmd), "-q"], capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert dest.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_ctrl_c_stops_cleanly(tmp_path):
    dest = tmp_path / "o.mcap"
    code, err = _kill_midway(["convert", _big_folder(tmp_path), "-o", dest, "--fps", "5"], dest,
                             sig=signal.SIGINT, after=0.1)
    assert code == 130 and "interrupted" in err and "Traceback" not in err
    assert not dest.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o.mcap")]


@pytest.mark.slow  # end to end, over 5 s: run by .ci/run (python -m pytest -m slow)
def test_solver_works_where_numba_cannot_cache(tmp_path):
    # A read-only install without a writable home: numba finds no cache folder. Training must still run.
    env = {**os.environ, "NUMBA_CACHE_LOCATOR_CLASSES": "IPythonCacheLocator"}  # a locator that never applies
    code = ("import numpy as np; from mcaplace.recognition import smo; from mcaplace.recognition.svm_array import grid_search;"
            "y = np.r_[np.ones(10), -np.ones(30)].astype(int); X = np.random.default_rng(0).normal(size=(40, 3));"
            "X[:10] += 2; print(smo.JIT['cache'], grid_search(X, y, [1.0, 2.0], [0.5])[:2])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "False"


_JSON = st.recursive(st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=5),
                     lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
                     max_leaves=12)


@FUZZ
@given(payloads=st.lists(st.one_of(st.binary(max_size=40), _JSON.map(lambda v: json.dumps(v).encode()),
                                   st.lists(st.floats(), max_size=4).map(lambda v: json.dumps({"d": v}).encode())),
                         min_size=1, max_size=6),
       every=st.booleans(), column=st.sampled_from([None, "d", "nope"]))
@example(payloads=[b'{"d": [1.0, 2.0, 3.0]}'], every=False, column=None)  # one message too many: still trains
def test_damaged_descriptor_channels(tmp_path, capsys, small_recording, payloads, every, column):
    """Whatever a descriptor channel holds, train says what is wrong (exit 2) or trains (exit 0)."""
    from test_robotics import _with_channel

    from mcaplace.io.reader import open_recording

    fresh(tmp_path)
    src = tmp_path / "in.mcap"
    src.write_bytes(small_recording.data)
    with open_recording(src) as rec:
        times = rec.message_times(rec.image_topic())
    # Good descriptors for most frames (every other one when `every`), the fuzzed payloads in between.
    good = [(int(t), json.dumps({"d": [float(i % 7), 1.0, float(i)]}).encode())
            for i, t in enumerate(times) if not every or i % 2 == 0]
    bad = [(int(times[i % len(times)]) + 1 + i, p) for i, p in enumerate(payloads)]
    rec_path = tmp_path / "d.mcap"
    _with_channel(src, rec_path, "/vpr", "json", ("d", "jsonschema", b"{}"), good + bad)
    args = ["train", rec_path, "-o", tmp_path / "m.mcap", "--descriptor-topic", "/vpr", "--overwrite", "--scales", "4",
            "--grid", "coarse", "--negatives", "2"]
    if column:
        args += ["--descriptor-column", column]
    assert (run(capsys, *args) == 0) == (tmp_path / "m.mcap").exists()


@pytest.mark.parametrize("argv", [["train", "nope.mcap", "-o", "m.mcap"], ["match", "nope.mcap", "q.mcap", "-o", "x.mcap"],
                                  ["run", "nope", "also-nope", "-o", "out"], ["evaluate", "nope.mcap", "-o", "r"],
                                  ["locate", "nope.mcap", "a.png"]])
def test_a_missing_input_is_reported_before_the_heavy_imports(tmp_path, argv):
    """Issue #20: an error on a missing file comes at once, not after numba and scikit-learn have loaded."""
    code = ("import sys; from mcaplace.cli import main; rc = main(sys.argv[1:]); "
            "print(rc, any(m in sys.modules for m in ('numba', 'sklearn', 'mcaplace.stages')))")
    r = subprocess.run([sys.executable, "-c", code, *argv], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.stdout.split() == ["2", "False"], r.stdout + r.stderr
    assert "nope" in r.stderr and "no such file or folder" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_two_runs_into_one_folder(tmp_path):
    """Issue #20: two `run`s started together into one output folder: one lands, the other exits 2 with
    "output exists", and nothing half-written is left beside them."""
    ref, qry = SAMPLE / "summer", SAMPLE / "winter"
    cmd = [sys.executable, "-m", "mcaplace", "run", str(ref), str(qry), "-o", str(tmp_path / "out"), "-q",
           "--max-frames", "60", "--jobs", "1"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.returncode, err) for p in procs for _, err in [p.communicate(timeout=240)]]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    assert "output exists" in next(err for code, err in results if code == 2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary folder left
    assert (tmp_path / "out" / "matches.mcap").is_file()


def test_a_full_disk_names_the_output_it_was_writing(tmp_path):
    """ENOSPC from a write names no file; the output being written is named, and nothing is left (#35)."""
    import errno as _errno

    from mcaplace.errors import McaplaceError
    from mcaplace.io import atomic_output

    out = tmp_path / "model.mcap"
    with pytest.raises(McaplaceError) as caught:
        with atomic_output(out) as tmp:
            tmp.write_bytes(b"partial")
            raise OSError(_errno.ENOSPC, "No space left on device")
    assert "model.mcap" in str(caught.value) and "No space left on device" in str(caught.value)
    assert not list(tmp_path.iterdir())
