"""mcaplace benchmarks: one command, every figure a ratio against a baseline measured in the same run.

    python benchmarks/run.py            # everything (uses ../shared Nordland data when present)
    python benchmarks/run.py --quick    # smaller sizes, bundled sample only

Targets (from the issues): folder conversion >= 0.5x reading+decoding the files; video conversion
>= 0.8x OpenCV decode + JPEG encode; convert peak memory at 1,000 and 10,000 frames within 20 MB;
GIST >= 300 frames/s and >= 5x a straightforward implementation; SVM grid search >= 20x a plain
GridSearchCV loop with the same (C, gamma) for >= 95 % of SVMs; scoring <= 1 ms per query frame;
opening a bag by header stamps (--time header) within 1.3x of opening it by log times; the place filter
(`--only speeds`): R@1 and R@100P at other speeds, with stops, online and smoothed, by frames and by GPS,
the shifted winter, self-match, an odometer's scale error, an off-route query and the online cost per
frame, each beside the line search and the SeqSLAM-style baseline where they apply; `mcaplace live`
(`--only live`): median latency <= 10 ms a frame against the 3,576-frame reference and <= 30 ms against
30,000 frames, on one core, and its throughput at --rate max.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "tools"))
SAMPLE = ROOT / "tests" / "data" / "nordland"
NORDLAND = ROOT.parent / "shared" / "data" / "nordland_seqslam_trimmed"
PY = sys.executable
results: list[tuple[str, str, str]] = []


def report(name: str, value: str, verdict: str = "") -> None:
    results.append((name, value, verdict))
    print(f"{name:<58} {value:<34} {verdict}", flush=True)


def check(ok: bool) -> str:
    return "meets target" if ok else "BELOW TARGET"


def timed(fn, repeat: int = 1) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def make_folder(dst: Path, n: int) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    frames = sorted((SAMPLE / "summer").glob("*.png"))
    for i in range(n):
        shutil.copyfile(frames[i % len(frames)], dst / f"{i:06d}.png")
    return dst


_PEAK = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL,"
         " stderr=subprocess.DEVNULL); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


def peak_rss_mb(cmd: list[str]) -> float:
    """Peak resident memory of a command. It runs under a small wrapper process: on Linux a child's
    ru_maxrss starts from its parent's size at fork, and this benchmark process grows large."""
    out = subprocess.run([PY, "-c", _PEAK, *cmd], check=True, capture_output=True, text=True).stdout
    return int(out.strip()) / 1024


def bench_convert(tmp: Path, quick: bool) -> None:
    from mcaplace.stages import convert

    n = 1000 if quick else 3000
    folder = make_folder(tmp / "folder", n)
    files = sorted(folder.iterdir())

    def read_only():
        for p in files:
            cv2.imdecode(np.frombuffer(p.read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)

    out = tmp / "f.mcap"
    base = timed(read_only, 2)
    conv = timed(lambda: convert.main(folder, out, convert.ConvertOptions(fps=10, overwrite=True)), 2)
    ratio = base / conv
    report("convert image folder vs read+decode the files", f"{n / conv:.0f} vs {n / base:.0f} frames/s = {ratio:.2f}x",
           check(ratio >= 0.5))

    video = tmp / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    rng = np.random.default_rng(0)
    base_img = cv2.resize(cv2.imread(str(files[0])), (640, 480))
    nv = 300 if quick else 1000
    for i in range(nv):
        writer.write(np.roll(base_img, i, axis=1) // 2 + rng.integers(0, 20, base_img.shape, dtype=np.uint8))
    writer.release()

    def decode_encode():
        cap = cv2.VideoCapture(str(video))
        while True:
            ok, img = cap.read()
            if not ok:
                break
            cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        cap.release()

    base = timed(decode_encode, 2)
    conv = timed(lambda: convert.main(video, out, convert.ConvertOptions(overwrite=True)), 2)
    ratio = base / conv
    report("convert 640x480 video vs OpenCV decode + JPEG encode", f"{nv / conv:.0f} vs {nv / base:.0f} frames/s = {ratio:.2f}x",
           check(ratio >= 0.8))

    sizes = (1000, 10000) if not quick else (1000, 3000)
    mem = {}
    for size in sizes:
        f = make_folder(tmp / f"mem{size}", size)
        mem[size] = peak_rss_mb([PY, "-m", "mcaplace", "convert", str(f), "-o", str(tmp / f"mem{size}.mcap"),
                                 "--fps", "10", "-q", "--overwrite"])
    diff = mem[sizes[1]] - mem[sizes[0]]
    report(f"convert peak memory {sizes[0]} vs {sizes[1]} frames", f"{mem[sizes[0]]:.0f} vs {mem[sizes[1]]:.0f} MB (+{diff:.0f} MB)",
           check(diff <= 20))


def bench_clock(tmp: Path, quick: bool) -> None:
    """Frame times by header stamp cost about what log times cost: both are one pass over the camera topic."""
    from mcap_ros2.writer import Writer

    from mcaplace.traverse import open_traverse
    from plain import IMAGE_DEF

    bag, n = tmp / "raw.mcap", 200 if quick else 600
    image = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8).tobytes()
    with open(bag, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_DEF)
        for i in range(n):
            stamp = 10**10 + i * 10**8
            w.write_message("/camera", schema, {"header": {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9},
                                                           "frame_id": "cam"}, "height": 480, "width": 640,
                                                "encoding": "rgb8", "is_bigendian": 0, "step": 1920, "data": image},
                            log_time=stamp + 5_000_000, publish_time=stamp)
        w.finish()
    log = timed(lambda: open_traverse(bag, clock="log"), 3)
    header = timed(lambda: open_traverse(bag, clock="header"), 3)
    report(f"open a {n}-frame VGA ROS 2 bag: --time header vs log", f"{header:.2f} vs {log:.2f} s = {header / log:.2f}x",
           check(header / log <= 1.3))


def bench_features(quick: bool) -> None:
    from mcaplace.features import describe, get_conf, gist
    from plain import straightforward_gist

    frames = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((SAMPLE / "summer").glob("*.png"))]
    imgs = np.stack([cv2.resize(f, (64, 48)) for f in frames])
    batch = np.concatenate([imgs] * (2 if quick else 4))
    gist(batch[:8])  # filters built once, as in a real run
    one = timed(lambda: gist(batch), 2)
    threads = min(4, os.cpu_count() or 1)
    many = timed(lambda: gist(batch, threads=threads), 2)
    few = batch[:60]
    slow = timed(lambda: [straightforward_gist(x) for x in few])
    fps1, fps, slow_fps = len(batch) / one, len(batch) / many, len(few) / slow
    report("GIST 48x64, one process, one thread", f"{fps1:.0f} frames/s", check(fps1 >= 300))
    report(f"GIST 48x64, one process, {threads} threads", f"{fps:.0f} frames/s", check(fps >= 300))
    report("GIST one thread vs straightforward per image", f"{fps1:.0f} vs {slow_fps:.0f} frames/s = {fps1 / slow_fps:.1f}x",
           check(fps1 / slow_fps >= 5))
    report(f"GIST {threads} threads vs straightforward per image", f"{fps:.0f} vs {slow_fps:.0f} frames/s = {fps / slow_fps:.1f}x",
           check(fps / slow_fps >= 5))
    conf = get_conf("pca")
    t = timed(lambda: describe(frames * 4, conf), 2)
    report("PCA descriptor frames/s from decoded images", f"{len(frames) * 4 / t:.0f} frames/s")
    if NORDLAND.is_dir() and not quick:
        allf = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((NORDLAND / "summer").glob("*.png"))]
        t = timed(lambda: describe(allf, get_conf("gist")))
        report(f"GIST of the whole Nordland summer traverse ({len(allf)} frames)", f"{t:.1f} s")


def reference_features(tmp: Path, full: bool, features: str):
    """The summer reference recording and its scaled features (Nordland when present, else the sample)."""
    from mcaplace.features import FeatureModel, get_conf
    from mcaplace.stages import convert
    from mcaplace.traverse import load_traverse

    src = NORDLAND / "summer" if full else SAMPLE / "summer"
    rec = tmp / "ref.mcap"
    if not rec.exists():
        gps = NORDLAND / "gps" / "route_approx.csv" if full else SAMPLE / "gps.csv"
        convert.main(src, rec, convert.ConvertOptions(fps=1, gps=gps, overwrite=True))
    conf = get_conf(features)
    tr = load_traverse(rec, conf, cache=False)
    return rec, tr, FeatureModel(conf).fit(tr.descriptors).transform(tr.descriptors)


