"""`mcaplace batch`: a manifest on a real LocalCluster and on separate scheduler/worker processes."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import SAMPLE, assert_bad_input
from mcaplace.batch.manifest import load_manifest

MANIFEST = """
[defaults]
features = "pca"
scales = [10, 20]
fps = 1
grid = "coarse"
gps = "data/gps.csv"
tolerance = 2

[[route]]
name = "summer-winter"
reference = "data/summer"
queries = ["data/winter", "data/broken.mcap"]

[[route]]
name = "winter-summer"
reference = "data/winter"
queries = ["data/summer*"]
scales = [10, 20]
"""


@pytest.fixture
def workspace(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(SAMPLE, data)
    (data / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + os.urandom(300))  # a recording cut to pieces
    (tmp_path / "m.toml").write_text(MANIFEST)
    return tmp_path


def _outputs(out: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.name != "summary.parquet"}


def _check(out: Path, r):
    table = pq.read_table(out / "summary.parquet").to_pylist()
    assert len(table) == 3
    by_query = {(row["route"], Path(row["query"]).name): row for row in table}
    ok = by_query[("summer-winter", "winter")]
    assert ok["status"] == "ok" and ok["error"] == "" and ok["auc"] is not None
    assert ok["method"] == "mcaplace" and ok["level"] == "frame"
    assert ok["recall_at_1"] is not None and ok["recall_at_100p"] is not None and ok["seqslam_auc"] is not None
    broken = by_query[("summer-winter", "broken.mcap")]
    assert broken["status"] == "failed" and "broken.mcap" in broken["error"]
    assert by_query[("winter-summer", "summer")]["status"] == "ok"
    for route in ("summer-winter", "winter-summer"):
        assert len(list((out / route).glob("model-*.mcap"))) == 1
    assert len(list((out / "summer-winter" / "matches").glob("*.mcap"))) == 1
    assert "1 of 3 queries failed" in r.err and r.code == 2


@pytest.mark.slow  # end to end, over 5 s: run by .ci/run (python -m pytest -m slow)
def test_local_cluster_with_a_broken_query_then_rerun(workspace, run_cli):
    out = workspace / "out"
    busy = socket.socket()  # another cluster's dashboard port: no warning may reach the user
    try:
        busy.bind(("127.0.0.1", 8787))
        busy.listen()
    except OSError:
        pass
    try:
        r = run_cli("batch", workspace / "m.toml", "-o", out, "--workers", "2", "-q")
    finally:
        busy.close()
    _check(out, r)
    assert "8787" not in r.err and "Warning" not in r.err, r.err
    # Feature caches stay inside the output folder; nothing is written beside the inputs.
    assert not list((workspace / "data").rglob("*.features.arrow"))
    assert list(out.glob("*/cache/*.features.arrow"))
    before = _outputs(out)
    first = pq.read_table(out / "summary.parquet").to_pylist()
    r = run_cli("batch", workspace / "m.toml", "-o", out, "--workers", "2", "-q")
    _check(out, r)
    assert _outputs(out) == before  # nothing recomputed
    # ... and the table says so: done before, with what the work cost when it was done, the failure's
    # message under the table, not in it.
    table = pq.read_table(out / "summary.parquet").to_pylist()
    assert [row["done_before"] for row in table].count(True) == 2
    assert {(r["route"], r["query"]): r["seconds"] for r in table if r["done_before"]} == {
        (r["route"], r["query"]): r["seconds"] for r in first if r["done_before"] is False and r["status"] == "ok"}
    assert all(r["seconds"] > 0 for r in table if r["done_before"])
    lines = r.out.splitlines()
    assert "2 of 3 queries done before, skipped" in r.out and any(line.startswith("(1) summer-winter / broken.mcap:") for line in lines)
    assert max(len(line) for line in lines if "broken.mcap:" not in line) < 140
    # A changed option redoes what depends on it, and only that.
    (workspace / "m.toml").write_text(MANIFEST.replace("tolerance = 2", "tolerance = 1"))
    run_cli("batch", workspace / "m.toml", "-o", out, "--workers", "2", "-q")
    after = _outputs(out)
    models = [p for p in before if "model-" in p]
    assert all(after[p] == before[p] for p in models)
    assert len([p for p in after if "/reports/" in p and p.endswith("metrics.json")]) == 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # end to end, over 5 s: run by .ci/run (python -m pytest -m slow)
def test_separate_scheduler_and_workers(workspace, run_cli):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched = _scheduler(port)
    # Workers started as Dask's documentation starts them: `dask worker ADDRESS`, each under its nanny, in a
    # daemon process (which may not start processes of its own). Two, then one: fits as tasks, then threads.
    worker = _workers(address, 2, workspace)
    try:
        _wait_for_workers(address, 2)
        out = workspace / "out"
        r = run_cli("batch", workspace / "m.toml", "-o", out, "--scheduler", address, "-q")
        _check(out, r)
        _stop(worker)
        worker = _workers(address, 1, workspace)
        _wait_for_workers(address, 1, exactly=True)
        r = run_cli("batch", workspace / "m.toml", "-o", workspace / "out1", "--scheduler", address, "-q")
        _check(workspace / "out1", r)
    finally:
        _stop(worker, sched)


def _scheduler(port: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                             str(port), "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _workers(address: str, n: int, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", str(n),
                             "--nthreads", "1", "--no-dashboard"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=cwd)


def _wait_for_workers(address: str, n: int, exactly: bool = False) -> None:
    from distributed import Client

    deadline = time.time() + 60
    while time.time() < deadline:
        try:
            with Client(address, timeout="5s") as c:
                count = len(c.scheduler_info()["workers"])
                if count == n or (count >= n and not exactly):
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise AssertionError(f"{n} workers did not join {address}")


def _wait_for_port(port: int, seconds: float = 60) -> None:
    """Until something listens on 127.0.0.1:port (a scheduler just started)."""
    _wait_for(lambda: _listening(port), f"a listener on port {port}", seconds)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _wait_for(ready, what: str, seconds: float = 60) -> None:
    """Poll `ready()` until it is true: the event a test needs, within a limit."""
    deadline = time.time() + seconds
    while not ready():
        if time.time() > deadline:
            raise AssertionError(f"no {what} within {seconds:g} s")
        time.sleep(0.1)


def _stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()


MANY = """
[defaults]
fps = 1
tolerance = 2
"""


def _many_routes(workspace: Path, n: int) -> Path:
    """n routes of the sample (default recogniser), each its own reference and query copy."""
    text = MANY
    for k in range(n):
        for season in ("summer", "winter"):
            dst = workspace / "many" / f"{season}{k}"
            if not dst.exists():
                shutil.copytree(SAMPLE / season, dst)
        text += f'[[route]]\nname = "r{k}"\nreference = "many/summer{k}"\nqueries = ["many/winter{k}"]\n'
    (workspace / "many.toml").write_text(text)
    return workspace / "many.toml"


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_real_dask_faults_a_lost_scheduler_a_silent_address_and_ctrl_c(workspace, run_cli):
    """Found with real `dask scheduler` / `dask worker` processes: the scheduler killed mid-batch is exit 2
    with what finished kept; an address that accepts connections and never answers fails within
    --worker-timeout; after Ctrl-C nothing more is written into the output folder."""
    manifest = _many_routes(workspace, 6)
    out = workspace / "lost"
    with _cluster(workspace) as (address, sched):
        batch = _batch(manifest, out, address, "--worker-timeout", "5")
        deadline = time.time() + 120
        while time.time() < deadline and len(list(out.glob("*/reports/*/metrics.json"))) < 2:
            time.sleep(0.2)
        time.sleep(1.0)  # the first results have reached the batch
        sched.kill()  # mid-batch: some queries finished, others not
        _, err = batch.communicate(timeout=120)
    assert batch.returncode == 2, err
    assert "Traceback" not in err and "scheduler was lost" in err and "rerun to continue" in err, err
    rows = pq.read_table(out / "summary.parquet").to_pylist()
    assert 1 <= len([r for r in rows if r["status"] == "ok"]) < 6
    assert len(list(out.glob("*/reports/*/metrics.json"))) >= 2  # what finished is kept
    # Something accepts connections there and never answers: an error within the timeout, not a hang.
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen()
    try:
        t = time.monotonic()
        r = run_cli("batch", manifest, "-o", workspace / "silent", "--scheduler",
                    f"tcp://127.0.0.1:{silent.getsockname()[1]}", "--worker-timeout", "3")
        assert time.monotonic() - t < 15
        assert_bad_input(r, "--scheduler", "cannot reach the Dask scheduler")
    finally:
        silent.close()
    # Ctrl-C: exit 130, and the workers write nothing more into the output folder.
    out = workspace / "interrupted"
    with _cluster(workspace) as (address, _):
        batch = _batch(manifest, out, address)
        deadline = time.time() + 120
        while time.time() < deadline and not list(out.glob("*/model-*.mcap")):
            time.sleep(0.2)
        batch.send_signal(signal.SIGINT)
        _, err = batch.communicate(timeout=60)
        assert batch.returncode == 130, err
        # A task still running may finish after this, see the batch gone and remove its output: nothing may
        # appear that stays. An absence is only seen over time: 10 s, longer than a task of this route.
        written = {p for p in out.rglob("*") if p.is_file() and not p.name.endswith(".seconds.json")}
        time.sleep(10)
        assert {p for p in out.rglob("*") if p.is_file() and not p.name.endswith(".seconds.json")} <= written
        assert not list(out.glob(".batch-*.lease"))


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_worker_that_joins_late_and_a_scheduler_that_restarts(workspace):
    """A batch started before any worker waits (within --worker-timeout) and runs once one joins; a
    scheduler killed and started again mid-batch loses its tasks, and the batch submits what it forgot
    again (finished outputs are skipped) and finishes every query."""
    manifest = _many_routes(workspace, 4)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched, worker = _scheduler(port), None
    try:
        _wait_for_port(port)
        batch = _batch(manifest, workspace / "late", address, "--worker-timeout", "60")
        _wait_for(lambda: list((workspace / "late").glob(".batch-*.lease")), "the batch's lease")  # it has started
        worker = _workers(address, 2, workspace)
        _, err = batch.communicate(timeout=300)
        assert batch.returncode == 0, err
        assert all(r["status"] == "ok" for r in pq.read_table(workspace / "late" / "summary.parquet").to_pylist())
        out = workspace / "restarted"
        batch = _batch(manifest, out, address, "--worker-timeout", "60")
        deadline = time.time() + 120
        while time.time() < deadline and not list(out.glob("*/reports/*/metrics.json")):
            time.sleep(0.2)
        sched.kill()
        sched.wait(timeout=20)
        sched = _scheduler(port)  # at the same address: the batch finds it again
        # Workers whose scheduler went away end; their supervisor (systemd, Kubernetes) starts them again.
        _stop(worker)
        worker = _workers(address, 2, workspace)
        _, err = batch.communicate(timeout=400)
        assert batch.returncode == 0, err
        rows = pq.read_table(out / "summary.parquet").to_pylist()
        assert len(rows) == 4 and all(r["status"] == "ok" for r in rows), rows
    finally:
        _stop(*[p for p in (worker, sched) if p is not None])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_relative_output_folder_on_workers_started_elsewhere(workspace, tmp_path):
    """`batch m.toml -o out --scheduler ...` from one folder, the `dask worker`s started in another: every
    path the workers get is absolute, and every query is done (issue #35: all were cancelled)."""
    manifest = _many_routes(workspace, 2)
    elsewhere = tmp_path / "workers-home"
    elsewhere.mkdir()
    with _cluster(elsewhere) as (address, _):
        batch = subprocess.Popen([sys.executable, "-m", "mcaplace", "batch", str(manifest), "-o", "relative-out",
                                  "--scheduler", address, "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, cwd=workspace)
        _, err = batch.communicate(timeout=400)
    assert batch.returncode == 0, err
    rows = pq.read_table(workspace / "relative-out" / "summary.parquet").to_pylist()
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows), rows
    assert not list(elsewhere.rglob("*.mcap"))  # nothing of the batch was written where the workers run


@contextlib.contextmanager
def _cluster(cwd: Path, n: int = 2):
    """A `dask scheduler` and `dask worker --nworkers n` of their own on 127.0.0.1: (address, scheduler)."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched, worker = _scheduler(port), _workers(address, n, cwd)
    try:
        _wait_for_workers(address, n)
        yield address, sched
    finally:
        _stop(worker, sched)


def _batch(manifest: Path, out: Path, address: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mcaplace", "batch", str(manifest), "-o", str(out), "--scheduler",
                             address, "-q", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow  # a local cluster end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
@pytest.mark.timeout(180)
def test_ctrl_c_during_training_on_a_local_cluster_says_one_line(tmp_path, sample_summer, sample_winter):
    """Issue #35 item 16: Ctrl-C while a local cluster's workers train (their SVM fits spread through a
    worker_client) ends with 130 and mcaplace's one line: no "Exception ignored ... IOLoop is closed"
    tracebacks from distributed in the workers as they end."""
    manifest = tmp_path / "m.toml"
    manifest.write_text(f'[[route]]\nname = "a"\nreference = "{sample_summer}"\nqueries = ["{sample_winter}"]\n'
                        f'[[route]]\nname = "b"\nreference = "{sample_winter}"\nqueries = ["{sample_summer}"]\n')
    out = tmp_path / "out"
    batch = subprocess.Popen([sys.executable, "-m", "mcaplace", "batch", str(manifest), "-o", str(out), "--workers", "2"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("*/cache/*.features.arrow")) and batch.poll() is None:
        time.sleep(0.05)  # the event: a reference is described, its SVMs are being fitted
    time.sleep(0.3)
    batch.send_signal(signal.SIGINT)
    _, err = batch.communicate(timeout=60)
    assert batch.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err


def test_manifest_errors_name_the_line(tmp_path, run_cli):
    m = tmp_path / "m.toml"
    cases = [
        ('[defaults]\nscales = "big"\n[[route]]\nname="a"\nreference="x"\nqueries=["y"]\n', "line 2", "scales"),
        ('[defaults]\nfeatures = "pca"\ncolour = 3\n[[route]]\nname="a"\nreference="x"\nqueries=["y"]\n',
         "line 3", "unknown option 'colour'"),
        ('[[route]]\nname = "../escape"\nreference = "x"\nqueries = ["y"]\n', "line 2", "route name"),
        ('[[route]]\nname = "a"\nqueries = ["y"]\n', "line 1", "no 'reference'"),
        ("[[route]\nname = 1\n", "m.toml", "not valid TOML"),
        ('[[route]]\nname = "a"\nreference = "m.toml"\nqueries = ["nothing-*.mcap"]\n', "line 4", "matches no file"),
        # A file an option names must exist, whether or not the recordings need it (issue #35 item 16).
        ('[defaults]\ngps = "gone.csv"\n[[route]]\nname = "a"\nreference = "m.toml"\nqueries = ["m.toml"]\n',
         "line 2", "gps:", "gone.csv is not a file"),
        ('[[route]]\nname = "a"\nreference = "m.toml"\nqueries = ["m.toml"]\nground_truth = "truth.csv"\n',
         "line 5", "ground_truth:", "truth.csv is not a file"),
    ]
    for text, *words in cases:
        m.write_text(text)
        assert_bad_input(run_cli("batch", m, "-o", tmp_path / "out"), "m.toml", *words)
    assert not (tmp_path / "out").exists()


def test_paths_stay_inside_the_output_folder(tmp_path):
    from mcaplace.batch.graph import inside, plan_routes
    from mcaplace.errors import McaplaceError

    (tmp_path / "ref.mcap").write_bytes(b"")
    (tmp_path / "m.toml").write_text(f'[[route]]\nname = "r"\nreference = "{tmp_path / "ref.mcap"}"\n'
                                     'queries = ["../../q/../x.mcap"]\n')
    routes = load_manifest(tmp_path / "m.toml")
    out = tmp_path / "out"
    out.mkdir()
    for t in (t for group in plan_routes(routes, out) for t in group):
        for a in t["args"]:
            if isinstance(a, str) and a.startswith(str(tmp_path)) and ("/out/" in a):
                assert Path(a).resolve().is_relative_to(out.resolve())
    link = out / "link"
    link.symlink_to(tmp_path)
    with pytest.raises(McaplaceError, match="outside the output folder"):
        inside(out, "link", "x.mcap")
    with pytest.raises(McaplaceError, match="outside the output folder"):
        inside(out, "..", "x.mcap")
    with pytest.raises(McaplaceError, match="outside the output folder"):
        inside("s3://bucket/out", "..", "x.mcap")
    assert inside("s3://bucket/out/", "r", "model.mcap") == "s3://bucket/out/r/model.mcap"


BAG_MANIFEST = """
[defaults]
time = "header"
odometry_topic = "/odom_b"
tolerance = 2

[[route]]
name = "bags"
reference = "bags/summer"
queries = ["bags/winter*"]

[[route]]
name = "own-descriptors"
reference = "bags/summer"
queries = ["bags/winter"]
features = "gist"
descriptors = "tables/{stem}.parquet"
"""


@pytest.mark.slow  # end to end, over 5 s: run by .ci/run (python -m pytest -m slow)
def test_ros2_bag_folders_and_descriptor_tables(tmp_path, run_cli):
    from mcaplace.io import open_recording
    from mcaplace.outputs.modelfile import read_model
    from test_robotics import _gist_table, write_bag

    for season in ("summer", "winter"):
        write_bag(tmp_path / "bags" / season, n=40, splits=2, season=season)
        (tmp_path / "tables").mkdir(exist_ok=True)
        _gist_table(tmp_path / "bags" / season, tmp_path / "tables" / f"{season}.parquet")
    (tmp_path / "m.toml").write_text(BAG_MANIFEST)
    out = tmp_path / "out"
    r = run_cli("batch", tmp_path / "m.toml", "-o", out, "--workers", "1", "-q")
    assert r.code == 0, r.err
    rows = {row["route"]: row for row in pq.read_table(out / "summary.parquet").to_pylist()}
    assert rows["bags"]["status"] == "ok" and rows["own-descriptors"]["status"] == "ok", rows
    assert rows["bags"]["recall_at_1"] > 0.5 and rows["own-descriptors"]["recall_at_1"] > 0.5
    model = read_model(next((out / "bags").glob("model-*.mcap")))
    assert model.reference.sources["odometry_topic"] == "/odom_b" and model.reference.sources["time"] == "header"
    assert np.isclose(model.reference_distances[-1], 2.0 * 39, atol=0.5)  # /odom_b moves 2 m a frame
    given = read_model(next((out / "own-descriptors").glob("model-*.mcap")))
    assert given.conf.given.name == "gist" and given.conf.given.dim == 512
    with open_recording(next((out / "bags" / "matches").glob("*.mcap"))) as rec:
        times = rec.message_times("/mcaplace/match")
    assert times[0] == 9_900_000_000  # the query's header stamps, not its log times
    # A manifest whose table cannot tell the recordings apart is refused.
    (tmp_path / "m2.toml").write_text(BAG_MANIFEST.replace("{stem}", "summer"))
    assert_bad_input(run_cli("batch", tmp_path / "m2.toml", "-o", out), "m2.toml", "{stem}")


def test_advice_names_the_manifest_key():
    """Issue #20: in a batch, "pass --skip-bad" is a manifest key, not a flag the user never typed."""
    from mcaplace.stages.batch_tasks import _failed

    error = _failed("winter/0100.png: unreadable image (bad); pass --skip-bad to skip such files", 0.0)["error"]
    assert "set skip_bad = true in the manifest" in error and "--skip-bad" not in error
    assert "pass --overwrite" in _failed("x.mcap: output exists (pass --overwrite to replace it)", 0.0)["error"]


def test_the_summary_at_fleet_size_stays_small_and_readable(tmp_path):
    """Rows stream to summary.parquet; what is kept for the printed table is bounded: beyond TABLE_ROWS
    queries, the failures and the weakest queries, weakest first, with the totals."""
    from mcaplace.batch.summary import SUMMARY_COLUMNS, SummaryWriter, format_summary

    summary = SummaryWriter(tmp_path)
    rng = np.random.default_rng(0)
    recalls = rng.uniform(0.3, 1.0, 3000)
    for k, recall in enumerate(recalls):
        row = {name: None for name, _ in SUMMARY_COLUMNS}
        failed = k in (7, 2500)
        row.update(route=f"r{k}", query=f"/data/q{k}.mcap", status="failed" if failed else "ok",
                   error="bad frame" if failed else "", level="frame", method="mcaplace", seconds=1.0,
                   done_before=k < 1000, recall_at_1=None if failed else float(recall))
        summary.add(row)
    assert len(summary.shown) == SummaryWriter.TABLE_ROWS
    summary.close()
    assert pq.read_table(tmp_path / "summary.parquet").num_rows == 3000
    text = format_summary(summary)
    lines = text.splitlines()
    assert lines[0].startswith("the 40 weakest of 3000 queries") and "summary.parquet" in lines[0]
    assert [r["route"] for r in summary.rows[:2]] == ["r7", "r2500"]  # failures first, in the order they came
    shown = [r["recall_at_1"] for r in summary.rows[2:]]
    answered = np.delete(recalls, [7, 2500])
    assert shown == sorted(shown) and np.allclose(shown, np.sort(answered)[:38])
    assert "1000 of 3000 queries done before" in text
    assert f"3000 queries: 2998 ok, 2 failed; R@1 median {np.median(answered):.3f}" in text
    assert "(1) r7 / q7.mcap: bad frame" in text and "(2) r2500 / q2500.mcap: bad frame" in text
    assert len(lines) < 50


S3_MANIFEST = """
[defaults]
fps = 1
tolerance = 2
baselines = false

[[route]]
name = "bucket-route"
reference = "s3://fleet/data/summer"
queries = ["s3://fleet/data/win*"]
gps = "s3://fleet/data/gps.csv"
ground_truth = "s3://fleet/data/truth.csv"
"""


@pytest.fixture
def s3(tmp_path, monkeypatch):
    """A real S3 API on 127.0.0.1 (moto's server, started here and stopped after), with a bucket holding
    the sample's two traverses as image folders; no credentials of anyone's (moto takes any)."""
    moto_server = pytest.importorskip("moto.server")
    pytest.importorskip("s3fs")
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=_free_port())
    server.start()
    host, port = server.get_host_and_port()
    for key, value in {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                       "AWS_DEFAULT_REGION": "us-east-1", "FSSPEC_S3_ENDPOINT_URL": f"http://{host}:{port}"}.items():
        monkeypatch.setenv(key, value)
    import fsspec
    fsspec.config.set_conf_env(fsspec.config.conf)  # the endpoint, for this process as for the workers
    fs = fsspec.filesystem("s3", endpoint_url=f"http://{host}:{port}", skip_instance_cache=True)
    fs.mkdir("fleet")
    for season in ("summer", "winter"):
        for f in sorted((SAMPLE / season).glob("*.png"))[:60]:
            fs.put_file(str(f), f"fleet/data/{season}/{f.name}")
    fs.put_file(str(SAMPLE / "gps.csv"), "fleet/data/gps.csv")
    # The truth as a table: query frame i is reference frame i, for the first 50 query frames only.
    fs.pipe_file("fleet/data/truth.csv", ("query,reference\n" + "".join(f"{i},{i}\n" for i in range(50))).encode())
    (tmp_path / "s3.toml").write_text(S3_MANIFEST)
    yield fs, tmp_path / "s3.toml"
    server.stop()


