"""Evaluation of a matches file's arrays (the attachment scores.npz, as a dict): ground truth at frame or
segment level, every method's figures and curves, and the per-frame outcome. numpy in, plain values out;
the `evaluate` stage reads the file and writes the report.

Method names: `mcaplace` (the default recogniser), `multi` (the paper's multi-scale verification),
`single:<S>` (one scale of S segments alone), `nn` (nearest neighbour on the same features), `seqslam`
(sequence matching on the same features, with the same sequence search). The matches' own method is
named by its decision rule.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mcaplace._version import __version__
from mcaplace.errors import McaplaceError
from mcaplace.evaluate import baselines, frames, ground_truth
from mcaplace.evaluate.metrics import Curve, figures
from mcaplace.evaluate.scores import Scores
from mcaplace.options import EvaluateOptions
from mcaplace.recognition.matching import frames_in_segments
from mcaplace.recognition.segmentation import segment_of_frames
from mcaplace.recognition.verification import single_scale, top_k
from mcaplace.tracks import MAX_FRAME_INDEX, csv_rows, haversine

logger = logging.getLogger(__name__)
OUTCOMES = ("tp", "fp", "no_match", "no_truth")  # correct, wrong place, no answer, no ground truth


TRUTH_COLUMNS = {"query": ("query", "query_index", "query_frame"),
                 "reference": ("reference", "reference_index", "reference_frame")}


def read_truth_table(path: Path) -> dict[int, list[int]]:
    """A ground-truth CSV: a header naming the columns `query` and `reference` (frame indices, 0-based),
    one row per pair; a query with several true places has several rows. Other columns are ignored."""
    mapping: dict[int, list[int]] = {}
    rows = csv_rows(Path(path), "a header with the columns query,reference is required")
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
        if max(q, r) >= MAX_FRAME_INDEX:
            raise McaplaceError(path, f"line {line}: a frame index beyond 2^62, got {row!r}")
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


def _source_indices(z: Scores) -> tuple[np.ndarray, np.ndarray] | None:
    """Each frame's index in its source, for both traverses; None where they are 0..n-1 (nothing skipped)."""
    n_q, n_ref = len(z.query_times), len(z.reference_times)
    q, r = z.query_source_index, z.reference_source_index
    if np.array_equal(q, np.arange(n_q)) and np.array_equal(r, np.arange(n_ref)):
        return None
    return q, r


def _in_positions(mapping: dict[int, list[int]], q_src: np.ndarray, r_src: np.ndarray) -> dict[int, list[int]]:
    """A truth table over source frames (query source frame -> reference source frames) as one over the
    traverses' own frames; a reference source frame that was skipped counts as its nearest kept one."""
    out = {}
    for qp, qs in enumerate(q_src.tolist()):
        refs = mapping.get(qs)
        if not refs:
            continue
        want = np.asarray(refs, np.int64)
        pos = np.clip(np.searchsorted(r_src, want), 1, max(len(r_src) - 1, 1))
        nearer = np.where(np.abs(r_src[pos - 1] - want) <= np.abs(r_src[np.minimum(pos, len(r_src) - 1)] - want),
                          pos - 1, np.minimum(pos, len(r_src) - 1))
        out[qp] = sorted(set(nearer.tolist()))
    return out


def truth_matrix(opts: EvaluateOptions, z: Scores, qb: np.ndarray, rb: np.ndarray, n_ref: int, source: Path,
                 table: dict[int, list[int]] | None = None) -> np.ndarray:
    gt = opts.ground_truth
    if gt == "index" and table is None:
        return ground_truth.by_index(qb, rb, n_ref, opts.tolerance, opts.segment_tolerance)
    if gt == "position":
        if z.position_kind is None:
            raise McaplaceError(source, "position ground truth needs GPS or poses in both the reference and the query")
        return ground_truth.by_position(z.query_positions, z.reference_positions, z.position_kind, qb, rb,
                                        opts.metres, opts.segment_tolerance)
    return ground_truth.by_table(table, qb, rb, n_ref, opts.tolerance, opts.segment_tolerance)


