"""`mcaplace evaluate`: a matches file -> a report folder (metrics.json, Parquet tables, PNGs, report.mcap).

Method names in metrics.json: `multi` (multi-scale verification), `single:<S>` (one scale of S segments
alone, at its own segments), `nn` (nearest neighbour on the same features, voted to the finest segments),
`seqslam` (sequence matching, voted likewise). Each appears with the paper's rank sweep under its name
and with the threshold sweep under `<name>/threshold`.
"""

from __future__ import annotations

import csv
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mcaplace import __version__
from mcaplace.errors import McaplaceError
from mcaplace.evaluate import baselines, ground_truth, plots
from mcaplace.evaluate.metrics import figures
from mcaplace.io import RecordingWriter, atomic_output, check_output, open_recording, public
from mcaplace.io import foxglove as fg
from mcaplace.io.arrays import read_npz
from mcaplace.io.schemas import CompressedImage, ImageAnnotations
from mcaplace.options import EvaluateOptions
from mcaplace.segmentation import segment_of_frames
from mcaplace.stages.match import (CORRECT_COLOUR, MATCH_TOPIC, NO_MATCH_COLOUR, NO_TRUTH_COLOUR, WRONG_COLOUR,
                                   outcome_annotations)
from mcaplace.verification import single_scale

logger = logging.getLogger("mcaplace")
EVALUATION_TOPIC = "/mcaplace/evaluation"
EVALUATION_ANNOTATIONS_TOPIC = "/mcaplace/evaluation/annotations"
REPORT_IMAGE_PREFIX = "/mcaplace/report/"


