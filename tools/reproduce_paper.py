"""The paper's kind of experiment on the whole Nordland data: summer reference, winter query (3576 frames
each), several scale combinations (coarse plus fine, as the paper's Figures 8 and 9), with PCA and with GIST,
single scale against multi-scale, plus the baselines, at the paper's segment level and at frame level; and
the default recogniser at frame level on the winter and on a sideways-shifted winter traverse. Writes
docs/results.md and docs/results/*.png.

    python tools/reproduce_paper.py [--data ../shared/data/nordland_seqslam_trimmed] [--grid paper] [--jobs 0]

One model per descriptor is trained with every scale used by any combination; a combination is that
model restricted to its scales (the SVMs of a scale do not depend on the other scales).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcaplace.evaluate import plots  # noqa: E402
from mcaplace.outputs.modelfile import read_model  # noqa: E402
from mcaplace.recognition.matching import match_traverse  # noqa: E402
from mcaplace.progress import set_quiet  # noqa: E402
from mcaplace.stages import convert, train  # noqa: E402
from mcaplace.evaluate.evaluation import evaluate_arrays  # noqa: E402
from mcaplace.options import EvaluateOptions  # noqa: E402
from mcaplace.traverse import load_traverse  # noqa: E402
from mcaplace.outputs.scores import score_arrays  # noqa: E402

COMBINATIONS = [(15, 85), (40, 85), (15, 40, 85), (30, 120), (40, 120), (15, 40, 120)]


KEPT = "## At any speed"  # from here to the curves: written from benchmarks/run.py (--only speeds, variants)


def _keep_section(text: str, old: Path) -> str:
    """The new results with the old file's KEPT sections (to the curves) put back before the curves."""
    if not old.exists() or KEPT not in old.read_text():
        return text
    before = old.read_text()
    start = before.index(KEPT)
    end = before.find("\n## PR curves", start + len(KEPT))
    section = before[start:] if end < 0 else before[start:end + 1]
    at = text.find("## PR curves")
    return text + "\n" + section if at < 0 else text[:at] + section + text[at:]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "nordland_seqslam_trimmed")
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    ap.add_argument("--work", type=Path, help="folder for recordings and models (default: a temporary one)")
    ap.add_argument("--grid", default="paper")
    ap.add_argument("--firing", default="logistic")
    ap.add_argument("--features", nargs="+", default=["pca", "gist"])
    ap.add_argument("--tolerance", type=int, default=2, help="ground truth tolerance in frames")
    ap.add_argument("--jobs", type=int, default=0)
    args = ap.parse_args()
    if not (args.data / "summer").is_dir():
        print(f"reproduce_paper: no Nordland data at {args.data}", file=sys.stderr)
        return 2
    set_quiet(False)
    started = time.perf_counter()
    work = args.work or Path(tempfile.mkdtemp(prefix="mcaplace-paper-"))
    work.mkdir(parents=True, exist_ok=True)
    gps = args.data / "gps" / "route_approx.csv"
    recs = {}
    for season in ("summer", "winter"):
        recs[season] = work / f"{season}.mcap"
        if not recs[season].exists():
            convert.main(args.data / season, recs[season], convert.ConvertOptions(fps=1, gps=gps, name=season))
    scales = sorted({s for c in COMBINATIONS for s in c})
    # The paper's evaluation (segments; the baseline's sequences of 10 frames as in earlier versions), and
    # the field's (frames, sequences of 20).
    eopts = EvaluateOptions(ground_truth="index", tolerance=args.tolerance, level="segment", baseline_length=10)
    fopts = EvaluateOptions(ground_truth="index", tolerance=args.tolerance, level="frame", baseline_length=20)
    frame_rows = []
    rows, timings, pictures, degenerate = [], {}, {}, []
    for feat in args.features:
        model_path = work / f"model-{feat}-{args.grid}-{args.firing}.mcap"
        seconds_file = model_path.with_name(model_path.name + ".seconds")
        if not model_path.exists():
            t = time.perf_counter()
            train.main(recs["summer"], model_path, train.TrainOptions(
                config="paper", features=feat, scales=tuple(scales), grid=args.grid, firing=args.firing,
                jobs=args.jobs))
            seconds_file.write_text(f"{time.perf_counter() - t:.1f}")
        # A reused model reports the time it took when it was trained.
        trained = float(seconds_file.read_text()) if seconds_file.exists() else float("nan")
        timings[f"train {feat} ({sum(scales)} SVMs, scales {scales}, --jobs {args.jobs or os.cpu_count()})"] = trained
        model = read_model(model_path)
        for a in model.arrays:  # SVMs whose chosen model is the grid's corner: always "not this place"
            degenerate.append((feat, a.n_segments, int(((a.C == a.C.min()) & (a.gamma == 2.0**-15)).sum())))
        query = load_traverse(recs["winter"], model.conf)
        for combo in COMBINATIONS:
            t = time.perf_counter()
            sub = dataclasses.replace(model, arrays=[model.arrays[scales.index(s)] for s in combo])
            result = match_traverse(sub, query.descriptors, query.times, query.distances)
            z = score_arrays(sub, query, result)
            ev = evaluate_arrays(z, eopts, recs["winter"], {"features": feat})
            timings[f"match + evaluate {feat} {combo}"] = time.perf_counter() - t
            rows.append((feat, combo, ev.report))
            frame_rows.append((f"paper {feat}", combo, "winter",
                               evaluate_arrays(z, fopts, recs["winter"], {"features": feat}).report))
            name = f"pr_{feat}_{'_'.join(map(str, combo))}"
            pictures[name] = plots.pr_curves(ev.curves, f"Nordland summer -> winter, {feat}, scales {combo}")
    frame_rows += default_rows(args, work, recs, fopts, timings)
    total = time.perf_counter() - started
    args.degenerate = degenerate
    args.frame_rows = frame_rows
    write_results(args, rows, timings, pictures, total)
    return 0