@dataclass
class Evaluation:
    report: dict                                   # what metrics.json holds
    curves: dict[str, dict[str, Curve]]            # sweep -> method -> Curve
    table: dict[str, object]                       # per_query.parquet's columns
    along_route: dict[str, tuple]                  # picture panel -> (answers, correct, no-answer, truth line)
    unit: str                                      # "frame" or "segment": what a query is
    main: str                                      # the method whose outcome report.mcap shows
    outcome: list[str]                             # per query frame: tp / fp / no_match / no_truth
    place: np.ndarray                              # per query frame: the main method's place (-1: none)
    answer: np.ndarray                             # per query frame: its finest reference segment (-1: none)
    truth: list[np.ndarray]                        # per query frame: true finest reference segments
    error: np.ndarray                              # per query frame: error in frames or segments (NaN: none)
    scales: list[int]


def _places(z: Scores) -> tuple[np.ndarray, np.ndarray]:
    """The matched places and confidences (files of mcaplace 0.2 hold only the segment answers)."""
    if z.place_candidates is not None:
        return z.place_candidates, z.place_confidence
    qb, rb = z.fine.query_bounds, z.fine.reference_bounds
    seg = segment_of_frames(qb, int(qb[-1]))
    place = frames_in_segments(z.multi_answer[seg], seg, qb, rb)
    return place[:, None], z.multi_score[seg]


def _main_method(z: Scores) -> str:
    """The method name the figures give the matches' own answers: the rule decides, not the configuration's name."""
    return "multi" if z.decision == "verify" else "mcaplace"