@pytest.mark.slow  # end to end, over 5 s: run by .ci/run (python -m pytest -m slow)
@pytest.mark.timeout(600)
def test_inputs_and_outputs_on_object_storage(s3, tmp_path, run_cli):
    """Inputs and the output folder as s3:// URLs, through fsspec, against a real S3 API: every output put
    whole, summary.parquet in the bucket, a rerun that recomputes nothing; nothing written locally but the
    workers' scratch copies."""
    fs, manifest = s3
    r = run_cli("batch", manifest, "-o", "s3://fleet/out", "--workers", "1", "-q")
    assert r.code == 0, r.err
    objects = set(fs.find("fleet/out"))
    assert any(o.endswith("summary.parquet") for o in objects) and any("/model-" in o for o in objects)
    report = [o for o in objects if o.endswith("/metrics.json")]
    assert len(report) == 1 and f"{report[0].rsplit('/', 1)[0]}/_COMPLETE" in objects
    assert not [o for o in objects if o.endswith(".lease")]
    assert [p.name for p in tmp_path.iterdir()] == ["s3.toml"]  # nothing beside the manifest
    import io
    rows = pq.read_table(io.BytesIO(fs.cat_file("fleet/out/summary.parquet"))).to_pylist()
    assert len(rows) == 1 and rows[0]["status"] == "ok" and rows[0]["recall_at_1"] > 0.5
    assert rows[0]["query"] == "s3://fleet/data/winter" and rows[0]["report"].startswith("s3://fleet/out/")
    # The GPS and the truth table named by URLs were read from the bucket.
    metrics = json.loads(fs.cat_file(report[0]))
    assert metrics["ground_truth"]["queries_with_truth"] == 50, metrics["ground_truth"]
    from mcap.reader import make_reader
    matches = next(o for o in objects if "/matches/" in o and o.endswith(".mcap"))
    topics = {c.topic for c in make_reader(io.BytesIO(fs.cat_file(matches))).get_summary().channels.values()}
    assert "/mcaplace/basemap/route" in topics  # drawn from the reference's GPS
    times = {o: fs.info(o)["LastModified"] for o in objects if not o.endswith("summary.parquet")}
    r = run_cli("batch", manifest, "-o", "s3://fleet/out", "--workers", "1", "-q")
    assert r.code == 0 and "1 of 1 queries done before" in r.out, r.out + r.err
    assert {o: fs.info(o)["LastModified"] for o in times} == times  # nothing put again
    again = pq.read_table(io.BytesIO(fs.cat_file("fleet/out/summary.parquet"))).to_pylist()
    assert again[0]["done_before"] and again[0]["seconds"] == rows[0]["seconds"]
    # An input that is not there: said before anything runs.
    manifest.write_text(S3_MANIFEST.replace("s3://fleet/data/summer", "s3://fleet/data/autumn"))
    assert_bad_input(run_cli("batch", manifest, "-o", "s3://fleet/out2"), "s3.toml", "autumn")
    # A GPS file that is not there fails the route's rows, each saying which object.
    manifest.write_text(S3_MANIFEST.replace("data/gps.csv", "data/lost.csv"))
    r = run_cli("batch", manifest, "-o", "s3://fleet/out3", "--workers", "1", "-q")
    assert r.code == 2 and "s3://fleet/data/lost.csv: no such file or object" in r.out, r.out + r.err