def compare_with_gridsearchcv(X: np.ndarray, scales, n_per_scale: int, threads: bool) -> dict:
    """grid_search against a plain GridSearchCV loop on the same segments' training sets (docs/method.md step 4)."""
    from sklearn.model_selection import GridSearchCV
    from sklearn.svm import SVC

    from mcaplace.recognition.segmentation import segment_bounds
    from mcaplace.recognition.svm_array import GRIDS, grid_search, training_set

    Cs, gammas = GRIDS["paper"]
    grid_search(X[:40], np.r_[np.ones(10), -np.ones(30)].astype(int), Cs[:2], gammas[:2], 5)  # compile the solver
    r = dict(fast=0.0, threaded=0.0, base=0.0, same=0, total=0, cells=0, cells_differing=0, tied=0)
    for S in scales:
        b = segment_bounds(S, len(X))
        for seg in np.linspace(0, S - 1, n_per_scale).astype(int):
            frames, labels = training_set(b, seg, 9, seed=0, scale_id=S)  # what `train` fits, seed 0
            Xs, y = X[frames].astype(np.float64), labels.astype(int)
            t = time.perf_counter()
            C, g, _, acc = grid_search(Xs, y, Cs, gammas, 5)
            r["fast"] += time.perf_counter() - t
            if threads:
                t = time.perf_counter()
                assert grid_search(Xs, y, Cs, gammas, 5, threads=2)[:2] == (C, g)
                r["threaded"] += time.perf_counter() - t
            t = time.perf_counter()
            ref = GridSearchCV(SVC(kernel="rbf"), {"C": Cs, "gamma": gammas}, cv=5).fit(Xs, y)
            r["base"] += time.perf_counter() - t
            same = (ref.best_params_["C"], ref.best_params_["gamma"]) == (C, g)
            r["same"] += same
            # cv_results_ runs C-major (parameter names sorted), as the accuracy grid does
            ref_acc = ref.cv_results_["mean_test_score"].reshape(acc.shape)
            r["cells_differing"] += int(np.sum(np.abs(ref_acc - acc) > 1e-9))
            # A different choice that is one of GridSearchCV's own best cells: a tie it broke otherwise
            r["tied"] += not same and ref_acc[list(Cs).index(C), list(gammas).index(g)] >= ref.best_score_ - 1e-12
            r["cells"] += acc.size
            r["total"] += 1
    return r


def bench_svm(tmp: Path, quick: bool) -> None:
    full = NORDLAND.is_dir() and not quick
    rec, tr, X = reference_features(tmp, full, "pca")
    scales = (15, 40, 85) if full else (10, 20, 40)
    # GridSearchCV takes minutes per SVM on the 2,380-frame training sets of scale 15: the side-by-side
    # comparison uses the finer scales' segments (the same code path; larger sets favour the fast path less).
    compare = scales[1:]
    r = compare_with_gridsearchcv(X, compare, 2 if quick else 10, threads=True)
    total = r["total"]
    ratio = r["base"] / r["fast"]
    report(f"SVM grid search (12x15, 5-fold), {total} SVMs at scales {compare}",
           f"{r['fast'] / total:.2f} vs {r['base'] / total:.2f} s/SVM = {ratio:.1f}x", check(ratio >= 20))
    report("  the same, 2 threads (gammas in parallel) in one process", f"{r['threaded'] / total:.2f} vs "
           f"{r['base'] / total:.2f} s/SVM = {r['base'] / r['threaded']:.1f}x", check(r["base"] / r["threaded"] >= 20))
    report("  same (C, gamma) as GridSearchCV", f"{r['same']}/{total} = {100 * r['same'] / total:.0f} %",
           check(r["same"] / total >= 0.95))
    report("  accuracy grid cells differing from GridSearchCV's", f"{r['cells_differing']} of {r['cells']}")
    report("  other choices that tie GridSearchCV's best", f"{r['tied']} of {total - r['same']}")

    from mcaplace.stages import train
    from mcaplace.outputs.modelfile import read_model

    model_path = tmp / "model.mcap"
    jobs = os.cpu_count() or 1
    t = time.perf_counter()
    train.main(rec, model_path, train.TrainOptions(config="paper", scales=scales, jobs=jobs, overwrite=True,
                                                   grid="coarse" if quick else "paper"))
    wall = time.perf_counter() - t
    report(f"train {len(X)} frames, paper, PCA, scales {scales}, --jobs {jobs}", f"{wall:.0f} s wall")
    model = read_model(model_path)
    model.arrays[-1].decision(model.features.transform(tr.descriptors[:50]))  # warm

    def score_all():
        Q = model.features.transform(tr.descriptors)
        for a in model.arrays:
            a.decision(Q)

    per = timed(score_all, 3) / len(tr.descriptors) * 1000  # best of 3: this machine is shared
    report(f"scoring: all query frames x {sum(model.scales)} SVMs", f"{per:.3f} ms per query frame", check(per <= 1.0))


def bench_agreement(tmp: Path, quick: bool) -> None:
    """The same choices as GridSearchCV on other features and smaller segments than the speed benchmark's."""
    full = NORDLAND.is_dir() and not quick
    same = total = tied = 0
    for features, scales in (("gist", (85, 120) if full else (20, 40)), ("pca", (120,) if full else (30,))):
        _, _, X = reference_features(tmp, full, features)
        r = compare_with_gridsearchcv(X, scales, 2 if quick else 8, threads=False)
        report(f"  {features}, scales {scales}", f"{r['same']}/{r['total']} same, {r['tied']} tied, "
               f"{r['base'] / r['fast']:.1f}x")
        same, total, tied = same + r["same"], total + r["total"], tied + r["tied"]
    report("same (C, gamma) as GridSearchCV on other features and segments", f"{same}/{total} = {100 * same / total:.0f} %"
           f" ({tied} of the {total - same} others tie its best)", check(same / total >= 0.95))


def bench_batch(tmp: Path, quick: bool) -> None:
    """A manifest of 8 queries on one route, on a local cluster of 1 and of 2 workers."""
    from mcaplace.options import BatchOptions
    from mcaplace.stages import batch, convert

    data = tmp / "batch-data"
    data.mkdir()
    q0 = data / "q0.mcap"
    convert.main(SAMPLE / "winter", q0, convert.ConvertOptions(fps=1, gps=SAMPLE / "gps.csv"))
    for i in range(1, 8):
        shutil.copyfile(q0, data / f"q{i}.mcap")
    manifest = data / "m.toml"
    manifest.write_text(f'[defaults]\nscales = [10, 20, 40]\nfps = 1\ngrid = "coarse"\ngps = "{SAMPLE / "gps.csv"}"\n'
                        f'[[route]]\nname = "r"\nreference = "{SAMPLE / "summer"}"\nqueries = ["q*.mcap"]\n')
    seconds = {}
    for workers in (1, 2):
        t = time.perf_counter()
        batch.main(manifest, tmp / f"batch-out-{workers}", BatchOptions(workers=workers, quiet=True))
        seconds[workers] = time.perf_counter() - t
    report("batch: 8 queries, 1 route, 1 vs 2 workers",
           f"{seconds[1]:.1f} vs {seconds[2]:.1f} s = {seconds[1] / seconds[2]:.2f}x speed-up")


def _fleet_manifest(tmp: Path, n: int, frames: int = 20) -> Path:
    """n small routes (`frames` summer frames as the reference, the same winter frames as the query; hard
    links), the default recogniser: the batch's own cost is what is measured, not recognition."""
    data = tmp / "fleet-data"
    summer, winter = (sorted((SAMPLE / s).glob("*.png")) for s in ("summer", "winter"))
    # No pictures (a fleet's setting, `pictures = false`): they are work per query, not the batch's.
    text = "[defaults]\nfps = 1\ntolerance = 2\nbaselines = false\npictures = false\n"
    for k in range(n):
        for season, files in (("summer", summer), ("winter", winter)):
            folder = data / f"{season}{k}"
            if not folder.is_dir():
                folder.mkdir(parents=True)
                start = (k * 7) % (len(files) - frames)
                for i, f in enumerate(files[start:start + frames]):
                    os.link(f, folder / f"{i:04d}.png")
        text += f'[[route]]\nname = "r{k}"\nreference = "{data}/summer{k}"\nqueries = ["{data}/winter{k}"]\n'
    manifest = tmp / f"fleet-{n}.toml"
    manifest.write_text(text)
    return manifest