def default_rows(args, work: Path, recs: dict, fopts, timings: dict) -> list:
    """The default recogniser, frame level: winter, and winter shifted sideways (12 % of the width cropped
    from the left and resized back: a viewpoint change)."""
    from shift_view import shift_folder  # beside this script

    shifted = work / "shifted"
    if not shifted.is_dir():
        shift_folder(args.data / "winter", shifted)
    recs = {**recs, "shifted": work / "shifted.mcap"}
    if not recs["shifted"].exists():
        convert.main(shifted, recs["shifted"], convert.ConvertOptions(fps=1, gps=args.data / "gps" / "route_approx.csv",
                                                                      name="shifted"))
    out = []
    for feat in args.features:
        model_path = work / f"model-{feat}-default.mcap"
        t = time.perf_counter()
        train.main(recs["summer"], model_path, train.TrainOptions(features=feat, jobs=args.jobs, overwrite=True))
        timings[f"train {feat}, default recogniser"] = time.perf_counter() - t
        model = read_model(model_path)
        for query in ("winter", "shifted"):
            q = load_traverse(recs[query], model.conf)
            t = time.perf_counter()
            result = match_traverse(model, q.descriptors, q.times, q.distances)
            z = score_arrays(model, q, result)
            out.append((f"default {feat}", tuple(model.scales), query,
                        evaluate_arrays(z, fopts, recs[query], {"features": feat}).report))
            timings[f"match + evaluate {feat} {query}, default recogniser"] = time.perf_counter() - t
    return out


def _f(x) -> str:
    return "-" if x is None else f"{x:.3f}"


