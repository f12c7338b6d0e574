"""The command line as a user meets it: installs that stay sound, waits with limits, interrupts that end
the workers, outputs that never replace inputs, checked options, honest messages."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import SAMPLE, assert_bad_input
from mcaplace.io import RecordingWriter, open_recording

PY = sys.executable


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _descendants(pid: int) -> set[int]:
    """Every live process below `pid` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# -- 1. installs -------------------------------------------------------------------------------------------
def test_every_package_of_the_source_is_installed():
    """pyproject lists the packages an install copies: a new subpackage left out works from the checkout and
    fails once installed."""
    import tomllib

    root = Path(__file__).resolve().parent.parent
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(root).parts) for p in (root / "mcaplace").rglob("__init__.py")}
    assert found <= listed, f"not in pyproject's packages: {sorted(found - listed)}"


@pytest.mark.slow  # end to end, over 5 s: run by .ci/run (python -m pytest -m slow)
def test_solver_cache_lives_in_the_user_cache_not_in_the_package(tmp_path):
    # numba's default cache is the package's __pycache__; a folder left there by `pip uninstall` shadows the
    # next (editable) install as an empty namespace package.
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "MCAPLACE_CACHE")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    code = ("import numpy as np, mcaplace.recognition.smo as smo; K = np.eye(4); y = np.array([1., 1., -1., -1.]);"
            "smo.fit(K, y, 1.0, 1e-3); print(smo.JIT['cache'], smo._smo_active._cache._cache_path)")
    out = subprocess.run([PY, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    cached, where = out.stdout.split(maxsplit=1)
    assert cached == "True" and Path(where.strip()).is_relative_to(tmp_path / "mcaplace" / "numba")
    assert list((tmp_path / "mcaplace" / "numba").rglob("*.nbi"))
    import mcaplace
    package = Path(mcaplace.__file__).parent
    assert not Path(where.strip()).is_relative_to(package)


# -- 2, 3. waits on a cluster have limits; bad addresses are one line --------------------------------------
def _manifest(tmp_path: Path, reference: str = "data/summer") -> Path:
    data = tmp_path / "data"
    if not data.exists():
        shutil.copytree(SAMPLE, data)
    m = tmp_path / "m.toml"
    m.write_text(f'[defaults]\nscales = [10, 20]\nfps = 1\ngrid = "coarse"\n\n[[route]]\nname = "r"\n'
                 f'reference = "{reference}"\nqueries = ["data/winter"]\n')
    return m


def test_batch_bad_scheduler_addresses_are_one_line(tmp_path, run_cli):
    m = _manifest(tmp_path)
    assert_bad_input(run_cli("batch", m, "-o", tmp_path / "out", "--scheduler", "nonsense"), "--scheduler",
                     "tcp://HOST:8786")
    started = time.monotonic()
    r = run_cli("batch", m, "-o", tmp_path / "out", "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
                "--worker-timeout", "2")
    assert_bad_input(r, "--scheduler", "cannot reach")
    assert time.monotonic() - started < 30


@pytest.mark.slow  # over 4 s: run by .ci/run (python -m pytest -m slow)
def test_batch_without_workers_fails_within_the_limit(tmp_path, run_cli):
    port = _free_port()
    sched = subprocess.Popen([PY, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--dashboard-address", ":0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        started = time.monotonic()
        r = run_cli("batch", _manifest(tmp_path), "-o", tmp_path / "out", "--scheduler", f"tcp://127.0.0.1:{port}",
                    "--worker-timeout", "3")
        assert_bad_input(r, "no Dask worker joined", "dask worker")
        assert time.monotonic() - started < 30
    finally:
        sched.kill()
        sched.wait()


def test_batch_checks_the_reference_before_any_cluster_starts(tmp_path, run_cli):
    r = run_cli("batch", _manifest(tmp_path, reference="data/nowhere"), "-o", tmp_path / "out")
    assert_bad_input(r, "m.toml", "line 8", "does not exist")
    assert not (tmp_path / "out").exists()


# -- 4. an interrupt to the main process alone ends the workers ----------------------------------------------
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])
def test_interrupting_train_ends_its_workers(tmp_path, sample_summer, sig, code):
    out = tmp_path / "m.mcap"
    proc = subprocess.Popen([PY, "-m", "mcaplace", "train", str(sample_summer), "-o", str(out), "--jobs", "2",
                             "--config", "paper", "--scales", "10,20,40", "--no-cache"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    workers: set[int] = set()
    deadline = time.monotonic() + 60
    while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
        workers = _descendants(proc.pid)
        time.sleep(0.05)
    assert len(workers) >= 2, "the workers never started"
    time.sleep(0.5)
    proc.send_signal(sig)  # the main process alone, as `timeout -s INT` or a supervisor does
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "no partial output" in err
    time.sleep(0.5)
    assert not [w for w in workers if _alive(w)], "workers outlived the command"
    assert not out.exists() and not list(tmp_path.glob(".m.mcap*"))


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_kill_int_from_a_script_and_a_hang_up_end_a_command_like_ctrl_c(tmp_path, sample_summer):
    """A background job of a non-interactive shell inherits SIGINT ignored; `kill -INT` still ends the
    command as Ctrl-C does (130, nothing left), and SIGHUP (the terminal hung up) with 129 (issue #35)."""
    for sig, code, ignored in ((signal.SIGINT, 130, True), (signal.SIGHUP, 129, False)):
        out = tmp_path / f"m{code}.mcap"
        proc = subprocess.Popen([PY, "-m", "mcaplace", "train", str(sample_summer), "-o", str(out), "--config",
                                 "paper", "--scales", "10,20,40", "--no-cache", "--jobs", "0"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True,
                                preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignored else None)
        first = proc.stderr.readline()  # its first log line: the command is under way, its handlers set
        assert first and proc.poll() is None, first
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        err = first + err
        assert proc.returncode == code, (sig, err)
        assert "Traceback" not in err and not out.exists()


@pytest.mark.slow  # over 4 s: run by .ci/run (python -m pytest -m slow)
def test_terminating_batch_ends_its_local_cluster(tmp_path):
    m = _manifest(tmp_path)
    proc = subprocess.Popen([PY, "-m", "mcaplace", "batch", str(m), "-o", str(tmp_path / "out"), "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    workers: set[int] = set()
    deadline = time.monotonic() + 60
    while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:  # the 2 workers
        workers = _descendants(proc.pid)
        time.sleep(0.1)
    time.sleep(1.0)
    assert proc.poll() is None and workers
    workers |= _descendants(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=40)
    assert proc.returncode == 143, err
    time.sleep(1.0)
    assert not [w for w in workers if _alive(w)], "cluster processes outlived the batch"


# -- 5. a method with no answer at all is a result ------------------------------------------------------------
def _scores(rng, n_ref, n_q, scales, kind) -> dict:
    from mcaplace.recognition.segmentation import segment_bounds
    from mcaplace.recognition.verification import verify

    z = {}
    P, rbs, qbs = [], [], []
    for s, S in enumerate(scales):
        rb, qb = segment_bounds(S, n_ref), segment_bounds(S, n_q)
        p = {"random": rng.random((S, S)), "constant": np.ones((S, S)), "zeros": np.zeros((S, S)),
             "one-hot": np.eye(S)}[kind] + 1e-300
        p = p / p.sum(axis=0, keepdims=True)
        z[f"scale{s}_P"], z[f"scale{s}_F"] = p, p
        z[f"scale{s}_query_bounds"], z[f"scale{s}_reference_bounds"] = qb, rb
        P.append(p), rbs.append(rb), qbs.append(qb)
    hyps = verify(P, rbs, qbs)
    if kind == "zeros":  # as if no scale ever agreed
        hyps = [h.__class__(h.query_segment, None, 0.0, [], h.per_scale, 0) for h in hyps]
    depth = max([len(h.supported) for h in hyps] + [1])
    ranked = np.full((len(hyps), depth), -1, np.int64)
    ranked_score = np.zeros((len(hyps), depth))
    for q, h in enumerate(hyps):
        for j, (r, v) in enumerate(h.supported):
            ranked[q, j], ranked_score[q, j] = r, v
    z.update(multi_answer=np.array([-1 if h.answer is None else h.answer for h in hyps]),
             multi_score=np.array([h.score for h in hyps]), multi_ranked=ranked, multi_ranked_score=ranked_score,
             query_times=np.arange(n_q, dtype=np.int64) * 10**9, reference_times=np.arange(n_ref, dtype=np.int64) * 10**9,
             query_features=rng.normal(size=(n_q, 3)).astype(np.float32) if kind != "constant" else np.zeros((n_q, 3), np.float32),
             reference_features=rng.normal(size=(n_ref, 3)).astype(np.float32))
    return z


@pytest.mark.slow  # 8 hypothesis examples with their pictures, about 10 s: run by .ci/run
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n_ref=st.integers(4, 40), n_q=st.integers(4, 40), kind=st.sampled_from(["random", "constant", "zeros", "one-hot"]),
       scales=st.lists(st.integers(1, 4), min_size=1, max_size=3, unique=True), seed=st.integers(0, 3),
       tolerance=st.integers(0, 3), seq=st.integers(1, 50))
def test_evaluation_never_fails_on_a_legal_outcome(n_ref, n_q, kind, scales, seed, tolerance, seq):
    from mcaplace.evaluate import plots
    from mcaplace.options import EvaluateOptions
    from mcaplace.evaluate.evaluation import evaluate_arrays

    scales = sorted(scales)
    z = _scores(np.random.default_rng(seed), n_ref, n_q, scales, kind)
    ev = evaluate_arrays(z, EvaluateOptions(tolerance=tolerance, baseline_length=seq, level="segment"), Path("x.mcap"))
    for name, m in ev.report["methods"].items():
        for key in ("recall_at_100p", "auc", "recall_at_1", "best_f1", "no_match_fraction"):
            assert 0.0 <= m[key] <= 1.0, (name, key, m[key])
    if kind == "zeros":
        assert ev.report["methods"]["multi"]["recall_at_1"] == 0.0
        assert ev.report["methods"]["multi"]["no_match_fraction"] == 1.0
    assert plots.pr_curves(ev.curves, "t")[:4] == b"\x89PNG"
    assert plots.ground_truth_plot(ev.along_route, ev.unit, "t")[:4] == b"\x89PNG"
    frame = evaluate_arrays(z, EvaluateOptions(tolerance=tolerance, baseline_length=seq, level="frame"), Path("x.mcap"))
    for name, m in frame.report["methods"].items():
        assert all(0.0 <= m[k] <= 1.0 for k in ("recall_at_100p", "auc", "recall_at_1", "best_f1")), (name, m)
    if kind == "zeros":
        assert frame.report["methods"]["multi"]["recall_at_1"] == 0.0
    assert plots.pr_curves(frame.curves, "t")[:4] == b"\x89PNG"
    assert plots.ground_truth_plot(frame.along_route, frame.unit, "t")[:4] == b"\x89PNG"


# -- 6. outputs never replace inputs ---------------------------------------------------------------------------
def test_no_command_writes_over_its_input(tmp_path, run_cli, sample_summer, sample_trained):
    model, matches = sample_trained
    rec = tmp_path / "s.mcap"
    shutil.copyfile(sample_summer, rec)
    before = rec.read_bytes()
    (tmp_path / "hard.mcap").hardlink_to(rec)
    (tmp_path / "soft.mcap").symlink_to(rec)
    for out in (rec, tmp_path / "hard.mcap", tmp_path / "soft.mcap"):
        assert_bad_input(run_cli("train", rec, "-o", out, "--overwrite", "--scales", "10,20"), "the input")
        assert_bad_input(run_cli("match", model, rec, "-o", out, "--overwrite"), "the input")
        assert_bad_input(run_cli("convert", rec, "-o", out, "--overwrite"), "the input")
    m = tmp_path / "matches.mcap"
    shutil.copyfile(matches, m)
    assert_bad_input(run_cli("evaluate", m, "-o", m, "--overwrite"), "the input")
    folder = tmp_path / "summer"
    shutil.copytree(SAMPLE / "summer", folder)
    assert_bad_input(run_cli("run", folder, SAMPLE / "winter", "-o", folder, "--overwrite"), "is the input")
    assert_bad_input(run_cli("run", folder, SAMPLE / "winter", "-o", tmp_path, "--overwrite"), "holds the input")
    assert rec.read_bytes() == before and len(list(folder.iterdir())) == len(list((SAMPLE / "summer").iterdir()))


# -- 7, 8. convert keeps what it cannot place; damage is named as damage -----------------------------------------
def _two_camera_bag(path: Path, frames: int = 6) -> None:
    from mcaplace.io import foxglove as fg
    from mcaplace.io.schemas import CompressedImage

    pngs = sorted((SAMPLE / "summer").glob("*.png"))[:frames]
    with RecordingWriter(path) as w:
        w.protobuf_channel("/front/image_raw", CompressedImage)
        w.protobuf_channel("/camera/image/compressed", CompressedImage)
        for i, p in enumerate(pngs):
            t = (i + 1) * 10**9
            w.write("/front/image_raw", t, fg.compressed_image(t, p.read_bytes(), "png"))
            w.write("/camera/image/compressed", t + 1, fg.compressed_image(t, p.read_bytes(), "png"))


def test_convert_keeps_an_input_channel_named_like_its_output(tmp_path, run_cli):
    bag, out = tmp_path / "bag.mcap", tmp_path / "out.mcap"
    _two_camera_bag(bag)
    r = run_cli("convert", bag, "-o", out, "--topic", "/front/image_raw")
    assert r.code == 0, r.err
    assert "/input/camera/image/compressed" in r.err
    with open_recording(out) as rec:
        counts = {c.topic: c.message_count for c in rec.channels()}
        assert counts["/camera/image/compressed"] == 6 and counts["/input/camera/image/compressed"] == 6
        assert rec.image_topic() == "/camera/image/compressed"  # the one convert wrote, by its metadata


def test_a_file_cut_inside_its_only_chunk_is_called_damaged(tmp_path, run_cli):
    bag = tmp_path / "bag.mcap"
    _two_camera_bag(bag, frames=3)  # one chunk
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bag.read_bytes()[:len(bag.read_bytes()) // 2])
    r = run_cli("convert", cut, "-o", tmp_path / "out.mcap")
    assert_bad_input(r, "cut.mcap", "damaged before any message could be read")


# -- 9. a model's arrays are checked before they are read ----------------------------------------------------------
def _rewrite_model(src: Path, dst: Path, member: str, header_shape: tuple, payload: bytes) -> None:
    with open_recording(src) as rec:
        att = {a.name: a.data for a in rec.attachments()}
    buf = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(att["arrays.npz"])) as zin, zipfile.ZipFile(buf, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == member:
                head = io.BytesIO()
                np.lib.format.write_array_header_1_0(head, {"descr": "<f8", "fortran_order": False,
                                                            "shape": header_shape})
                data = head.getvalue() + payload
            zout.writestr(info, data)
    with RecordingWriter(dst) as w:
        w.attach("model.json", "application/json", att["model.json"])
        w.attach("arrays.npz", "application/x-npz", buf.getvalue())


def test_a_crafted_array_header_is_refused_before_reading(tmp_path, run_cli, sample_trained, sample_winter):
    model, _ = sample_trained
    huge = tmp_path / "huge.mcap"
    _rewrite_model(model, huge, "scale0_intercept.npy", (10**11,), b"\0" * 80)
    r = run_cli("match", huge, sample_winter, "-o", tmp_path / "o.mcap")
    assert_bad_input(r, "huge.mcap", "header says")
    assert "MemoryError" not in r.err
    other = tmp_path / "other.mcap"
    _rewrite_model(model, other, "scale0_intercept.npy", (5,), b"\0" * 40)  # consistent, but not as declared
    assert_bad_input(run_cli("match", other, sample_winter, "-o", tmp_path / "o.mcap"), "scale0_intercept", "declared")


# -- 10, 12, 17. options and messages ---------------------------------------------------------------------------------
BAD_OPTIONS = [
    (["train", "{rec}", "-o", "{out}", "--pca-components", "0"], "--pca-components"),
    (["train", "{rec}", "-o", "{out}", "--pca-components", "1.5"], "--pca-components"),
    (["train", "{rec}", "-o", "{out}", "--pca-components", "-0.5"], "--pca-components"),
    (["train", "{rec}", "-o", "{out}", "--jobs", "-3"], "--jobs"),
    (["train", "{rec}", "-o", "{out}", "--scales", ""], "--scales"),
    (["train", "{rec}", "-o", "{out}", "--scales", "10,10,20"], "twice"),
    (["train", "{rec}", "-o", "{out}", "--scales", "-5,10"], "at least 1"),
    (["train", "{rec}", "-o", "{out}", "--finest", "5", "--scales", "10,20"], "not both"),
    (["train", "{rec}", "-o", "{out}", "--ratio", "1.4"], "both --finest and --ratio"),
    (["train", "{rec}", "-o", "{out}", "--features", "sift"], "--features"),
    (["train", "{rec}", "-o", "{out}", "--negatives", "0"], "--negatives"),
    # An option the chosen recogniser would not use is refused, not ignored.
    (["train", "{rec}", "-o", "{out}", "--config", "paper", "--sequence-length", "5"],
     "--sequence-length: applies to the default recogniser"),
    (["train", "{rec}", "-o", "{out}", "--config", "paper", "--decision", "lines"],
     "--decision: applies to the default recogniser"),
    (["train", "{rec}", "-o", "{out}", "--firing", "platt"], "--firing: applies to --config paper"),
    (["train", "{rec}", "-o", "{tmp}/"], "ends in a separator"),
    (["train", "{rec}", "-o", "{tmp}"], "is a folder"),
    (["evaluate", "{matches}", "-o", "{out}", "--tolerance", "-1"], "--tolerance"),
    (["evaluate", "{matches}", "-o", "{out}", "--segment-tolerance", "-3"], "--segment-tolerance"),
    (["evaluate", "{matches}", "-o", "{out}", "--baseline-length", "0"], "--baseline-length"),
    (["evaluate", "{matches}", "-o", "{out}", "--baseline-length", "100000"], "--baseline-length"),
    (["evaluate", "{matches}", "-o", "{out}", "--metres", "-2"], "--metres"),
    (["batch", "{tmp}/m.toml", "-o", "{out}", "--workers", "0"], "--workers"),
    (["convert", "{rec}", "-o", "{out}", "--every", "0"], "--every"),
    (["convert", "{rec}", "-o", "{out}", "--fps", "-1"], "--fps"),
]


@pytest.mark.parametrize("args, words", BAD_OPTIONS, ids=[" ".join(a[3:]) or "empty" for a, _ in BAD_OPTIONS])
def test_bad_option_values_are_one_line_with_exit_2(tmp_path, run_cli, sample_summer, sample_trained, args, words):
    fill = {"rec": sample_summer, "out": tmp_path / "out.mcap", "matches": sample_trained[1], "tmp": tmp_path}
    r = run_cli(*[a.format(**fill) for a in args])
    assert r.code == 2, (r.code, r.err)
    assert len(r.err.strip().splitlines()) == 1 and words in r.err and "Traceback" not in r.err, r.err
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_ground_truth_tables_are_checked(tmp_path, run_cli, sample_trained):
    _, matches = sample_trained
    bad = tmp_path / "ab.csv"
    bad.write_text("a,b\n0,0\n1,1\n")
    assert_bad_input(run_cli("evaluate", matches, "-o", tmp_path / "r", "--ground-truth", bad), "ab.csv",
                     "query and reference")
    few = tmp_path / "few.csv"
    few.write_text("query,reference\n" + "".join(f"{i},{i}\n" for i in range(150, 158)))  # one segment
    r = run_cli("evaluate", matches, "-o", tmp_path / "r2", "--ground-truth", few)
    assert r.code == 0, r.err
    assert "covers 8 of 300 query frames" in r.err
    r = run_cli("evaluate", matches, "-o", tmp_path / "r3", "--ground-truth", few, "--level", "segment")
    assert r.code == 0 and "covers 1 of 40 query segments" in r.err


def test_help_says_what_each_option_is_with_an_example(run_cli):
    from mcaplace.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, p in sub.choices.items():
        text = p.format_help()
        assert "example:\n  mcaplace " + name in text, name
        for action in p._actions:
            if action.dest != "help":
                assert action.help, (name, action.dest)
    assert "--overwrite" not in sub.choices["info"].format_help()
    train = sub.choices["train"].format_help()
    assert "{pca,gist}" in train and "{paper,coarse,fixed}" in train and "{frames,time,distance}" in train
    assert "{default,paper}" in train
    assert "query,reference" in " ".join(sub.choices["evaluate"].format_help().split())


# -- 11, 13, 14, 16. what the output and the logs say ---------------------------------------------------------
@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_outputs_and_logs_name_final_paths(tmp_path, run_cli):
    out = tmp_path / "out"
    r = run_cli("run", SAMPLE / "summer", SAMPLE / "winter", "-o", out, "--fps", "1", "--gps", SAMPLE / "gps.csv",
                "--scales", "10,20", "--grid", "coarse", "--ground-truth", "position", "--metres", "300")
    assert r.code == 0, r.err
    assert ".tmp" not in r.err + r.out and ".partial" not in r.err + r.out
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    assert metrics["matches"] == str(out / "matches.mcap")
    with open_recording(out / "matches.mcap") as rec:
        meta = rec.metadata()["mcaplace.match"]
    # The query as the user gave it: run keeps no converted copy of it (matches.mcap carries its channels).
    assert meta["model"] == str(out / "model.mcap") and meta["query"] == str(SAMPLE / "winter")
    assert not (out / "query.mcap").exists()
    assert "tolerance 300 m" in r.out  # position truth: the radius, not "0 frames"


def test_info_and_train_say_how_many_svms_are_trivial(tmp_path, run_cli, sample_trained, sample_summer):
    model, _ = sample_trained
    r = run_cli("info", model)
    assert r.code == 0 and "SVM arrays:" in r.out and "trivial" in r.out
    info = json.loads(run_cli("info", model, "--json").out)
    assert [row["segments"] for row in info["svms"]] == [10, 20, 40]
    assert all(isinstance(row["trivial"], int) for row in info["svms"])


def test_progress_bar_clock_moves_between_items(monkeypatch):
    import pty

    from mcaplace import progress

    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a terminal 100 columns wide
    stream = os.fdopen(slave, "w")
    monkeypatch.setattr(sys, "stderr", stream)
    monkeypatch.setattr(progress, "_quiet", False)
    with progress.work_bar("train SVMs", 10, "frame", refresh=0.05) as bar:
        time.sleep(0.6)  # one long item: no update, yet the bar is redrawn
        bar.update(10)
    stream.flush()
    import select
    text = ""
    while select.select([master], [], [], 0.5)[0]:  # a pty passes data on asynchronously
        text += os.read(master, 1 << 16).decode(errors="replace")
    stream.close()
    os.close(master)
    assert text.count("\r") >= 5, text


# -- the README's and the documentation's promises --------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]


def test_the_option_tables_are_current():
    from mcaplace.options import BEGIN, END, option_tables

    text = (ROOT / "docs" / "commands.md").read_text()
    assert BEGIN + option_tables() + END in text, \
        "docs/commands.md's option tables are stale: python -m mcaplace.options docs/commands.md"


def test_the_documentation_site_builds_strictly(tmp_path):
    """`mkdocs build --strict`: a broken link, a missing anchor or a page left out of the site fails."""
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-f", str(ROOT / "mkdocs.yml"),
                        "-d", str(tmp_path / "site")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    pages = {p.stem for p in (ROOT / "docs").glob("*.md")}
    nav = (ROOT / "mkdocs.yml").read_text()
    assert all(f"{page}.md" in nav for page in pages), "a page in docs/ that the site's nav leaves out"
    assert (tmp_path / "site" / "commands" / "index.html").is_file()


def test_every_documented_command_parses():
    """Each `mcaplace ...` line of a code block in the README or the documentation is a command the parser
    takes as written (a required option left out, a renamed one or a wrong value fails here). Every block
    is also run: the step-by-step block below, the Python example in test_robotics, the live lines in
    test_live and the manifest with its cluster commands in test_batch."""
    import contextlib
    import shlex

    from mcaplace.cli import build_parser

    commands = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for block in re.findall(r"```[a-z]*\n(.*?)```", page.read_text(), re.S):
            for line in block.splitlines():
                command = line.strip().split(" #", 1)[0].strip()
                if command.startswith("mcaplace ") and "..." not in command:
                    commands.append((page.name, command))
    assert len(commands) >= 15
    for page, command in commands:
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                build_parser().parse_args(shlex.split(command)[1:])
        except SystemExit:
            pytest.fail(f"{page}: {command}: {err.getvalue().strip()}")


def test_the_readme_links_to_pages_that_exist():
    links = re.findall(r"\]\((docs/[^)#]+)", (ROOT / "README.md").read_text())
    assert links and all((ROOT / link).exists() for link in links), links


def test_ci_runs_the_readme_set_up_lines_in_order():
    readme = (ROOT / "README.md").read_text()
    lines = [line.strip() for line in readme.splitlines() if line.startswith("    python3 -m venv .venv")]
    assert len(lines) == 2 and lines[0].endswith("mcaplace demo") and lines[1].endswith("python -m pytest")
    ci = (ROOT / ".ci" / "run").read_text()
    first, second = lines[0], lines[1].removesuffix(" && python -m pytest")
    assert first in ci and second in ci and ci.index(first) < ci.index(second)
    assert "cd / && mcaplace --version" in ci


def test_the_readme_step_by_step_pipeline_pastes(tmp_path, run_cli, monkeypatch):
    """The README's step-by-step commands, as written (the sample's folders and GPS for summer/, winter/ and
    route.csv), in an empty folder: each succeeds and the report they end with opens alone (issue #35)."""
    import shlex

    readme = (ROOT / "README.md").read_text()
    block = readme.split("## The pipeline", 1)[1].split("```")[3]  # the second block: the commands
    guide = (ROOT / "docs" / "getting-started.md").read_text().split("## The pipeline", 1)[1].split("```")[3]
    assert guide == block, "docs/getting-started.md's step-by-step commands differ from the README's"
    commands = [line.split("#", 1)[0].strip() for line in block.splitlines()]
    commands = [c for c in commands if c.startswith("mcaplace ")]
    assert [c.split()[1] for c in commands] == ["convert", "convert", "train", "match", "evaluate", "layout"]
    here = {"summer/": str(SAMPLE / "summer"), "winter/": str(SAMPLE / "winter"), "route.csv": str(SAMPLE / "gps.csv")}
    monkeypatch.chdir(tmp_path)
    for command in commands:
        args = [here.get(a, a) for a in shlex.split(command)[1:]]
        r = run_cli(*args, "-q")
        assert r.code == 0, (command, r.err)
    layout = json.loads((tmp_path / "layout.json").read_text())
    with open_recording(tmp_path / "report" / "report.mcap") as rec:
        topics = set(rec.topics())
    assert layout["configById"]["Image!answer"]["imageMode"]["imageTopic"] in topics


def test_messages_name_the_problem_and_the_next_step(tmp_path, run_cli, sample_default, sample_summer):
    """Issue #35: each refusal says what is wrong and what to do instead, in one line (exit 2)."""
    model = sample_default[0]
    assert_bad_input(run_cli("match", model, model, "-o", tmp_path / "m.mcap"), "is a model", "recording")
    assert_bad_input(run_cli("train", SAMPLE / "summer", "-o", tmp_path / "t.mcap"), "mcaplace convert", "mcaplace run")
    assert_bad_input(run_cli("convert", SAMPLE / "summer", "-o", tmp_path / "c.mcap", "--gps", tmp_path),
                     "is a folder, not a CSV")
    assert_bad_input(run_cli("train", sample_summer, "-o", tmp_path / "s.mcap", "--scales", "15", "40", "85"),
                     "commas", "15,40,85")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert_bad_input(run_cli("live", model, sample_summer, "--port", port, "--rate", "max"), "--port 0")


def test_info_shows_names_escaped(tmp_path, run_cli):
    """A topic, an attachment or a metadata name holding a newline or a terminal escape sequence reaches
    the terminal escaped, not raw (it could clear the screen or forge an `mcaplace: error:` line)."""
    from mcaplace.io.schemas import Log
    from mcaplace.io import foxglove as fg

    evil = "/cam\x1b[2J\nmcaplace: error: forged"
    path = tmp_path / "evil.mcap"
    with RecordingWriter(path) as out:
        out.protobuf_channel(evil, Log)
        out.write(evil, 1, fg.log(1, "hi"))
        out.attach("a\x1b]0;title\x07", "text/plain", b"x")
        out.add_metadata("m\x1b[31m", {"k": "v"})
    r = run_cli("info", path)
    assert r.code == 0, r.err
    assert "\x1b" not in r.out and "\x07" not in r.out
    assert not any(line.startswith("mcaplace: error:") for line in r.out.splitlines())
    assert "\\x1b[2J\\nmcaplace: error: forged" in r.out


def test_an_output_that_is_a_dangling_symlink_is_refused_before_any_work(tmp_path, run_cli, sample_summer):
    from conftest import assert_bad_input

    link = tmp_path / "model.mcap"
    link.symlink_to(tmp_path / "nowhere" / "model.mcap")
    r = run_cli("train", sample_summer, "-o", link)
    assert_bad_input(r, "model.mcap", "dangling")
    assert "INFO" not in r.err and link.is_symlink()  # refused before any work, the link left as it was


def test_a_signal_while_the_command_loads_prints_no_traceback(tmp_path, sample_summer):
    """SIGINT at any moment once the interpreter runs (the command line's imports, the parsing, the
    command) ends it with 130 and no traceback from mcaplace's code (issue #35). (Inside Python's own
    start-up, before mcaplace's first line runs, a signal is Python's to report.)"""
    args = ["train", str(sample_summer), "-o", str(tmp_path / "m.mcap"), "--no-cache", "--overwrite"]
    start = ("import sys, runpy; print('go', flush=True); sys.argv = ['mcaplace'] + sys.argv[1:]; "
             "runpy.run_module('mcaplace', run_name='__main__')")
    for delay in (0.0, 0.01, 0.03, 0.08, 0.2, 0.5):
        # SIGINT at its default, as a terminal's Ctrl-C finds it: a test run started in the background of a
        # non-interactive shell hands it on ignored, and a signal before mcaplace's first line is then lost.
        proc = subprocess.Popen([PY, "-c", start, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        assert proc.stdout.readline() == "go\n"  # the interpreter is up: mcaplace's imports come next
        time.sleep(delay)  # the moment of the signal is what varies here, not a wait for an event
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        # Before mcaplace._entry's first line (runpy finding the package: a millisecond) the signal is
        # Python's; from there on none of mcaplace's code shows a traceback.
        ours = ("mcaplace/_entry.py", "mcaplace/cli.py", "mcaplace/stages", "mcaplace/options/")
        assert not any(f in err for f in ours), (delay, proc.returncode, err)
        assert proc.returncode == 130 or "Traceback" in err, (delay, proc.returncode, err)
    assert not (tmp_path / "m.mcap").exists()