def bench_fleet(tmp: Path, quick: bool, routes: tuple[int, ...] | None = None) -> None:
    """`mcaplace batch` at fleet size on a cluster of 2 workers (a scheduler and workers of their own, so
    that the submitting process is measured alone): its peak memory at 100 and 1,000 routes (it must not
    grow with the routes; target < 1 GB at 10,000), routes per minute, and its overhead per route (a rerun
    that finds everything done: planning, hashing inputs, scheduling, checking outputs) apart from the work."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([PY, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = subprocess.Popen([PY, "-m", "distributed.cli.dask_worker", address, "--nworkers", "2", "--nthreads", "1",
                                "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rows = []
        for n in routes or ((100, 300) if quick else (100, 1000)):
            manifest = _fleet_manifest(tmp, n)
            cmd = [PY, "-m", "mcaplace", "batch", str(manifest), "-o", str(tmp / f"fleet-out-{n}"), "--scheduler",
                   address, "-q"]
            t = time.perf_counter()
            peak = peak_rss_mb(cmd)
            wall = time.perf_counter() - t
            t = time.perf_counter()
            again = peak_rss_mb(cmd)
            rerun = time.perf_counter() - t
            rows.append((n, peak, wall, again, rerun))
            report(f"batch, {n} routes (20 + 20 frames), 2 workers: submitting process peak",
                   f"{peak:.0f} MB (rerun {again:.0f} MB)", check(peak < 1024) + " (< 1 GB)")
            report("  routes per minute / batch overhead per route (rerun, all done)",
                   f"{60 * n / wall:.1f} / {1000 * rerun / n:.0f} ms", f"{wall:.0f} s, rerun {rerun:.1f} s")
        (n0, p0, *_), (n1, p1, *_) = rows[0], rows[-1]
        report(f"  peak memory, {n0} vs {n1} routes", f"{p0:.0f} vs {p1:.0f} MB = {p1 / p0:.2f}x",
               check(p1 <= 1.25 * p0) + " (does not grow with the routes)")
    finally:
        for p in (workers, sched):
            p.terminate()
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def bench_long(tmp: Path, quick: bool) -> None:
    """Peak memory of convert, features, train and match as recordings grow (100,000 frames)."""
    sizes = (10_000, 30_000) if quick else (10_000, 100_000)
    frames = sorted((SAMPLE / "summer").glob("*.png"))
    recs = {}
    for n in sizes:
        folder = tmp / f"long{n}"
        folder.mkdir()
        for i in range(n):
            os.link(frames[i % len(frames)], folder / f"{i:06d}.png")
        recs[n] = tmp / f"long{n}.mcap"
        mem = peak_rss_mb([PY, "-m", "mcaplace", "convert", str(folder), "-o", str(recs[n]), "--fps", "10", "-q"])
        shutil.rmtree(folder)
        report(f"long recording: convert {n} frames, peak memory", f"{mem:.0f} MB")
    code = ("import sys; from mcaplace.features import get_conf; from mcaplace.traverse import open_traverse,"
            " descriptor_chunks; info = open_traverse(sys.argv[1]);"
            " [None for _ in descriptor_chunks(info, get_conf('pca'))]")
    for n in sizes:
        mem = peak_rss_mb([PY, "-c", code, str(recs[n])])
        report(f"long recording: features of {n} frames (streamed, cached), peak memory", f"{mem:.0f} MB")
    # Training holds every reference descriptor: measured on shorter references, where it must be linear.
    train_sizes = (2_000, 4_000)
    models = {}
    for n in train_sizes:
        ref = tmp / f"ref{n}.mcap"
        subprocess.run([PY, "-m", "mcaplace", "convert", str(recs[sizes[0]]), "-o", str(ref), "--max-frames", str(n),
                        "-q"], check=True, capture_output=True)
        models[n] = tmp / f"model{n}.mcap"
        mem = peak_rss_mb([PY, "-m", "mcaplace", "train", str(ref), "-o", str(models[n]), "--scales",
                           f"{n // 100},{n // 50}", "--grid", "coarse", "--negatives", "3", "-q"])
        report(f"long recording: train on {n} frames (raw 3072-D descriptors), peak memory", f"{mem:.0f} MB")
    for n in sizes:
        mem = peak_rss_mb([PY, "-m", "mcaplace", "match", str(models[train_sizes[0]]), str(recs[n]), "-o",
                           str(tmp / f"match{n}.mcap"), "-q"])
        report(f"long recording: match {n} query frames, peak memory", f"{mem:.0f} MB")
    # A live run that serves and records nothing holds what it held after its first frames (the source's
    # own index, 8 bytes or so a frame, aside): what it grows by a frame, between the two sizes.
    live = {n: peak_rss_mb([PY, "-m", "mcaplace", "live", str(models[train_sizes[0]]), str(recs[n]), "--rate", "max",
                            "--port", "0", "-q"]) for n in sizes}
    grow = (live[sizes[1]] - live[sizes[0]]) * 2**20 / (sizes[1] - sizes[0])
    report(f"long recording: live, serving only, {sizes[0]} vs {sizes[1]} frames, peak memory",
           f"{live[sizes[0]]:.0f} vs {live[sizes[1]]:.0f} MB = {grow:.0f} bytes a frame",
           check(grow < 64) + " (< 64 bytes a frame)")


# -- accuracy and the whole run (issues #13 and #14) -----------------------------------------------------------
PEERS = {10: (0.54, 0.29, 0.52), 20: (0.75, 0.52, 0.74)}  # pySeqSLAM's own code, frame level +-2 (docs/method.md)


def _nordland_recordings(tmp: Path) -> dict[str, Path]:
    """summer, winter and a sideways-shifted winter (12 % of the width cropped from the left, resized back:
    the viewpoint change the recognition issue asks for) as recordings with GPS."""
    from mcaplace.stages import convert
    from shift_view import shift_folder

    gps = NORDLAND / "gps" / "route_approx.csv"
    recs = {}
    for name in ("summer", "winter"):
        recs[name] = tmp / f"{name}.mcap"
        if not recs[name].exists():
            convert.main(NORDLAND / name, recs[name], convert.ConvertOptions(fps=1, gps=gps, name=name))
    shifted = tmp / "shifted"
    if not shifted.is_dir():
        shift_folder(NORDLAND / "winter", shifted)
    recs["shifted"] = tmp / "shifted.mcap"
    if not recs["shifted"].exists():
        convert.main(shifted, recs["shifted"], convert.ConvertOptions(fps=1, gps=gps, name="shifted"))
    return recs


def _frame_figures(model_path: Path, query: Path, tmp: Path, length: int | None = None) -> dict:
    from mcaplace.options import EvaluateOptions, MatchOptions
    from mcaplace.stages import evaluate, match

    out = tmp / f"{model_path.stem}-{query.stem}.mcap"
    match.main(model_path, query, out, MatchOptions(overwrite=True))
    report = evaluate.main(out, tmp / f"{out.stem}-report", EvaluateOptions(tolerance=2, baseline_length=length,
                                                                             overwrite=True))
    return report["methods"]


def _fmt(m: dict) -> str:
    return f"R@1 {m['recall_at_1']:.3f}, AUC {m['auc']:.3f}, R@100P {m['recall_at_100p']:.3f}"


def bench_accuracy(tmp: Path, quick: bool) -> None:
    """Frame level, +-2 frames, full Nordland summer -> winter (and the shifted winter): the default
    recogniser against the SeqSLAM-style baseline on the same features and sequence length, the peers,
    its single scales, the paper's method; targets from the recognition issue."""
    if not NORDLAND.is_dir():
        report("accuracy", "skipped: ../shared Nordland data not present")
        return
    from mcaplace.options import TrainOptions
    from mcaplace.stages import train

    recs = _nordland_recordings(tmp)
    model = tmp / "default.mcap"
    train.main(recs["summer"], model, TrainOptions(jobs=0, overwrite=True))
    L = 20
    figures = {q: _frame_figures(model, recs[q], tmp) for q in ("winter", "shifted")}
    m, b = figures["winter"]["mcaplace"], figures["winter"]["seqslam"]
    report(f"default recogniser, winter (sequence {L})", _fmt(m),
           check(m["recall_at_1"] >= 0.92 and m["auc"] >= 0.92 and m["recall_at_100p"] >= 0.80)
           + " (R@1, AUC >= 0.92, R@100P >= 0.80)")
    report(f"  SeqSLAM-style baseline, same features, sequence {L}", _fmt(b),
           check(m["recall_at_1"] >= b["recall_at_1"] and m["auc"] >= b["auc"]) + " (default at least as good)")
    p = PEERS[20]
    report("  pySeqSLAM (its own code), sequence 20", f"R@1 {p[0]:.2f}, AUC {p[2]:.2f}, R@100P {p[1]:.2f}",
           f"default ahead by {m['recall_at_1'] - p[0]:+.3f} R@1")
    ms, bs = figures["shifted"]["mcaplace"], figures["shifted"]["seqslam"]
    report("default recogniser, shifted winter (viewpoint)", _fmt(ms))
    report("  SeqSLAM-style baseline, shifted winter", _fmt(bs),
           check(ms["recall_at_1"] > bs["recall_at_1"] and ms["auc"] > bs["auc"]) + " (default ahead)")
    # Multi-scale against its own single scales: the recogniser with segments of 1, 2 and 4 frames together,
    # and each alone (the default is the measured best of these: 1 frame alone).
    runs = {}
    for sizes in ((1.0, 2.0, 4.0), (1.0,), (2.0,), (4.0,)):
        path = tmp / f"sizes{'-'.join(str(int(z)) for z in sizes)}.mcap"
        train.main(recs["summer"], path, TrainOptions(segment_sizes=sizes, jobs=0, overwrite=True))
        runs[sizes] = {q: _frame_figures(path, recs[q], tmp)["mcaplace"] for q in ("winter", "shifted")}
        report(f"  segments of {','.join(str(int(z)) for z in sizes)} frame(s): winter / shifted",
               f"R@1 {runs[sizes]['winter']['recall_at_1']:.3f} / {runs[sizes]['shifted']['recall_at_1']:.3f}, "
               f"AUC {runs[sizes]['winter']['auc']:.3f} / {runs[sizes]['shifted']['auc']:.3f}")
    multi, single = runs[(1.0, 2.0, 4.0)]["winter"], max((runs[s]["winter"] for s in runs if len(s) == 1),
                                                          key=lambda x: x["recall_at_1"])
    report("multi-scale (1, 2, 4 frames) against its best single scale, winter",
           f"R@1 {multi['recall_at_1']:.3f} vs {single['recall_at_1']:.3f}, AUC {multi['auc']:.3f} vs {single['auc']:.3f}",
           check(multi["recall_at_1"] >= single["recall_at_1"] and multi["auc"] >= single["auc"]))
    if quick:
        return
    paper = tmp / "paper.mcap"
    train.main(recs["summer"], paper, TrainOptions(config="paper", jobs=0, overwrite=True))
    pm = _frame_figures(paper, recs["winter"], tmp, length=L)
    report("paper's method (15,40,85), frame level, winter", _fmt(pm["multi"]))
    for S in (15, 40, 85):
        report(f"  its single scale {S}", _fmt(pm[f"single:{S}"]))
    _in_segment(paper, recs["winter"])