def test_a_manifest_whose_sections_are_values_is_refused(tmp_path, run_cli):
    """`defaults = 3` or `route = [1, 2]` is bad input naming the line, not an internal error (issue #35)."""
    from conftest import assert_bad_input

    for text, words in (("defaults = 3\n", ("line 1", "defaults must be a table")),
                        ("route = [1, 2]\n", ("line 1", "each route must be a table"))):
        m = tmp_path / "m.toml"
        m.write_text(text)
        assert_bad_input(run_cli("batch", m, "-o", tmp_path / "out"), "m.toml", *words)


def test_object_storage_that_does_not_answer_is_bad_input(tmp_path, run_cli, monkeypatch):
    """An endpoint that refuses (or wrong credentials, a missing bucket) is one line naming the URL, exit 2,
    before any cluster starts; not the store library's exception as an internal error (issue #35)."""
    pytest.importorskip("s3fs")
    from conftest import assert_bad_input

    for name, value in (("AWS_ENDPOINT_URL", "http://127.0.0.1:1"), ("AWS_ACCESS_KEY_ID", "x"),
                        ("AWS_SECRET_ACCESS_KEY", "y"), ("AWS_MAX_ATTEMPTS", "1")):
        monkeypatch.setenv(name, value)
    sample = Path(__file__).parent / "data" / "nordland"
    m = tmp_path / "m.toml"
    m.write_text(f'[[route]]\nname = "r"\nreference = "{sample / "summer"}"\nqueries = ["{sample / "winter"}"]\n')
    assert_bad_input(run_cli("batch", m, "-o", "s3://bucket/out"), "s3://bucket/out", "object storage",
                     "credentials, the endpoint and the bucket")