def write_results(args, rows, timings, pictures, total) -> None:
    out = args.out
    (out / "results").mkdir(parents=True, exist_ok=True)
    for name, png in pictures.items():
        (out / "results" / f"{name}.png").write_bytes(png)
    gt = rows[0][2]["ground_truth"]
    lines = ["# Results: the paper's experiment on Nordland (summer reference, winter query)", "",
             f"Produced by `python tools/reproduce_paper.py --grid {args.grid} --firing {args.firing}` "
             f"on this project's 2-core machine (this run: {total / 60:.1f} min; training times below).", "",
             "Data: the whole trimmed Nordland set, 3576 frames per traverse, frame i of winter is the place of "
             "frame i of summer. Segments are counted **per traverse** and cut by frame count. Ground truth: "
             f"index correspondence, segment level, tolerance {gt['tolerance_frames']} frames around the query "
             "segment's middle frame. A multi-scale answer is correct when it names the right finest segment; a "
             "single scale is judged at its own segments (as in the paper, coarser scales get a larger implied "
             "tolerance). Training: PCA (38 components) or GIST (PCA to 32), N = 9 negative segments, "
             f"5-fold CV over the {args.grid} C x gamma grid, firing scores `{args.firing}`.", ""]
    for sweep, suffix in (("rank sweep (the paper's)", ""), ("threshold sweep", "/threshold")):
        lines += [f"## Recall at 100 % precision, {sweep}", "",
                  "| features | scales | finest segment | multi | " + "single (coarse → fine) | best single | multi − finest single | multi − best single | nn | seqslam |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        gains = []
        for feat, combo, rep in rows:
            m = rep["methods"]
            multi = m[f"multi{suffix}"]
            singles = [m[f"single:{s}{suffix}"]["recall_at_100p"] for s in combo]
            metres = rep["ground_truth"]["finest_segment_metres"]
            gains.append(multi["improvement_over_best_single"])
            lines.append(f"| {feat} | {','.join(map(str, combo))} | {rep['ground_truth']['finest_segment_frames']:.0f} frames"
                         + (f", {metres / 1000:.1f} km" if metres else "") + f" | {_f(multi['recall_at_100p'])} | "
                         + " / ".join(_f(v) for v in singles) + f" | {_f(max(singles))} | "
                         f"{multi['improvement_over_finest_single']:+.3f} | {multi['improvement_over_best_single']:+.3f} | "
                         f"{_f(m['nn' + suffix]['recall_at_100p'])} | {_f(m['seqslam' + suffix]['recall_at_100p'])} |")
        lines += ["", f"Mean improvement of multi over the best single scale: {sum(gains) / len(gains):+.3f} "
                      f"(absolute recall); better in {sum(g > 0 for g in gains)} of {len(gains)} experiments.", ""]
    lines += ["## Area under the PR curve and recall@1 (threshold sweep)", "",
              "| features | scales | multi AUC | finest single AUC | nn AUC | seqslam AUC | multi R@1 | finest single R@1 | nn R@1 | seqslam R@1 | no coherent match |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for feat, combo, rep in rows:
        m = rep["methods"]
        fs = f"single:{combo[-1]}/threshold"
        lines.append(f"| {feat} | {','.join(map(str, combo))} | {_f(m['multi/threshold']['auc'])} | {_f(m[fs]['auc'])} | "
                     f"{_f(m['nn/threshold']['auc'])} | {_f(m['seqslam/threshold']['auc'])} | "
                     f"{_f(m['multi']['recall_at_1'])} | {_f(m[fs]['recall_at_1'])} | {_f(m['nn']['recall_at_1'])} | "
                     f"{_f(m['seqslam']['recall_at_1'])} | {_f(m['multi']['no_match_fraction'])} |")
    lines += ["", "AUC is average precision (Σ (R_k − R_{k−1}) P_k from recall 0).", ""]
    lines += ["## Frame level (the field's convention): the default recogniser and the paper's", "",
              f"Every query frame is judged: its answer is right within ±{args.tolerance} frames of the true place; "
              "the threshold sweep runs over each frame's confidence; AUC is average precision. `mcaplace` is the "
              "recogniser of the configuration (the default: exemplar-sized SVM arrays, evidence standardised "
              "across the query and fused over scales with the contrast-enhanced distances, a sequence search "
              "of 20 frames); `multi` is the paper's verification, a frame's place being the frame of the answer "
              "segment at the same relative offset; `seqslam` is the baseline on the same features with the same "
              "sequence search (20 frames); pySeqSLAM's own code with 20-frame sequences gets R@1 0.75, R@100P "
              "0.52, AUC 0.74 on this pair (the peer figures that came with the data; not rerun here).", "",
              "| recogniser | scales | query | answer | R@1 | R@100P | AUC | seqslam R@1 | seqslam R@100P | seqslam AUC | nn R@1 |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, combo, query, rep in args.frame_rows:
        m = rep["methods"]
        main = "mcaplace" if "mcaplace" in m else "multi"
        lines.append(f"| {name} | {','.join(map(str, combo))} | {query} | {main} | {_f(m[main]['recall_at_1'])} | "
                     f"{_f(m[main]['recall_at_100p'])} | {_f(m[main]['auc'])} | {_f(m['seqslam']['recall_at_1'])} | "
                     f"{_f(m['seqslam']['recall_at_100p'])} | {_f(m['seqslam']['auc'])} | {_f(m['nn']['recall_at_1'])} |")
    lines += ["", "## Run time", ""]
    lines += [f"- {k}: {v:.0f} s" for k, v in timings.items()]
    lines += ["", "## PR curves", ""]
    lines += [f"![{name}](results/{name}.png)" for name in pictures]
    auc_better = sum(r["methods"]["multi/threshold"]["auc"] > r["methods"][f"single:{c[-1]}/threshold"]["auc"]
                     for _, c, r in rows)
    r1_better = sum(r["methods"]["multi"]["recall_at_1"] > r["methods"][f"single:{c[-1]}"]["recall_at_1"]
                    for _, c, r in rows)
    no_match = [r["methods"]["multi"]["no_match_fraction"] for _, _, r in rows]

    def span(values, pct=True):
        lo, hi = min(values), max(values)
        return f"{lo:.0%}–{hi:.0%}" if pct else f"{lo:.3f}–{hi:.3f}"

    fine_r1 = span([r["methods"][f"single:{c[-1]}"]["recall_at_1"] for _, c, r in rows])
    nn_r1 = span([r["methods"]["nn"]["recall_at_1"] for _, _, r in rows])
    seq_r1 = span([r["methods"]["seqslam"]["recall_at_1"] for _, _, r in rows])
    seq_100 = span([r["methods"]["seqslam/threshold"]["recall_at_100p"] for _, _, r in rows])
    degenerate = ", ".join(f"{feat} {s}: {d}/{s}" for feat, s, d in args.degenerate)
    lines += ["", "## Reading the numbers", "",
              "**The paper's claim is not reproduced on this data.** The paper reports +56.6 % recall at 100 % "
              "precision for multi-scale over single-scale; here recall at 100 % precision is near zero for every "
              "SVM configuration, single or multi, in both sweeps. What is measured, and why:", "",
              "- *The rank sweep gives 0 for every method*: its first point includes the rank-1 answer of every "
              "query, so precision is 1 only if every query segment is matched correctly. The paper's datasets "
              "(a race track, a campus on one weekday) had only small appearance changes between traverses; on "
              "summer → winter Nordland no method gets every segment right, and the threshold sweep is the "
              "informative one.",
              "- *The SVM arrays transfer poorly across seasons.* At the finest scale, single-scale recall@1 is "
              f"{fine_r1}, while the nearest reference frame on the very same features is right {nn_r1} of the time "
              f"and sequence matching {seq_r1}. Winter frames (snow) lie outside the region of feature space the "
              "summer SVMs were trained on, where an RBF SVM's output is governed by its intercept and a few "
              "support vectors rather than by the place. A few SVMs then fire for most winter segments (the "
              "horizontal stripes of the score matrices, `results/` and `mcaplace evaluate`'s score_matrix "
              "pictures), and the per-column normalisation of the paper does not remove such per-SVM offsets. "
              "Cross-validated accuracy on 1:9 imbalanced, temporally contiguous folds also often prefers the "
              f"model that always says \"not this place\" (C = 2^-1, gamma = 2^-15): {degenerate} SVMs.",
              f"- *Multi-scale verification does what the paper describes*: it turns many wrong answers into \"no "
              f"coherent match\" ({span(no_match)} of the query segments) and so raises "
              f"the area under the PR curve over the finest single scale in {auc_better} of {len(rows)} "
              f"experiments and recall@1 in {r1_better} of {len(rows)}; but when almost nothing is right at the "
              "highest scores, removing false positives cannot create recall at 100 % precision.",
              f"- *SeqSLAM-style sequence matching is the method to beat on this data* ({seq_100} recall at 100 % "
              "precision, threshold sweep): its local contrast enhancement removes exactly the global offsets that defeat the SVM "
              "array, and the sequence constraint rejects isolated look-alikes.",
              "- Options that stay within the method (`--firing platt`, `--negatives all`) did not change this "
              "picture on the bundled sample; they are there to try on other data.", ""]
    (out / "results.md").write_text(_keep_section("\n".join(lines), out / "results.md"))
    (out / "results" / "results.json").write_text(json.dumps(
        [{"features": f, "scales": list(c), "report": r} for f, c, r in rows], indent=1, sort_keys=True))


if __name__ == "__main__":
    raise SystemExit(main())