# Issue #32 asks for every constant speed from 0.45x to 2x: its ends, and two between; 3x and 4x (a lower
# frame rate than the reference's, a faster drive) are within the default's speeds, without a target; so is
# 0.1x filmed smoothly (a higher frame rate, a slower drive: no frame changes as a moving one does), over a
# stretch of the route so that its 4,000 frames cost what the others do.
SPEED_VARIANTS = {"as recorded": ("factor", 1.0), "1.5x": ("factor", 1.5), "0.67x": ("factor", 2 / 3),
                  "2x": ("factor", 2.0), "0.45x": ("factor", 0.45), "3x": ("factor", 3.0), "4x": ("factor", 4.0),
                  "mixed 0-2x, stops": ("profile", 0), "0.1x cross-faded, frames 1000-1400": ("blend", 0.1)}
BLENDED = (1000, 1400)  # the source frames a cross-faded (--blend) variant covers: 4,000 frames at 0.1x


def _same_place(truth: Path, out: Path, metres: float = 50.0) -> Path:
    """The truth with every reference frame at the same place as the true one added: within `metres` of it
    along the route (GPS), as at a station where the train stood for many frames (about 430 of Nordland's)."""
    import csv

    d = np.genfromtxt(NORDLAND / "gps" / "route_approx.csv", delimiter=",", names=True)["distance_m"]
    rows = np.loadtxt(truth, delimiter=",", skiprows=1, dtype=np.int64).reshape(-1, 2)
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["query", "reference"])
        for q, r in rows:
            near = np.flatnonzero(np.abs(d - d[r]) <= metres) if np.isfinite(d[r]) else np.array([], np.int64)
            for j in sorted(set(near.tolist()) | {int(r)}):
                w.writerow([int(q), j])
    return out


def _variant_figures(model: Path, rec: Path, truths: dict, tmp: Path, online: bool, name: str,
                     baselines: bool = False) -> dict:
    """Match `rec` and evaluate it against each truth CSV (+-2 frames): {truth name: methods' figures}."""
    from mcaplace.options import EvaluateOptions, MatchOptions
    from mcaplace.stages import evaluate, match

    out = tmp / f"{name}-{'online' if online else 'batch'}.mcap"
    t = time.perf_counter()
    match.main(model, rec, out, MatchOptions(online=online, overwrite=True))
    seconds = time.perf_counter() - t
    figures = {label: evaluate.main(out, tmp / f"{out.stem}-{label}-report",
                                    EvaluateOptions(ground_truth=str(truth), tolerance=2, baselines=baselines,
                                                    overwrite=True))["methods"]
               for label, truth in truths.items()}
    return {**figures, "match_seconds": seconds}


def _speed_target(f: dict, how: str, arg: float, sensor: str, online: bool) -> bool | None:
    """The targets, R@1 and R@100P at +-2 frames: online issue #32's ("online catches up with batch"),
    smoothed issue #19's (recognition at any speed)."""
    r1, r100 = f["recall_at_1"], f["recall_at_100p"]
    if (how == "factor" and arg > 2.0) or how == "blend":
        return None
    if online:
        if sensor == "gps":
            return r1 >= 0.90
        if how == "factor" and arg == 1.0:
            return r1 >= 0.95 and r100 >= 0.85
        return r1 >= (0.85 if how == "factor" else 0.80)
    if sensor == "gps" or arg == 1.0:
        return r1 >= 0.97 and r100 >= 0.90
    return r1 >= (0.95 if how == "factor" else 0.85)


def bench_speeds(tmp: Path, quick: bool) -> None:
    """The place filter at other speeds, with stops, online and smoothed, with and without GPS, on full
    Nordland summer -> winter (+-2 frames, truth from tools/speed_variant.py, by index and by place),
    beside the line search and the SeqSLAM-style baseline; the shifted winter; self-match; an off-route
    query; the cost of online recognition; targets from the recognition-at-any-speed issue."""
    if not NORDLAND.is_dir():
        report("speeds", "skipped: ../shared Nordland data not present")
        return
    from mcaplace.options import TrainOptions
    from mcaplace.stages import convert, train
    from speed_variant import constant, profile, write_variant

    recs = _nordland_recordings(tmp)
    gps = NORDLAND / "gps" / "route_approx.csv"
    model, lines = tmp / "default.mcap", tmp / "lines.mcap"
    if not model.exists():
        train.main(recs["summer"], model, TrainOptions(jobs=0, overwrite=True))
    train.main(recs["summer"], lines, TrainOptions(jobs=0, decision="lines", overwrite=True))
    print("  (each figure: +-2 frames of the true frame / +-2 frames or within 50 m of it along the route)", flush=True)
    n = len(list((NORDLAND / "winter").glob("*.png")))
    variants = dict(list(SPEED_VARIANTS.items())[:2]) if quick else SPEED_VARIANTS
    for label, (how, arg) in variants.items():
        name = label.split()[0]
        folder = tmp / f"winter-{name}"
        if not folder.is_dir():
            if how == "blend":
                picked = constant(n, arg, blend=True)
                picked = picked[(picked >= BLENDED[0]) & (picked < BLENDED[1])]
            else:
                picked = constant(n, arg) if how == "factor" else profile(n, arg)
            write_variant(NORDLAND / "winter", folder, picked, {"gps": gps})
        rec = {"frames": tmp / f"winter-{name}.mcap", "gps": tmp / f"winter-{name}-gps.mcap"}
        if not rec["frames"].exists():
            convert.main(folder, rec["frames"], convert.ConvertOptions(fps=1, name=f"winter-{name}"))
            convert.main(folder, rec["gps"], convert.ConvertOptions(fps=1, gps=folder / "gps.csv", name=f"winter-{name}"))
        truths = {"index": folder / "truth.csv", "place": _same_place(folder / "truth.csv", folder / "truth-place.csv")}
        old = _variant_figures(lines, rec["frames"], truths, tmp, False, f"lines-{name}", baselines=True)
        report(f"winter {label}: line search (--decision lines)", _pair(old, "mcaplace"))
        report("  SeqSLAM-style baseline", _pair(old, "seqslam"))
        for sensor in ("frames", "gps"):
            for online in (False, True):
                m = _variant_figures(model, rec[sensor], truths, tmp, online, f"filter-{name}-{sensor}")
                target = _speed_target(m["index"]["mcaplace"], how, arg, sensor, online)
                by_place = _speed_target(m["place"]["mcaplace"], how, arg, sensor, online)
                per_frame = 1000 * m["match_seconds"] / max(1, len(np.loadtxt(truths["index"], delimiter=",", skiprows=1)))
                verdict = "" if target is None else (
                    f"{check(target)} / {check(by_place)}".replace("meets target", "meets").replace("BELOW TARGET", "BELOW"))
                report(f"  place filter, {'online' if online else 'smoothed'}, by {'distance (GPS)' if sensor == 'gps' else 'frames'}",
                       _pair(m, "mcaplace") + f", not on route {m['index']['mcaplace']['no_match_fraction']:.3f}",
                       verdict + f" (match {per_frame:.1f} ms/frame, all in)")
    _odometer_error(tmp, model)
    _shifted_and_self(tmp, model)
    _online_cost(recs, model)
    _off_route(tmp, recs)