@pytest.mark.slow  # four processes end to end: run by .ci/run (python -m pytest -m slow)
@pytest.mark.timeout(600)
def test_the_documented_manifest_runs_on_the_documented_cluster(tmp_path):
    """docs/batch.md's manifest and its four cluster commands as written, but for what one machine must
    change: the host A (127.0.0.1), its port (a free one: tests run side by side), one worker process for
    each `--nworkers` (a 2-core machine) and /shared/out (a folder here). The manifest's files are the
    sample's: data/summer, data/winter, data/spring1.mcap and data/route.csv."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "batch.md").read_text()
    (tmp_path / "routes.toml").write_text(re.search(r"```toml\n(.*?)```", text, re.S).group(1))
    block = text.split("## On several machines", 1)[1].split("```")[1]
    commands = [line.split("$", 1)[1].split("  #", 1)[0].split() for line in block.strip().splitlines()]
    assert [c[:2] for c in commands] == [["dask", "scheduler"], ["dask", "worker"], ["dask", "worker"],
                                         ["mcaplace", "batch"]]
    data = tmp_path / "data"
    for season in ("summer", "winter"):
        shutil.copytree(SAMPLE / season, data / season)
    shutil.copy(SAMPLE / "gps.csv", data / "route.csv")
    from mcaplace.cli import main as cli_main
    assert cli_main(["convert", str(data / "winter"), "-o", str(data / "spring1.mcap"), "--fps", "1", "-q"]) == 0

    port = _free_port()
    here = {"tcp://A:8786": f"tcp://127.0.0.1:{port}", "8786": str(port), "4": "1", "8": "1",
            "/shared/out": str(tmp_path / "out")}
    bin_dir = Path(sys.executable).parent
    argv = [[str(bin_dir / c[0]) if c[0] == "dask" else sys.executable, *([] if c[0] == "dask" else ["-m", "mcaplace"]),
             *[here.get(a, a) for a in c[1:]]] for c in commands]
    # Not on every network of a test machine, and no dashboards (their fixed ports would collide).
    argv[0] += ["--host", "127.0.0.1"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "cwd": tmp_path}
    servers = [subprocess.Popen(argv[0] + ["--no-dashboard"], **quiet)]
    try:
        servers += [subprocess.Popen(a + ["--no-dashboard"], **quiet) for a in argv[1:3]]
        _wait_for_workers(here["tcp://A:8786"], 2)
        batch = subprocess.run(argv[3], capture_output=True, text=True, cwd=tmp_path, timeout=400)
    finally:
        _stop(*servers[::-1])
    assert batch.returncode == 0, batch.stderr
    rows = pq.read_table(tmp_path / "out" / "summary.parquet").to_pylist()
    assert sorted(Path(r["query"]).name for r in rows) == ["spring1.mcap", "winter"]
    assert all(r["status"] == "ok" and r["route"] == "nordland" for r in rows), rows
