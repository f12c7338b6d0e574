"""The paper's kind of experiment on the whole Nordland data: summer reference, winter query (3576 frames
each), several scale combinations (coarse plus fine, as the paper's Figures 8 and 9), with PCA and with GIST,
single scale against multi-scale, plus the baselines. Writes docs/results.md and docs/results/*.png.

    python tools/reproduce_paper.py [--data ../shared/data/nordland_seqslam_trimmed] [--grid paper] [--jobs 0]

One model per descriptor is trained with every scale used by any combination; a combination is that
model restricted to its scales (the SVMs of a scale do not depend on the other scales).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcaplace.evaluate import plots  # noqa: E402
from mcaplace.io.modelfile import read_model  # noqa: E402
from mcaplace.matching import match_traverse  # noqa: E402
from mcaplace.progress import set_quiet  # noqa: E402
from mcaplace.stages import convert, train  # noqa: E402
from mcaplace.stages.evaluate import EvaluateOptions, evaluate_arrays  # noqa: E402
from mcaplace.stages.features import load_traverse  # noqa: E402
from mcaplace.stages.match import score_arrays  # noqa: E402

COMBINATIONS = [(15, 85), (40, 85), (15, 40, 85), (30, 120), (40, 120), (15, 40, 120)]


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
    eopts = EvaluateOptions(ground_truth="index", tolerance=args.tolerance)
    rows, timings, pictures = [], {}, {}
    for feat in args.features:
        model_path = work / f"model-{feat}-{args.grid}-{args.firing}.mcap"
        t = time.perf_counter()
        if not model_path.exists():
            train.main(recs["summer"], model_path, train.TrainOptions(
                features=feat, scales=tuple(scales), grid=args.grid, firing=args.firing, jobs=args.jobs))
        timings[f"train {feat} ({sum(scales)} SVMs, scales {scales})"] = time.perf_counter() - t
        model = read_model(model_path)
        query = load_traverse(recs["winter"], model.conf)
        for combo in COMBINATIONS:
            t = time.perf_counter()
            sub = dataclasses.replace(model, arrays=[model.arrays[scales.index(s)] for s in combo])
            result = match_traverse(sub, query.descriptors, query.times, query.distances)
            z = score_arrays(sub, query, result)
            ev = evaluate_arrays(z, eopts, recs["winter"], {"features": feat})
            timings[f"match + evaluate {feat} {combo}"] = time.perf_counter() - t
            rows.append((feat, combo, ev.report))
            name = f"pr_{feat}_{'_'.join(map(str, combo))}"
            pictures[name] = plots.pr_curves(ev.curves, f"Nordland summer -> winter, {feat}, scales {combo}")
    total = time.perf_counter() - started
    write_results(args, rows, timings, pictures, total)
    return 0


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
             f"in {total / 60:.1f} min on this project's 2-core machine.", "",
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
    lines += ["", "AUC is average precision (Σ (R_k − R_{k−1}) P_k from recall 0).", "", "## Run time", ""]
    lines += [f"- {k}: {v:.0f} s" for k, v in timings.items()]
    lines += ["", "## PR curves", ""]
    lines += [f"![{name}](results/{name}.png)" for name in pictures]
    lines += ["", "## Reading the numbers", "", "EXPLANATION_PLACEHOLDER", ""]
    (out / "results.md").write_text("\n".join(lines))
    (out / "results" / "results.json").write_text(json.dumps(
        [{"features": f, "scales": list(c), "report": r} for f, c, r in rows], indent=1, sort_keys=True))


if __name__ == "__main__":
    raise SystemExit(main())