def _frame_methods(z: Scores, opts: EvaluateOptions, length: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every method's ranked answers per query frame (n, k) and confidence (n,)."""
    out = {_main_method(z): _places(z)}
    n = len(z.query_times)
    for sc in z.scales:
        if sc.P is None:
            continue
        P, qb, rb = sc.P, sc.query_bounds, sc.reference_bounds
        seg = segment_of_frames(qb, n)
        ranked = np.stack([top_k(P[:, j], min(10, P.shape[0])) for j in range(P.shape[1])])  # (S_q, k)
        cand = np.stack([frames_in_segments(ranked[seg, r], seg, qb, rb) for r in range(ranked.shape[1])], axis=1)
        out[f"single:{sc.segments}"] = cand, P[ranked[seg, 0], seg]
    if opts.baselines:
        out["nn"] = baselines.nearest_neighbour(z.reference_features, z.query_features)
        out["seqslam"] = baselines.seqslam(z.reference_features, z.query_features, length=length)
    return out


def frame_truth(opts: EvaluateOptions, z: Scores, table, source: Path) -> frames.FrameTruth:
    n_q, n_ref = len(z.query_times), len(z.reference_times)
    if opts.ground_truth == "index" and table is None:
        return frames.truth_by_index(n_q, n_ref, opts.tolerance)
    if opts.ground_truth == "position":
        if z.position_kind is None:
            raise McaplaceError(source, "position ground truth needs GPS or poses in both the reference and the query")
        return frames.truth_by_position(z.query_positions, z.reference_positions, z.position_kind, opts.metres)
    return frames.truth_by_table(table, n_q, n_ref, opts.tolerance)


def _sequence_length(opts: EvaluateOptions, z: Scores) -> int:
    if opts.baseline_length is not None:
        return opts.baseline_length
    return z.sequence_length if z.sequence_length > 0 else 20


def evaluate_arrays(z: Scores | dict[str, np.ndarray], opts: EvaluateOptions, source: Path,
                    meta: dict | None = None) -> Evaluation:
    """Every method's figures from what `match` writes (scores.npz: its arrays, or Scores), at `opts.level`."""
    meta = meta or {}
    z = z if isinstance(z, Scores) else Scores.from_arrays(z)
    n_query, n_ref = len(z.query_times), len(z.reference_times)
    table = truth_table(opts, n_query, n_ref)
    sources = _source_indices(z)
    if sources is not None and opts.ground_truth != "position":
        # Frames were skipped (unreadable, or --every): index and CSV truth speak of the sources' frames.
        q_src, r_src = sources
        table = _in_positions({int(f): [int(f)] for f in q_src} if table is None else table, q_src, r_src)
    length = _sequence_length(opts, z)
    if opts.baselines and length > n_query:
        logger.warning("--baseline-length %d is longer than the query (%d frames): the SeqSLAM-style baseline's "
                       "sequences are cut to the query", length, n_query)
    ev = (_frame_level if opts.level == "frame" else _segment_level)(z, opts, source, table, length)
    scales = ev.scales
    rb_f = z.fine.reference_bounds
    metres = None
    if z.reference_distances is not None:
        d = z.reference_distances
        metres = float(np.mean(d[rb_f[1:] - 1] - d[rb_f[:-1]]))
    gt = ev.report["ground_truth"]
    gt.update(source=opts.ground_truth, tolerance_frames=opts.tolerance, level=opts.level, scales=scales,
              finest_segment_frames=float(np.diff(rb_f).mean()), finest_segment_metres=metres,
              baseline_sequence_length=length if opts.baselines else None)
    if opts.ground_truth == "position":
        gt["tolerance_metres"] = opts.metres
    ev.report.update(matches=str(source), features=meta.get("features"), segment_by=meta.get("segment_by"),
                     recogniser=z.recogniser, decision=z.decision, tool_version=__version__)
    if gt["queries_with_truth"] < 0.5 * gt["queries"]:
        logger.warning("%s: the ground truth (%s) covers %d of %d query %ss; the figures describe only those",
                       source, opts.ground_truth, gt["queries_with_truth"], gt["queries"], ev.unit)
    return ev


def true_frames(ev: Evaluation) -> np.ndarray:
    """Per query frame (frame level), the true reference frame the answer is judged against: the one nearest
    the answer (its error), else the middle of the truth; -1 where the frame has no truth."""
    out = np.full(len(ev.place), -1, np.int64)
    for i, truth in enumerate(ev.table["truth"]):  # the true reference frames (ev.truth: their segments)
        if np.isfinite(ev.error[i]) and ev.place[i] >= 0:
            out[i] = int(ev.place[i] - ev.error[i])
        elif len(truth):
            out[i] = int(truth[len(truth) // 2])
    return out


def place_error_metres(z: Scores, place: np.ndarray, true: np.ndarray) -> np.ndarray | None:
    """How far each answer's place is from the true place, in metres: along the reference's odometry where it
    has one, else between their GPS fixes or poses (NaN where either is missing); None without either."""
    ok = (place >= 0) & (true >= 0)
    p, t = np.where(ok, place, 0), np.where(ok, true, 0)
    if z.reference_distances is not None:
        d = np.abs(z.reference_distances[p] - z.reference_distances[t])
    elif z.reference_positions is not None and z.position_kind == "gps":
        r = z.reference_positions
        d = haversine(r[p, 0], r[p, 1], r[t, 0], r[t, 1])
    elif z.reference_positions is not None:
        d = np.linalg.norm(z.reference_positions[p] - z.reference_positions[t], axis=1)
    else:
        return None
    return np.where(ok, d, np.nan)


def true_places(z: Scores, ev: Evaluation) -> np.ndarray | None:
    """Per query frame (frame level, GPS traverses), where its true place is and how far round it a right
    answer may be: rows of latitude, longitude and metres (NaN where the frame has no truth). By position,
    the query's own fix and the truth's radius; else the middle true reference frame's fix and the farthest
    true frame from it. None without GPS."""
    if z.position_kind != "gps" or z.query_positions is None or z.reference_positions is None or ev.unit != "frame":
        return None
    truths = [np.asarray(t, np.int64) for t in ev.table["truth"]]
    sizes = np.array([len(t) for t in truths], np.int64)
    has = sizes > 0
    out = np.full((len(truths), 3), np.nan)
    metres = ev.report["ground_truth"].get("tolerance_metres")
    if metres is not None:
        out[has] = np.column_stack([np.asarray(z.query_positions, np.float64)[:len(truths), :2][has],
                                    np.full(int(has.sum()), float(metres))])
        return out
    if not has.any():
        return out
    # Every frame's true frames in one array, each beside its frame's middle one: one distance computation.
    flat = np.concatenate([t for t in truths if len(t)])
    middle = np.array([t[len(t) // 2] for t in truths if len(t)], np.int64)
    d = place_error_metres(z, np.repeat(middle, sizes[has]), flat)  # (not None: the reference has positions)
    starts = np.concatenate([[0], np.cumsum(sizes[has])[:-1]])
    out[has] = np.column_stack([np.asarray(z.reference_positions, np.float64)[middle, :2],
                                np.fmax.reduceat(np.where(np.isfinite(d), d, 0.0), starts)])
    return out


def travelled_metres(z: Scores) -> np.ndarray | None:
    """The query's distance travelled at each frame, from its odometry or its GPS track; None without."""
    if z.query_distances is not None:
        return np.asarray(z.query_distances, np.float64) - float(z.query_distances[0])
    if z.query_positions is not None and z.position_kind == "gps":
        q = np.asarray(z.query_positions, np.float64)
        step = haversine(q[:-1, 0], q[:-1, 1], q[1:, 0], q[1:, 1])
        return np.concatenate([[0.0], np.cumsum(np.where(np.isfinite(step), step, 0.0))])
    return None


def _frame_level(z: Scores, opts: EvaluateOptions, source: Path, table, length: int) -> Evaluation:
    truth = frame_truth(opts, z, table, source)
    methods = _frame_methods(z, opts, length)
    results, curves = {}, {"threshold": {}}
    correct = {}
    for name, (cand, conf) in methods.items():
        results[name], curves["threshold"][name] = frames.frame_figures(cand, conf, truth)
        correct[name] = truth.correct(cand[:, :1])[:, 0]
    scales = z.segments
    singles = [f"single:{S}" for S in scales if f"single:{S}" in results]
    if "multi" in results and singles:
        best = max(results[n]["recall_at_100p"] for n in singles)
        results["multi"]["improvement_over_best_single"] = results["multi"]["recall_at_100p"] - best
    main = "mcaplace" if "mcaplace" in methods else "multi"
    place = methods[main][0][:, 0]
    n = len(place)
    ref_seg = segment_of_frames(z.fine.reference_bounds, len(z.reference_times))
    has = truth.has_truth
    outcome = ["no_truth" if not has[i] else "no_match" if place[i] < 0 else "tp" if correct[main][i] else "fp"
               for i in range(n)]
    true_segs = [np.unique(ref_seg[truth.frames[truth.indptr[i]:truth.indptr[i + 1]]]) for i in range(n)]
    cols = {"frame_index": np.arange(n), "time_ns": z.query_times,
            "truth": [truth.frames[truth.indptr[i]:truth.indptr[i + 1]].tolist() for i in range(n)]}
    for name, (cand, conf) in methods.items():
        c = name.replace(":", "_")
        cols[f"{c}_place"], cols[f"{c}_confidence"], cols[f"{c}_correct"] = cand[:, 0], conf, correct[name]
        cols[f"{c}_error_frames"] = truth.error(cand[:, 0])
    if z.position_kind is not None:
        ok = place >= 0
        err = np.full(n, np.nan)
        err[ok] = ground_truth.point_metres(z.query_positions[ok], z.reference_positions[place[ok]], z.position_kind)
        cols[f"{main}_error_metres"] = err
    truth_line = np.array([np.mean(truth.frames[truth.indptr[i]:truth.indptr[i + 1]]) if has[i] else np.nan
                           for i in range(n)])
    panels = [p for p in (main, "seqslam") if p in methods]
    along = {p: (methods[p][0][:, 0], correct[p], methods[p][0][:, 0] < 0, truth_line) for p in panels}
    report = {"ground_truth": {"queries": n, "queries_with_truth": int(has.sum())}, "methods": results, "level": "frame"}
    return Evaluation(report, curves, cols, along, "frame", main, outcome, place,
                      np.where(place >= 0, ref_seg[np.maximum(place, 0)], -1), true_segs, truth.error(place), scales)


def _segment_level(z: Scores, opts: EvaluateOptions, source: Path, table, length: int) -> Evaluation:
    scales = z.segments
    M = len(scales)
    n_ref = len(z.reference_times)
    qb_f, rb_f = z.fine.query_bounds, z.fine.reference_bounds
    truth = truth_matrix(opts, z, qb_f, rb_f, n_ref, source, table)
    methods: dict[str, list[list[tuple[int, float]]]] = {}
    truths: dict[str, np.ndarray] = {}
    if _main_method(z) == "multi" and z.multi_ranked is not None:
        methods["multi"] = [[(int(r), float(v)) for r, v in zip(row, vals) if r >= 0]
                            for row, vals in zip(z.multi_ranked, z.multi_ranked_score)]
    else:
        cand, conf = _places(z)
        methods["mcaplace"] = baselines.by_vote(cand[:, 0], conf, qb_f, rb_f, n_ref)
    truths[next(iter(methods))] = truth
    for s, sc in enumerate(z.scales):
        if sc.P is not None:
            methods[f"single:{sc.segments}"] = single_scale(sc.P)
            truths[f"single:{sc.segments}"] = truth if s == M - 1 else truth_matrix(
                opts, z, sc.query_bounds, sc.reference_bounds, n_ref, source, table)
    if opts.baselines:
        for name, fn in (("nn", baselines.nearest_neighbour), ("seqslam", baselines.seqslam)):
            cand, conf = (fn(z.reference_features, z.query_features, length=length) if name == "seqslam"
                          else fn(z.reference_features, z.query_features))
            methods[name] = baselines.by_vote(cand[:, 0], conf, qb_f, rb_f, n_ref)
            truths[name] = truth
    results, curves = {}, {"rank": {}, "threshold": {}}
    for name, lists in methods.items():
        for sweep in ("rank", "threshold"):
            fig, curve = figures(lists, truths[name], sweep)
            results[name if sweep == "rank" else f"{name}/threshold"] = {**fig, "level": "segment"}
            curves[sweep][name] = curve
    singles = [f"single:{S}" for S in scales if f"single:{S}" in methods]
    if "multi" in methods and singles:
        for suffix in ("", "/threshold"):
            multi = results[f"multi{suffix}"]
            multi["improvement_over_best_single"] = multi["recall_at_100p"] - max(
                results[f"{n}{suffix}"]["recall_at_100p"] for n in singles)
            multi["improvement_over_finest_single"] = multi["recall_at_100p"] - results[f"{singles[-1]}{suffix}"]["recall_at_100p"]
    main = next(iter(methods))
    answers = np.array([lst[0][0] if lst else -1 for lst in methods[main]], np.int64)
    n = int(qb_f[-1])
    seg = segment_of_frames(qb_f, n)
    has = truth.any(axis=1)
    place = _places(z)[0][:, 0]
    outcome = ["no_truth" if not has[q] else "no_match" if answers[q] < 0 else "tp" if truth[q, answers[q]] else "fp"
               for q in seg]
    true_segs = [np.nonzero(truth[q])[0] for q in seg]
    error = np.array([np.nan if answers[q] < 0 or not len(t) else float(answers[q] - t[np.argmin(np.abs(t - answers[q]))])
                      for q, t in zip(seg, true_segs)])
    t = z.query_times
    cols = {"query_segment": np.arange(len(qb_f) - 1), "first_frame": qb_f[:-1], "last_frame": qb_f[1:] - 1,
            "start_time_ns": t[qb_f[:-1]], "truth": [np.nonzero(r)[0].tolist() for r in truth]}
    for name, lists in methods.items():
        c = name.replace(":", "_")
        if name.startswith("single:") and name != f"single:{scales[-1]}":
            continue  # coarser scales answer at their own segments
        first = np.array([lst[0][0] if lst else -1 for lst in lists], np.int64)
        cols[f"{c}_answer"], cols[f"{c}_score"] = first, [lst[0][1] if lst else 0.0 for lst in lists]
        cols[f"{c}_correct"] = [bool(a >= 0 and truth[q, a]) for q, a in enumerate(first)]
    true_line = np.array([np.nonzero(row)[0].mean() if row.any() else np.nan for row in truth])
    along = {}
    for name in ([f"single:{scales[-1]}"] if f"single:{scales[-1]}" in methods else []) + [main]:
        first = np.array([lst[0][0] if lst else -1 for lst in methods[name]], np.int64)
        ok = np.array([a >= 0 and bool(truth[q, a]) for q, a in enumerate(first)])
        along[name] = (first, ok, first < 0, true_line)
    report = {"ground_truth": {"queries": int(len(truth)), "queries_with_truth": int(has.sum()),
                               "segment_tolerance": opts.segment_tolerance, "finest_segments": int(len(qb_f) - 1)},
              "methods": results, "level": "segment"}
    return Evaluation(report, curves, cols, along, "segment", main, outcome, place, answers[seg], true_segs, error,
                      scales)


def first_wrong(ev: Evaluation) -> int | None:
    """The first query frame (or segment) with a wrong answer: where to look first."""
    return next((i for i, o in enumerate(ev.outcome) if o == "fp"), None)


def headline(ev: Evaluation) -> str:
    """The evaluation in one line, for the top of report.mcap's log."""
    methods = ev.report["methods"]
    ours = methods[ev.main]
    counts = {k: ev.outcome.count(k) for k in OUTCOMES}
    base = methods.get("seqslam")
    baseline = f"; the SeqSLAM-style baseline: R@1 {base['recall_at_1']:.3f}" if base else ""
    wrong = first_wrong(ev)
    first = f"; the first wrong answer at query {ev.unit} {wrong}" if wrong is not None else ""
    return (f"evaluation of {ev.main} ({ev.report['recogniser']} recogniser), {ev.unit} level: R@1 "
            f"{ours['recall_at_1']:.3f}, R@100P {ours['recall_at_100p']:.3f}, AUC {ours['auc']:.3f}{baseline}; "
            f"{counts['tp']} correct, {counts['fp']} wrong, {counts['no_match']} without an answer, "
            f"{counts['no_truth']} without ground truth, of {len(ev.outcome)} query {ev.unit}s{first}")


def ground_truth_line(report: dict) -> str:
    """What the figures were judged against, in one line (printed by `run` and `evaluate`)."""
    gt = report["ground_truth"]
    tolerance = (f"{gt['tolerance_metres']:g} m" if gt.get("tolerance_metres") is not None
                 else f"{gt['tolerance_frames']} frames")
    metres = f", about {gt['finest_segment_metres']:.0f} m" if gt.get("finest_segment_metres") else ""
    return (f"ground truth: {gt['source']}, tolerance {tolerance}, {gt['level']} level ({gt['queries_with_truth']} "
            f"of {gt['queries']} query {gt['level']}s with a true place; finest segments of "
            f"{gt['finest_segment_frames']:.1f} frames{metres}); {report['recogniser']} recogniser")


def format_table(report: dict) -> str:
    rows = [("method", "R@100P", "AUC", "R@1", "R@5", "R@10", "bestF1", "no-match")]
    for name, m in report["methods"].items():
        rows.append((name, *(f"{m[k]:.3f}" for k in ("recall_at_100p", "auc", "recall_at_1", "recall_at_5",
                                                    "recall_at_10", "best_f1", "no_match_fraction"))))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in rows)