def _answers(report_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Each query frame's place and confidence, as evaluated (per_query.parquet)."""
    import pyarrow.parquet as pq

    t = pq.read_table(report_dir / "per_query.parquet").to_pydict()
    return np.asarray(t["mcaplace_place"], np.int64), np.asarray(t["mcaplace_confidence"], np.float64)


def _variant(tmp: Path, name: str, source: Path, picked: np.ndarray, detour=None) -> dict[str, Path]:
    """A winter variant made by tools/speed_variant.py, as recordings by frames and with GPS."""
    from mcaplace.stages import convert
    from speed_variant import write_variant

    gps = NORDLAND / "gps" / "route_approx.csv"
    folder = tmp / f"variant-{name}"
    if not folder.is_dir():
        write_variant(source, folder, picked, {"gps": gps}, detour, {"gps": gps} if detour else None)
    recs = {"frames": tmp / f"variant-{name}.mcap", "gps": tmp / f"variant-{name}-gps.mcap", "folder": folder}
    # A frame a second, or the times a variant wrote (speed_variant's --pause: a recording paused and resumed).
    clock = {"timestamps": folder / "times.csv"} if (folder / "times.csv").exists() else {"fps": 1}
    if not recs["frames"].exists():
        convert.main(folder, recs["frames"], convert.ConvertOptions(name=f"winter-{name}", **clock))
        convert.main(folder, recs["gps"], convert.ConvertOptions(gps=folder / "gps.csv", name=f"winter-{name}", **clock))
    return recs


def _engines(tmp: Path, reference: Path, stem: str) -> dict[str, Path]:
    """The default recogniser (hypothesis filter) and 0.5's dense place filter, trained on `reference`."""
    from mcaplace.options import TrainOptions
    from mcaplace.stages import train

    models = {"hypotheses": tmp / f"{stem}-default.mcap", "dense filter (0.5)": tmp / f"{stem}-dense.mcap"}
    for engine, path in models.items():
        if not path.exists():
            extra = {} if engine == "hypotheses" else {"decision": "filter"}
            train.main(reference, path, TrainOptions(jobs=0, overwrite=True, **extra))
    return models


def bench_variants(tmp: Path, quick: bool) -> None:
    """Queries unlike the reference (issue #32), full Nordland summer -> winter: driven backwards, turning
    round mid-way, clips from mid-route, a detour to a stretch the model never saw; the hypothesis filter
    (default) beside 0.5's dense filter and the SeqSLAM-style baseline, batch (smoothed) and online, by frames
    and by GPS; R@1 / R@100P at +-2 frames / by place (+-2 frames or within 50 m along the route)."""
    if not NORDLAND.is_dir():
        report("variants", "skipped: ../shared Nordland data not present")
        return
    from speed_variant import turn

    recs = _nordland_recordings(tmp)
    n = len(list((NORDLAND / "winter").glob("*.png")))
    models = _engines(tmp, recs["summer"], "summer")
    print("  (each figure: +-2 frames of the true frame / +-2 frames or within 50 m of it along the route)", flush=True)
    full = np.arange(n)
    variants = {"as recorded": full, "reversed": full[::-1], f"turning round at {n // 2}": turn(full, n // 2)}
    if quick:
        variants = dict(list(variants.items())[1:2])
    for label, picked in variants.items():
        v = _variant(tmp, label.split()[0], NORDLAND / "winter", picked)
        truths = {"index": v["folder"] / "truth.csv", "place": _same_place(v["folder"] / "truth.csv", v["folder"] / "truth-place.csv")}
        seq = None
        for engine, model in models.items():
            for sensor in ("frames", "gps"):
                for online in (False, True):
                    m = _variant_figures(model, v[sensor], truths, tmp, online, f"{label.split()[0]}-{engine[:5]}-{sensor}",
                                         baselines=seq is None)
                    seq = seq or m
                    how = f"{'online' if online else 'smoothed'}, by {'GPS' if sensor == 'gps' else 'frames'}"
                    extra = ""
                    if label.startswith("turning"):
                        place, _ = _answers(tmp / f"{label.split()[0]}-{engine[:5]}-{sensor}-{'online' if online else 'batch'}-index-report")
                        truth = picked
                        halves = [np.mean(np.abs(place[h] - truth[h]) <= 2) for h in (slice(0, n // 2), slice(n // 2, None))]
                        extra = f", halves R@1 {halves[0]:.3f} / {halves[1]:.3f}"
                    target = ""
                    if engine == "hypotheses" and not label.startswith("as"):
                        r1 = m["place"]["mcaplace"]["recall_at_1"]
                        target = check(r1 >= (0.90 if online else 0.95)) + " (by place)"
                    if engine == "hypotheses" and label.startswith("as") and sensor == "frames":
                        f = m["index"]["mcaplace"]
                        target = check(f["recall_at_1"] >= 0.95 and f["recall_at_100p"] >= 0.85) if online else \
                            check(f["recall_at_1"] >= 0.965 and f["recall_at_100p"] >= 0.886)
                    report(f"winter {label}: {engine}, {how}", _pair(m, "mcaplace") + extra,
                           target + f" ({1000 * m['match_seconds'] / len(picked):.1f} ms/frame)")
        report(f"winter {label}: SeqSLAM-style baseline", _pair(seq, "seqslam"))
    _clips(tmp, models, n, quick)
    _pauses(tmp, models, quick)
    _detour(tmp, quick)


def _first_right(place: np.ndarray, truth: np.ndarray) -> int:
    right = np.flatnonzero((place >= 0) & (np.abs(place - truth) <= 2))
    return int(right[0]) if len(right) else -1


def _clips(tmp: Path, models: dict, n: int, quick: bool) -> None:
    """Clips of 150 frames from along the route: online R@1 beside smoothed, and the first right answer."""
    starts = (600, 1800, 3000) if not quick else (1800,)
    for engine, model in models.items():
        rows = {False: [], True: []}
        for start in starts:
            picked = np.arange(start, start + 150)
            v = _variant(tmp, f"clip{start}", NORDLAND / "winter", picked)
            truths = {"index": v["folder"] / "truth.csv"}
            for online in (False, True):
                name = f"clip{start}-{engine[:5]}"
                m = _variant_figures(model, v["frames"], truths, tmp, online, name)
                place, _ = _answers(tmp / f"{name}-{'online' if online else 'batch'}-index-report")
                rows[online].append((m["index"]["mcaplace"]["recall_at_1"], _first_right(place, picked)))
        smooth, online = np.mean([r for r, _ in rows[False]]), np.mean([r for r, _ in rows[True]])
        firsts = [f for _, f in rows[True]]
        verdict = check(online >= smooth - 0.05 and max(firsts) <= 10) if engine == "hypotheses" else ""
        report(f"clips of 150 frames from {', '.join(map(str, starts))}: {engine}, by frames",
               f"R@1 smoothed {smooth:.3f}, online {online:.3f}; first right online at {firsts}", verdict)


PAUSES = ((1500, 2500), (2000, 500), (3000, 1000), (1500, 1500))  # (paused after, resumed at): the last where it stood


def _pauses(tmp: Path, models: dict, quick: bool) -> None:
    """A recording paused for 600 s and resumed elsewhere on the route (or where it stood, the last): 300
    winter frames before the pause and 300 after; online, the frames until the place is right again and the
    highest confidence of the answers before, and R@1 after the pause, online and smoothed, by frames."""
    from speed_variant import pause, write_times, write_variant

    gps = NORDLAND / "gps" / "route_approx.csv"
    for before, after in PAUSES[:1] if quick else PAUSES:
        picked = np.r_[np.arange(before - 300, before), np.arange(after, after + 300)]
        folder = tmp / f"variant-pause{before}-{after}"
        if not folder.is_dir():
            write_variant(NORDLAND / "winter", folder, picked, {"gps": gps})
            write_times(folder, pause(len(picked), 299, 600.0))
        v = _variant(tmp, f"pause{before}-{after}", NORDLAND / "winter", picked)
        for engine, model in models.items():
            figures = {}
            for online in (True, False):
                name = f"pause{before}-{after}-{engine[:5]}"
                _variant_figures(model, v["frames"], {"index": v["folder"] / "truth.csv"}, tmp, online, name)
                place, confidence = _answers(tmp / f"{name}-{'online' if online else 'batch'}-index-report")
                right = (place >= 0) & (np.abs(place - picked) <= 2)
                back = _first_right(place[300:], picked[300:])
                figures[online] = (back, confidence[300:300 + max(back, 0)].max(initial=0.0), right[300:].mean())
            where = "where it stood" if before == after else f"at {after}"
            target = check(0 <= figures[True][0] <= 10) if engine == "hypotheses" else ""
            report(f"paused 600 s after winter {before}, resumed {where}: {engine}",
                   "; ".join(f"{'online' if online else 'smoothed'}: right again after {back} frames, max conf "
                             f"before {conf:.2f}, R@1 after {r1:.3f}" for online, (back, conf, r1) in figures.items()),
                   target)


def _detour(tmp: Path, quick: bool) -> None:
    """300 frames of a stretch the model never saw, in the middle of a query: the model is summer 0-2875,
    the query winter 1000-2199 with winter 3000-3299 after its 600th frame."""
    from speed_variant import Detour

    gps = NORDLAND / "gps" / "route_approx.csv"
    part = tmp / "summer-part"
    if not part.is_dir():
        from speed_variant import write_variant
        write_variant(NORDLAND / "summer", part, np.arange(2876), {"gps": gps})
    from mcaplace.stages import convert
    part_rec = tmp / "summer-part.mcap"
    if not part_rec.exists():
        convert.main(part, part_rec, convert.ConvertOptions(fps=1, gps=part / "gps.csv", name="summer-part"))
    models = _engines(tmp, part_rec, "part")
    picked = np.arange(1000, 2200)
    v = _variant(tmp, "detour", NORDLAND / "winter", picked, Detour(599, NORDLAND / "winter", 3000, 300))
    off = np.loadtxt(v["folder"] / "offroute.csv", delimiter=",", skiprows=1, dtype=np.int64)
    truth = np.full(len(picked) + len(off), -1)
    rows = np.loadtxt(v["folder"] / "truth.csv", delimiter=",", skiprows=1, dtype=np.int64)
    truth[rows[:, 0]] = rows[:, 1]
    truths = {"index": v["folder"] / "truth.csv"}
    for engine, model in models.items():
        for sensor in (("frames",) if quick else ("frames", "gps")):
            for online in (False, True):
                name = f"detour-{engine[:5]}-{sensor}"
                m = _variant_figures(model, v[sensor], truths, tmp, online, name)
                place, confidence = _answers(tmp / f"{name}-{'online' if online else 'batch'}-index-report")
                share = float(np.mean(place[off] < 0))
                out = np.flatnonzero(place[off] < 0)
                found = int(out[0]) if len(out) else -1
                before = float(confidence[off[:max(found, 0)]].max(initial=0.0))
                after = off[-1] + 1
                back = _first_right(place[after:], truth[after:])
                target = check(share >= 0.95 and 0 <= found <= 10 and before <= 0.5 and 0 <= back <= 10) \
                    if engine == "hypotheses" else ""
                report(f"detour of 300 frames: {engine}, {'online' if online else 'smoothed'}, by {sensor}",
                       f"{share:.3f} not on route, out after {found}, max conf before {before:.2f}, back after {back}",
                       target + f"; on-route R@1 {m['index']['mcaplace']['recall_at_1']:.3f}")


def _timed_peak(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak memory (MB) of a command."""
    t = time.perf_counter()
    mem = peak_rss_mb(cmd)
    return time.perf_counter() - t, mem


def _long_pair(tmp: Path, copies: int) -> tuple[Path, Path, Path]:
    """Summer and winter repeated `copies` times by tools/long_route.py (each copy changed), as recordings at
    10 frames a second, and the winter's truth against the summer (every copy's frame of the place)."""
    from mcaplace.stages import convert

    recs = []
    for season, seed in (("summer", 1), ("winter", 2)):
        folder = tmp / f"long-{season}-{copies}"
        if not folder.is_dir():
            extra = ["--truth", str(tmp / f"long-truth-{copies}.csv"), "--of", str(tmp / f"long-summer-{copies}")] \
                if season == "winter" else []
            subprocess.run([PY, str(ROOT / "tools" / "long_route.py"), str(NORDLAND / season), str(folder), "--copies",
                            str(copies), "--seed", str(seed), *extra], check=True, capture_output=True)
        rec = tmp / f"long-{season}-{copies}.mcap"
        if not rec.exists():
            convert.main(folder, rec, convert.ConvertOptions(fps=10, name=f"{season}-x{copies}"))
        recs.append(rec)
    return recs[0], recs[1], tmp / f"long-truth-{copies}.csv"


def bench_scale(tmp: Path, quick: bool) -> None:
    """Issue #32's scale: `train` and `match` (wall time, peak memory) with n reference and n query frames,
    the routes made by tools/long_route.py (Nordland repeated with per-copy changes of brightness, contrast,
    crop and dropped frames), the growth exponent of `match`, beside 0.5's dense filter where it can run;
    `evaluate` at the longest; online recognition per frame against a long synthetic route."""
    if not NORDLAND.is_dir():
        report("scale", "skipped: ../shared Nordland data not present")
        return
    import math

    sizes = (1, 3) if quick else (1, 3, 11)
    match_s: dict[str, dict[int, tuple[int, float]]] = {"hypotheses": {}, "dense filter (0.5)": {}}
    for copies in sizes:
        summer, winter, truth = _long_pair(tmp, copies)
        n = sum(1 for _ in (tmp / f"long-summer-{copies}").glob("*.png"))
        m = sum(1 for _ in (tmp / f"long-winter-{copies}").glob("*.png"))
        for engine, extra in (("hypotheses", []), ("dense filter (0.5)", ["--decision", "filter"])):
            if engine != "hypotheses" and copies > 3:
                report(f"scale {n} x {m}: {engine}", "skipped: its cost grows with n x m (69 s, 879 MB at 10,000 in "
                                                      "0.5); see the exponent below")
                continue
            model, out = tmp / f"long-model-{engine[:5]}-{copies}.mcap", tmp / f"long-match-{engine[:5]}-{copies}.mcap"
            t_train, mem_train = _timed_peak([PY, "-m", "mcaplace", "train", str(summer), "-o", str(model), "-q",
                                              "--overwrite", *extra])
            t_match, mem_match = _timed_peak([PY, "-m", "mcaplace", "match", str(model), str(winter), "-o", str(out),
                                              "-q", "--overwrite"])
            match_s[engine][copies] = (m, t_match)
            big = engine == "hypotheses" and copies == sizes[-1] and not quick
            verdict = check(t_train <= 60 and t_match <= 60 and max(mem_train, mem_match) <= 2048) + \
                " (<= 60 s each, <= 2 GB)" if big else ""
            report(f"scale {n} x {m}: {engine}, train / match",
                   f"{t_train:.1f} s, {mem_train:.0f} MB / {t_match:.1f} s, {mem_match:.0f} MB", verdict)
        if copies == sizes[-1]:
            t_eval, mem_eval = _timed_peak([PY, "-m", "mcaplace", "evaluate", str(tmp / f"long-match-hypot-{copies}.mcap"),
                                            "-o", str(tmp / f"long-report-{copies}"), "--ground-truth", str(truth),
                                            "--no-baselines", "--no-pictures", "-q", "--overwrite"])
            report(f"scale {m} query frames: evaluate (baselines skipped: quadratic)",
                   f"{t_eval:.1f} s, {mem_eval:.0f} MB", check(t_eval <= 30) + " (<= 30 s)" if not quick else "")
    for engine, runs in match_s.items():
        if len(runs) >= 2:
            (a, ta), (b, tb) = runs[min(runs)], runs[max(runs)]
            k = math.log(tb / ta) / math.log(b / a)
            report(f"scale: growth exponent of match, {engine}, {a} -> {b} frames", f"{k:.2f}",
                   check(k <= 1.2) + " (<= 1.2)" if engine == "hypotheses" and not quick else "")
    for n, target in (((20_000, 5.0),) if quick else ((100_000, 5.0), (1_000_000, 10.0))):
        _online_at_length(n, target)


def _online_at_length(n: int, target: float) -> None:
    """Online recognition per frame (median, features excluded) against n synthetic reference frames: a
    smooth random walk in descriptor space, its query the same walk with noise."""
    from mcaplace.api import PlaceRecognizer
    from mcaplace.determinism import blas_one_thread
    from mcaplace.recognition.online import OnlineRecogniser

    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.standard_normal((n, 64)).astype(np.float32), axis=0) * 0.05
    walk += np.sin(np.arange(n)[:, None] / 50.0 + rng.random(64)[None, :] * 6.28).astype(np.float32)
    t = time.perf_counter()
    model = PlaceRecognizer().fit(descriptors=walk).model_
    fit = time.perf_counter() - t
    engine = OnlineRecogniser(model, keep=False)
    start = n // 3
    query = walk[start:start + 600] + 0.05 * rng.standard_normal((600, 64)).astype(np.float32)
    times = []
    with blas_one_thread():
        for k, q in enumerate(query):
            t = time.perf_counter()
            engine.step(q, k * 10**8)
            times.append(time.perf_counter() - t)
    ms = 1000 * float(np.median(times[100:]))
    report(f"scale: online recognition per frame, {n} reference frames (synthetic)",
           f"{ms:.2f} ms median (train {fit:.0f} s)", check(ms <= target) + f" (<= {target:g} ms)")

def _pair(figures: dict, method: str) -> str:
    a, b = figures["index"][method], figures["place"][method]
    return f"R@1 {a['recall_at_1']:.3f}/{b['recall_at_1']:.3f}, R@100P {a['recall_at_100p']:.3f}/{b['recall_at_100p']:.3f}"


def _odometer_error(tmp: Path, model: Path) -> None:
    """Winter as recorded with an odometer that reads 7 % long, then 7 % short, against the summer model
    with GPS: the filter's speeds (0.8-1.25) must absorb an odometer's scale error."""
    from mcaplace.stages import convert

    folder = tmp / "winter-as"
    d = np.genfromtxt(NORDLAND / "gps" / "route_approx.csv", delimiter=",", names=True)["distance_m"]
    ok = np.isfinite(d)
    d = np.interp(np.arange(len(d)), np.flatnonzero(ok), d[ok])
    truths = {"index": folder / "truth.csv", "place": folder / "truth-place.csv"}
    for scale in (1.07, 0.93):
        odometry = tmp / f"odometry-{scale}.csv"
        np.savetxt(odometry, np.c_[np.arange(len(d)), scale * d, np.zeros(len(d))], fmt=["%d", "%.3f", "%.1f"],
                   delimiter=",", header="frame_index,x,y", comments="")
        rec = tmp / f"winter-odometer-{scale}.mcap"
        convert.main(folder, rec, convert.ConvertOptions(fps=1, odometry=odometry, name="winter", overwrite=True))
        for online in (False, True):
            m = _variant_figures(model, rec, truths, tmp, online, f"filter-odometer-{scale}")
            f = m["place"]["mcaplace"]
            report(f"  odometer reading {scale:.2f}x, {'online' if online else 'smoothed'}, by distance", _pair(m, "mcaplace"),
                   check(f["recall_at_1"] >= (0.90 if online else 0.95)) + f" (by place, R@1 >= {0.90 if online else 0.95})")


def _shifted_and_self(tmp: Path, model: Path) -> None:
    """The viewpoint-shifted winter and the reference itself, through the filter, by frames (no GPS)."""
    from mcaplace.stages import convert

    folders = {"shifted": tmp / "shifted", "summer": NORDLAND / "summer"}
    for name, target, want in (("shifted", "shifted winter (viewpoint), smoothed, by frames", 0.85),
                               ("summer", "self-match (summer against its own model), smoothed, by frames", 0.99)):
        plain = tmp / f"{name}-frames.mcap"
        if not plain.exists():
            convert.main(folders[name], plain, convert.ConvertOptions(fps=1, name=name, overwrite=True))
        truth = tmp / f"{name}-truth.csv"
        count = len(list((NORDLAND / "winter").glob("*.png")))
        np.savetxt(truth, np.c_[np.arange(count), np.arange(count)], fmt="%d", delimiter=",", header="query,reference",
                   comments="")
        m = _variant_figures(model, plain, {"index": truth, "place": _same_place(truth, tmp / f"{name}-truth-place.csv")},
                             tmp, False, f"filter-{name}")
        f = m["index"]["mcaplace"]
        report(target, _pair(m, "mcaplace"), check(f["recall_at_1"] >= want) + f" (R@1 >= {want})")


def _online_cost(recs: dict, model_path: Path) -> None:
    """Online recognition per query frame against the 3,576-frame reference, descriptors made beforehand:
    the PCA, the SVMs' evidence and the filter's forward step (mcaplace.recognition.online), by frames."""
    from mcaplace.outputs.modelfile import read_model
    from mcaplace.traverse import load_traverse
    from mcaplace.determinism import blas_one_thread
    from mcaplace.recognition.online import OnlineRecogniser

    model = read_model(model_path)
    q = load_traverse(recs["winter"], model.conf)
    n, n_ref = len(q.descriptors), len(model.reference_features)

    def online(m: int):
        engine = OnlineRecogniser(model)
        with blas_one_thread():  # held for the run, as match --online and live hold it
            for k, d in enumerate(q.descriptors[:m]):
                engine.step(d, k * 10**9)

    online(64)  # compiled
    t = time.perf_counter()
    online(n)
    per_frame = 1000 * (time.perf_counter() - t) / n
    report(f"online recognition, per query frame ({n_ref} reference frames)", f"{per_frame:.2f} ms",
           check(per_frame <= 5.0) + " (<= 5 ms, features excluded)")


def _off_route(tmp: Path, recs: dict) -> None:
    """The second half of winter against a model of the first half of summer: a route the model never saw."""
    from mcaplace.options import MatchOptions, TrainOptions
    from mcaplace.stages import convert, match, train
    from mcaplace.io import open_recording
    from speed_variant import write_variant

    n = len(list((NORDLAND / "winter").glob("*.png")))
    half = n // 2
    first, second = tmp / "summer-first-half", tmp / "winter-second-half"
    if not first.is_dir():
        write_variant(NORDLAND / "summer", first, np.arange(half))
        write_variant(NORDLAND / "winter", second, np.arange(half, n))
    model = tmp / "first-half.mcap"
    if not model.exists():
        convert.main(first, tmp / "first.mcap", convert.ConvertOptions(fps=1, overwrite=True))
        convert.main(second, tmp / "second.mcap", convert.ConvertOptions(fps=1, overwrite=True))
        train.main(tmp / "first.mcap", model, TrainOptions(jobs=0, overwrite=True))
    import json
    for online in (False, True):
        out = tmp / f"off-route-{online}.mcap"
        match.main(model, tmp / "second.mcap", out, MatchOptions(online=online, overwrite=True))
        with open_recording(out) as rec:
            places = [json.loads(m.data)["place_frame"] for _, _, m in rec.iter_messages(["/mcaplace/match"])]
        share = float(np.mean(np.asarray(places) < 0))
        report(f"off-route: winter 2nd half vs a model of summer's 1st half, {'online' if online else 'smoothed'}",
               f"{share:.3f} of frames not on this route", check(share >= 0.95) + " (>= 0.95)")


def _in_segment(model_path: Path, query: Path) -> None:
    """Which frame of an answer segment is the place: the same relative offset, or the nearest in features."""
    from mcaplace.evaluate import frames
    from mcaplace.outputs.modelfile import read_model
    from mcaplace.recognition.matching import match_traverse, nearest_in_segments
    from mcaplace.traverse import load_traverse

    model = read_model(model_path)
    q = load_traverse(query, model.conf)
    result = match_traverse(model, q.descriptors, q.times, q.distances)
    truth = frames.truth_by_index(len(q.times), len(model.reference_times), 2)
    fine = model.arrays[-1].bounds
    near = nearest_in_segments(result.answer, fine, result.features, model.reference_features)
    for name, place in (("same relative offset", result.place_frame), ("nearest in feature space", near)):
        f, _ = frames.frame_figures(place[:, None], result.confidence, truth)
        report(f"  paper, the frame inside the answer segment: {name}", _fmt(f))


def _timed_run(args: list[str], tmp: Path) -> tuple[float, float, str]:
    """Wall seconds, peak memory (MB) and stderr of one mcaplace command in a process of its own."""
    code = ("import resource, subprocess, sys, time; t = time.perf_counter();"
            " p = subprocess.run(sys.argv[1:], capture_output=True, text=True); w = time.perf_counter() - t;"
            " sys.stderr.write(p.stderr); print(w, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,"
            " p.returncode)")
    out = subprocess.run([PY, "-c", code, PY, "-m", "mcaplace", *args], capture_output=True, text=True, check=True)
    wall, rss, rc = out.stdout.split()
    if rc != "0":
        raise RuntimeError(out.stderr[-2000:])
    return float(wall), int(rss) / 1024, out.stderr


def _folder_of(n: int, tmp: Path) -> Path:
    """A reference of n frames: Nordland's summer and winter traverses end to end, as often as needed
    (hard links; frame times run on at 1 frame/s)."""
    folder = tmp / f"ref{n}"
    if not folder.is_dir():
        folder.mkdir()
        frames = sorted((NORDLAND / "summer").glob("*.png")) + sorted((NORDLAND / "winter").glob("*.png"))
        for i in range(n):
            os.link(frames[i % len(frames)], folder / f"{i:06d}.png")
    return folder


def bench_pipeline(tmp: Path, quick: bool) -> None:
    """The whole run on full Nordland (convert to report, baselines included), with the default and with
    the paper; where the time goes; and how training and matching cost grow with the reference."""
    if not NORDLAND.is_dir():
        report("pipeline", "skipped: ../shared Nordland data not present")
        return
    gps = NORDLAND / "gps" / "route_approx.csv"
    common = [str(NORDLAND / "summer"), str(NORDLAND / "winter"), "--fps", "1", "--gps", str(gps), "--tolerance", "2"]
    walls = {}
    for config, target in (("default", 60), ("paper", 120)):
        wall, mb, err = _timed_run(["run", *common, "-o", str(tmp / f"run-{config}"), "--config", config,
                                    "--overwrite"], tmp)
        walls[config] = wall
        report(f"mcaplace run, full Nordland, --config {config}", f"{wall:.1f} s wall, {mb:.0f} MB peak",
               check(wall <= target and (config != "default" or mb <= 1024)) + f" (<= {target} s"
               + (", <= 1 GB)" if config == "default" else ")"))
    # Issue #32: the default run no slower than 0.5's, whose engine is the dense filter: measured here, in the
    # same hour (this machine's speed varies from hour to hour: the paper's run took 97 s and 82 s on one
    # commit on 2026-12-21).
    wall, mb, _ = _timed_run(["run", *common, "-o", str(tmp / "run-dense"), "--decision", "filter", "--overwrite"],
                             tmp)
    report("  the same with 0.5's dense filter (--decision filter)", f"{wall:.1f} s wall, {mb:.0f} MB peak",
           f"default / dense {walls['default'] / wall:.2f}: " + check(walls["default"] <= wall) + " (<= 1)")
    # What a run writes, against what it reads (issue #20). Nordland's 64 x 32 frames are a worst case: the
    # per-frame costs (a 3 KB feature cache row, a match image drawn at 96 pixels) outweigh 2.4 KB frames.
    run = tmp / "run-default"
    read = sum(p.stat().st_size for s in ("summer", "winter") for p in (NORDLAND / s).iterdir())
    written = {p.relative_to(run).as_posix(): p.stat().st_size for p in run.rglob("*") if p.is_file()}
    total = sum(written.values())
    caches = sum(v for k, v in written.items() if k.endswith(".features.arrow"))
    report("  written by the default run", f"{total / 1e6:.1f} MB for {read / 1e6:.1f} MB of frames: "
           f"{total / read:.2f} x ({(total - caches) / read:.2f} x without the feature caches; matches.mcap "
           f"{written['matches.mcap'] / 1e6:.1f} MB, report.mcap {written['report/report.mcap'] / 1e6:.1f} MB, "
           f"model {written['model.mcap'] / 1e6:.1f} MB)", check(total <= 2.5 * read)
           + " (<= 2.5 x, issue #35; 0.4: 6.9 x, 5.6 x without caches)")
    # Where the time goes: each stage alone, on the run's own files.
    stages = [("convert (both traverses)", None),
              ("train", ["train", str(run / "reference.mcap"), "-o", str(tmp / "m.mcap"), "--overwrite"]),
              ("match (with the match image)", ["match", str(tmp / "m.mcap"), str(run / "matches.mcap"), "-o",
                                                str(tmp / "x.mcap"), "--reference", str(run / "reference.mcap"),
                                                "--overwrite"]),
              ("evaluate (with the baselines)", ["evaluate", str(tmp / "x.mcap"), "-o", str(tmp / "r"),
                                                 "--tolerance", "2", "--overwrite"])]
    for name, args in stages:
        if args is None:
            wall = sum(_timed_run(["convert", str(NORDLAND / s), "-o", str(tmp / f"c{s}.mcap"), "--fps", "1",
                                   "--gps", str(gps), "--overwrite"], tmp)[0] for s in ("summer", "winter"))
            mb = float("nan")
        else:
            wall, mb, _ = _timed_run(args, tmp)
        report(f"  stage: {name}", f"{wall:.1f} s, {mb:.0f} MB peak")
    # How cost grows: train on n reference frames; match the winter traverse (3,576 frames) against them.
    sizes = (1000, 3576) if quick else (1000, 3576, 10000, 30000)
    rows = []
    for n in sizes:
        ref = tmp / f"ref{n}.mcap"
        if not ref.exists():
            _timed_run(["convert", str(_folder_of(n, tmp)), "-o", str(ref), "--fps", "1"], tmp)
        model = tmp / f"model{n}.mcap"
        t_train, m_train, _ = _timed_run(["train", str(ref), "-o", str(model), "--overwrite"], tmp)
        t_match, m_match, _ = _timed_run(["match", str(model), str(run / "matches.mcap"), "-o",
                                          str(tmp / f"x{n}.mcap"), "--overwrite"], tmp)
        rows.append((n, t_train, m_train, t_match, m_match))
        report(f"  {n} reference frames: train / match 3,576 query frames",
               f"{t_train:.1f} s, {m_train:.0f} MB / {t_match:.1f} s, {m_match:.0f} MB")
    n = np.log([r[0] for r in rows])
    for col, name in ((1, "train time"), (2, "train memory"), (3, "match time"), (4, "match memory")):
        slope = np.polyfit(n, np.log([r[col] for r in rows]), 1)[0]
        verdict = {1: check(slope <= 1.15) + " (<= linear)", 2: check(slope <= 1.15) + " (<= linear)",
                   3: check(slope <= 0.5) + " (about flat: candidates from the index, not every reference frame)",
                   4: check(slope <= 0.5) + " (about flat: the hypotheses held, not the route)"}
        report(f"  growth exponent of {name} with the reference", f"{slope:.2f}", verdict[col])
    # Matching cost per query frame as the query grows, against one reference.
    per = []
    for m in (1000, 3576):
        q = tmp / f"q{m}.mcap"
        _timed_run(["convert", str(run / "matches.mcap"), "-o", str(q), "--max-frames", str(m), "--overwrite"], tmp)
        wall, _, _ = _timed_run(["match", str(tmp / "model3576.mcap"), str(q), "-o", str(tmp / f"y{m}.mcap"),
                                 "--overwrite"], tmp)
        per.append(wall / m * 1000)
    report("  match cost per query frame, 1,000 vs 3,576 query frames", f"{per[0]:.2f} vs {per[1]:.2f} ms",
           check(per[1] <= 1.2 * per[0]) + " (flat)")


_ONE_CORE = ("import os, sys; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))});"
             " from mcaplace.cli import main; sys.exit(main(sys.argv[1:]))")


def _live_figures(model: Path, query: Path, out: Path, *extra: str) -> dict:
    """`mcaplace live --rate max` on one core, the server on and the recording written: its summary."""
    from mcaplace.io import open_recording

    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    subprocess.run([PY, "-c", _ONE_CORE, "live", str(model), str(query), "--rate", "max", "--port", "0", "-o",
                    str(out), "--overwrite", "-q", *extra], check=True, capture_output=True, env=env)
    with open_recording(out) as rec:
        return rec.metadata()["mcaplace.match"]


def bench_live(tmp: Path, quick: bool) -> None:
    """`mcaplace live` against the 3,576-frame Nordland reference and a 30,000-frame one, on one core: each
    frame's latency from its arrival to its published answer (features, evidence, filter, the channels
    published and recorded), the throughput at --rate max, beside `match --online` of the same frames in
    the same run (the baseline: the same recognition, from a file, nothing published live)."""
    if not NORDLAND.is_dir():
        report("live", "skipped: ../shared Nordland data not present")
        return
    from mcaplace.options import TrainOptions
    from mcaplace.stages import train

    recs = _nordland_recordings(tmp)
    model = tmp / "default.mcap"
    if not model.exists():
        train.main(recs["summer"], model, TrainOptions(jobs=0, overwrite=True))
    big_n = 10000 if quick else 30000
    big = tmp / f"model{big_n}.mcap"
    if not big.exists():
        ref = tmp / f"ref{big_n}.mcap"
        if not ref.exists():
            _timed_run(["convert", str(_folder_of(big_n, tmp)), "-o", str(ref), "--fps", "1"], tmp)
        _timed_run(["train", str(ref), "-o", str(big), "--overwrite"], tmp)
    frames = 1000 if quick else 3576
    for n, m, target, extra in ((3576, model, 10.0, ["--reference", str(recs["summer"])]), (big_n, big, 30.0, [])):
        cap = [] if frames == 3576 else ["--max-frames", str(frames)]
        f = _live_figures(m, recs["winter"], tmp / f"live{n}.mcap", *extra, *cap)
        t = time.perf_counter()
        subprocess.run([PY, "-c", _ONE_CORE, "match", str(m), str(recs["winter"]), "--online", "-o",
                        str(tmp / f"online{n}.mcap"), "--overwrite", "-q", *extra], check=True, capture_output=True)
        baseline = (time.perf_counter() - t) / 3576 * 1000
        p50 = float(f["latency_p50_ms"])
        report(f"live, {n} reference frames: latency median / p90 / p99", f"{p50:.1f} / {float(f['latency_p90_ms']):.1f}"
               f" / {float(f['latency_p99_ms']):.1f} ms", check(p50 <= target) + f" (median <= {target:.0f} ms, one core)")
        report(f"  --rate max throughput ({f['frames']} frames, motion by {f['motion']})",
               f"{float(f['frames_per_second']):.0f} frames/s, {f['dropped']} dropped",
               f"{p50 / baseline:.2f}x match --online's {baseline:.1f} ms per frame (all in, same run)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller sizes; bundled sample only")
    ap.add_argument("--only", choices=("convert", "features", "svm", "agreement", "batch", "long", "accuracy", "speeds",
                                       "variants", "scale", "pipeline", "live", "fleet"), help="run one group")
    ap.add_argument("--routes", type=lambda t: tuple(int(x) for x in t.split(",")), metavar="N,N,...",
                    help="fleet: the batch sizes to measure (default 100,1000; --quick 100,300), e.g. 100,10000")
    args = ap.parse_args()
    from mcaplace.progress import set_quiet
    set_quiet(True)
    print(f"{'benchmark':<58} {'measured (same run)':<34} verdict")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.only in (None, "convert"):
            bench_convert(tmp, args.quick)
            bench_clock(tmp, args.quick)
        if args.only in (None, "features"):
            bench_features(args.quick)
        if args.only in (None, "svm"):
            bench_svm(tmp, args.quick)
        if args.only in (None, "agreement"):
            bench_agreement(tmp, args.quick)
        if args.only in (None, "batch"):
            bench_batch(tmp, args.quick)
        if args.only in (None, "long"):
            bench_long(tmp, args.quick)
        if args.only in (None, "accuracy"):
            bench_accuracy(tmp, args.quick)
        if args.only in (None, "speeds"):
            bench_speeds(tmp, args.quick)
        if args.only in (None, "variants"):
            bench_variants(tmp, args.quick)
        if args.only in (None, "scale"):
            bench_scale(tmp, args.quick)
        if args.only in (None, "pipeline"):
            bench_pipeline(tmp, args.quick)
        if args.only in (None, "live"):
            bench_live(tmp, args.quick)
        if args.only in (None, "fleet"):
            bench_fleet(tmp, args.quick, args.routes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