def load_scores(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    with open_recording(path) as rec:
        att = {a.name: a for a in rec.attachments()}
        meta = rec.metadata().get("mcaplace.match")
    if "scores.npz" not in att or meta is None:
        raise McaplaceError(path, "not an mcaplace matches file (no scores.npz attachment); run `mcaplace match`")
    try:
        return read_npz(att["scores.npz"].data, max_bytes=8 << 30), meta
    except ValueError as exc:
        raise McaplaceError(path, str(exc)) from None


TRUTH_COLUMNS = {"query": ("query", "query_index", "query_frame"),
                 "reference": ("reference", "reference_index", "reference_frame")}


def read_truth_table(path: Path) -> dict[int, list[int]]:
    """A ground-truth CSV: a header naming the columns `query` and `reference` (frame indices, 0-based),
    one row per pair; a query with several true places has several rows. Other columns are ignored."""
    mapping: dict[int, list[int]] = {}
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = [(n, r) for n, r in enumerate(csv.reader(f), start=1) if any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise McaplaceError(path, f"cannot read the ground-truth CSV ({exc})") from None
    if not rows:
        raise McaplaceError(path, "empty ground-truth CSV (a header with the columns query,reference is required)")
    header = [c.strip().lower() for c in rows[0][1]]
    cols = {}
    for name, aliases in TRUTH_COLUMNS.items():
        found = [header.index(a) for a in aliases if a in header]
        if not found:
            raise McaplaceError(path, f"line 1: the header needs the columns query and reference (frame indices); "
                                      f"it is {','.join(rows[0][1])}")
        cols[name] = found[0]
    for line, row in rows[1:]:
        try:
            q, r = (int(row[cols[k]].strip()) for k in ("query", "reference"))
        except (ValueError, IndexError):
            raise McaplaceError(path, f"line {line}: query and reference must be frame indices, got {row!r}") from None
        if q < 0 or r < 0:
            raise McaplaceError(path, f"line {line}: frame indices are 0 or more, got {row!r}")
        mapping.setdefault(q, []).append(r)
    if not mapping:
        raise McaplaceError(path, "no ground-truth rows below the header")
    return mapping


def truth_table(opts: EvaluateOptions, n_query: int, n_ref: int) -> dict[int, list[int]] | None:
    """The ground-truth CSV, read once, with a warning for rows outside the two traverses."""
    table = opts.truth_file
    if table is None:
        return None
    if not table.is_file():
        raise McaplaceError(table, "ground truth is neither index, position nor an existing CSV file")
    mapping = read_truth_table(table)
    outside_q = sum(q >= n_query for q in mapping)
    outside_r = sum(r >= n_ref for refs in mapping.values() for r in refs)
    if outside_q or outside_r:
        logger.warning("%s: %d query and %d reference indices lie beyond the traverses (%d query, %d reference "
                       "frames); they are ignored", table, outside_q, outside_r, n_query, n_ref)
    return mapping


def truth_matrix(opts: EvaluateOptions, z: dict, qb: np.ndarray, rb: np.ndarray, n_ref: int, source: Path,
                 table: dict[int, list[int]] | None = None) -> np.ndarray:
    gt = opts.ground_truth
    if gt == "index":
        return ground_truth.by_index(qb, rb, n_ref, opts.tolerance, opts.segment_tolerance)
    if gt == "position":
        if "query_positions" not in z:
            raise McaplaceError(source, "position ground truth needs GPS or poses in both the reference and the query")
        return ground_truth.by_position(z["query_positions"], z["reference_positions"],
                                        "gps" if z["query_positions"].shape[1] == 2 else "pose", qb, rb,
                                        opts.metres, opts.segment_tolerance)
    return ground_truth.by_table(table, qb, rb, n_ref, opts.tolerance, opts.segment_tolerance)


@dataclass
class Evaluation:
    report: dict                                   # what metrics.json holds
    methods: dict[str, list]                       # method -> per query ranked [(segment, score)]
    truths: dict[str, np.ndarray]                  # method -> (S_query, S_ref) truth at its segments
    curves: dict[str, dict]                        # sweep -> method -> Curve
    truth: np.ndarray                              # finest-segment truth
    scales: list[int]
    multi_answer: list[int | None]


def evaluate_arrays(z: dict[str, np.ndarray], opts: EvaluateOptions, source: Path, meta: dict | None = None) -> Evaluation:
    """Every method's figures from the arrays `match` writes (scores.npz)."""
    meta = meta or {}
    M = sum(1 for k in z if k.endswith("_P"))
    n_ref = len(z["reference_times"])
    scales = [int(z[f"scale{s}_P"].shape[0]) for s in range(M)]
    qb_f, rb_f = z[f"scale{M - 1}_query_bounds"], z[f"scale{M - 1}_reference_bounds"]
    n_query = len(z["query_times"])
    table = truth_table(opts, n_query, n_ref)
    truth = truth_matrix(opts, z, qb_f, rb_f, n_ref, source, table)
    covered = int(truth.any(axis=1).sum())
    if covered < 0.5 * len(truth):
        logger.warning("%s: the ground truth (%s) covers %d of %d finest query segments; the figures describe "
                       "only those", public(source), opts.ground_truth, covered, len(truth))
    if opts.baselines and opts.seq_length > n_query:
        logger.warning("--seq-length %d is longer than the query (%d frames): the SeqSLAM-style baseline's "
                       "sequences are cut to the query", opts.seq_length, n_query)

    methods: dict[str, list[list[tuple[int, float]]]] = {}
    truths: dict[str, np.ndarray] = {}
    ranked = [[(int(r), float(v)) for r, v in zip(row, vals) if r >= 0]
              for row, vals in zip(z["multi_ranked"], z["multi_ranked_score"])]
    methods["multi"], truths["multi"] = ranked, truth
    for s, S in enumerate(scales):
        qb, rb = z[f"scale{s}_query_bounds"], z[f"scale{s}_reference_bounds"]
        methods[f"single:{S}"] = single_scale(z[f"scale{s}_P"])
        truths[f"single:{S}"] = truth if s == M - 1 else truth_matrix(opts, z, qb, rb, n_ref, source, table)
    if opts.baselines:
        methods["nn"] = baselines.nearest_neighbour(z["reference_features"], z["query_features"], qb_f, rb_f)
        methods["seqslam"] = baselines.seqslam(z["reference_features"], z["query_features"], qb_f, rb_f,
                                               length=opts.seq_length)
        truths["nn"] = truths["seqslam"] = truth

    results, curves = {}, {"rank": {}, "threshold": {}}
    for name, lists in methods.items():
        for sweep in ("rank", "threshold"):
            fig, curve = figures(lists, truths[name], sweep)
            results[name if sweep == "rank" else f"{name}/threshold"] = fig
            curves[sweep][name] = curve
    singles = [f"single:{S}" for S in scales]
    for sweep in ("rank", "threshold"):
        suffix = "" if sweep == "rank" else "/threshold"
        multi = results[f"multi{suffix}"]
        multi["improvement_over_best_single"] = multi["recall_at_100p"] - max(
            results[f"{n}{suffix}"]["recall_at_100p"] for n in singles)
        multi["improvement_over_finest_single"] = multi["recall_at_100p"] - results[f"{singles[-1]}{suffix}"]["recall_at_100p"]

    metres = None
    if "reference_distances" in z:
        d = z["reference_distances"]
        metres = float(np.mean(d[rb_f[1:] - 1] - d[rb_f[:-1]]))
    gt_info = {"source": opts.ground_truth, "tolerance_frames": opts.tolerance,
               "segment_tolerance": opts.segment_tolerance, "level": "segment", "scales": scales,
               "finest_segments": int(len(qb_f) - 1), "finest_segment_frames": float(np.diff(rb_f).mean()),
               "finest_segment_metres": metres, "queries_with_truth": int(truth.any(axis=1).sum())}
    if opts.ground_truth == "position":
        gt_info["tolerance_metres"] = opts.metres
    report = {"ground_truth": gt_info, "methods": results, "matches": str(public(source)),
              "features": meta.get("features"), "segment_by": meta.get("segment_by"), "tool_version": __version__}
    multi_answer = [None if a < 0 else int(a) for a in z["multi_answer"]]
    return Evaluation(report, methods, truths, curves, truth, scales, multi_answer)


def main(matches: str | os.PathLike, out_dir: str | os.PathLike, opts: EvaluateOptions | None = None) -> dict:
    opts = opts or EvaluateOptions()
    matches, out_dir = Path(matches), Path(out_dir)
    inputs = (matches, opts.truth_file)
    check_output(out_dir, opts.overwrite, inputs, directory=True)
    z, meta = load_scores(matches)
    ev = evaluate_arrays(z, opts, matches, meta)
    M = len(ev.scales)
    qb_f = z[f"scale{M - 1}_query_bounds"]
    finest = f"single:{ev.scales[-1]}"
    pictures = {
        "pr_curves": plots.pr_curves(ev.curves, f"{matches.stem}: {meta.get('features')} features, scales {ev.scales}"),
        "ground_truth": plots.ground_truth_plot(
            {f"{finest} (finest, single scale)": [lst[0][0] for lst in ev.methods[finest]],
             "multi-scale": ev.multi_answer}, ev.truth, "answers along the route (finest segments)"),
    }
    for s, S in enumerate(ev.scales):
        pictures[f"score_matrix_{S}"] = plots.score_matrix(z[f"scale{s}_P"], S)

    with atomic_output(out_dir, opts.overwrite, directory=True, inputs=inputs) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(ev.report, indent=2, sort_keys=True) + "\n")
        _tables(tmp, z, ev, qb_f)
        for name, png in pictures.items():
            (tmp / f"{name}.png").write_bytes(png)
        _report_mcap(tmp / "report.mcap", matches, pictures, qb_f, ev.multi_answer, ev.truth, z.get("place_frame"))
    return ev.report


def _tables(folder: Path, z, ev: Evaluation, qb_f) -> None:
    methods, curves, scales, multi_answer, truth = ev.methods, ev.curves, ev.scales, ev.multi_answer, ev.truth
    nq = len(qb_f) - 1
    t = z["query_times"]
    cols = {"query_segment": np.arange(nq), "first_frame": qb_f[:-1], "last_frame": qb_f[1:] - 1,
            "start_time_ns": t[qb_f[:-1]], "truth": [np.nonzero(r)[0].tolist() for r in truth],
            "multi_answer": pa.array(multi_answer, pa.int64()),
            "multi_score": z["multi_score"],
            "multi_correct": [a is not None and bool(truth[q, a]) for q, a in enumerate(multi_answer)]}
    for name in ("nn", "seqslam", f"single:{scales[-1]}"):  # methods answering at the finest segments
        if name in methods:
            column = name.replace(":", "_")
            cols[f"{column}_answer"] = [lst[0][0] for lst in methods[name]]
            cols[f"{column}_correct"] = [bool(truth[q, lst[0][0]]) for q, lst in enumerate(methods[name])]
    pq.write_table(pa.table(cols), folder / "per_query.parquet")
    rows = {"method": [], "sweep": [], "point": [], "threshold": [], "precision": [], "recall": []}
    for sweep, by_method in curves.items():
        for name, c in by_method.items():
            for i in range(len(c.precision)):
                rows["method"].append(name)
                rows["sweep"].append(sweep)
                rows["point"].append(i)
                rows["threshold"].append(float(c.thresholds[i]))
                rows["precision"].append(float(c.precision[i]))
                rows["recall"].append(float(c.recall[i]))
    pq.write_table(pa.table(rows), folder / "pr_curves.parquet")
    parts = []
    for s, S in enumerate(scales):
        P, F = z[f"scale{s}_P"], z[f"scale{s}_F"]
        i, j = np.meshgrid(np.arange(P.shape[0]), np.arange(P.shape[1]), indexing="ij")
        parts.append(pa.table({"segments": np.full(P.size, S), "reference_segment": i.ravel(),
                               "query_segment": j.ravel(), "P": P.ravel(), "F": F.ravel()}))
    pq.write_table(pa.concat_tables(parts), folder / "scores.parquet")


OUTCOME_COLOURS = {"tp": CORRECT_COLOUR, "fp": WRONG_COLOUR, "no_match": NO_MATCH_COLOUR, "no_truth": NO_TRUTH_COLOUR}
OUTCOME_TEXT = {"tp": "correct", "fp": "wrong place", "no_match": "no coherent match", "no_truth": "no ground truth"}


def _report_mcap(path: Path, matches: Path, pictures: dict[str, bytes], qb_f, multi_answer, truth,
                 place_frame: np.ndarray | None) -> None:
    """The matches file with the pictures and per-frame correctness (mcaplace.Evaluation, and a border on
    the query image: green correct, red wrong, orange no coherent match, grey no truth), for Foxglove."""
    with open_recording(matches) as rec, RecordingWriter(path) as out:
        out.copy_channels(rec)
        out.copy_records(rec)
        times = rec.message_times(MATCH_TOPIC)
        topic = rec.image_topic()
        size = next((f.image.shape[:2] for f in rec.iter_frames(topic)), (48, 64))
        out.json_channel(EVALUATION_TOPIC, "mcaplace.Evaluation")
        out.protobuf_channel(EVALUATION_ANNOTATIONS_TOPIC, ImageAnnotations)
        for name in pictures:
            out.protobuf_channel(REPORT_IMAGE_PREFIX + name, CompressedImage)
        t0 = int(times[0]) if len(times) else 0
        for name, png in pictures.items():
            out.write(REPORT_IMAGE_PREFIX + name, t0, fg.compressed_image(t0, png, "png", name))
        seg = segment_of_frames(qb_f, len(times))
        for i, t in enumerate(times.tolist()):
            q = int(seg[i])
            a, true = multi_answer[q], np.nonzero(truth[q])[0]
            if not len(true):
                outcome = "no_truth"
            elif a is None:
                outcome = "no_match"
            else:
                outcome = "tp" if truth[q, a] else "fp"
            place = int(place_frame[i]) if place_frame is not None else -1
            msg = {"frame_index": i, "query_segment": q, "answer": -1 if a is None else a, "place_frame": place,
                   "truth": true.tolist(), "correct": int(outcome == "tp"), "outcome": outcome}
            if a is not None and len(true):
                msg["error_segments"] = int(a - true[np.argmin(np.abs(true - a))])
            out.write(EVALUATION_TOPIC, t, msg)
            lines = [OUTCOME_TEXT[outcome]] + ([f"error {msg['error_segments']:+d} segments"] if "error_segments" in msg else [])
            out.write(EVALUATION_ANNOTATIONS_TOPIC, t, outcome_annotations(t, size, lines, OUTCOME_COLOURS[outcome],
                                                                           ring=1, first_line=2))


def format_table(report: dict) -> str:
    rows = [("method", "R@100P", "AUC", "R@1", "R@5", "R@10", "bestF1", "no-match")]
    for name, m in report["methods"].items():
        rows.append((name, *(f"{m[k]:.3f}" for k in ("recall_at_100p", "auc", "recall_at_1", "recall_at_5",
                                                    "recall_at_10", "best_f1", "no_match_fraction"))))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in rows)
