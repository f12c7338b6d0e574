"""`mcaplace evaluate`: a matches file -> a report folder (metrics.json, Parquet tables, PNGs, report.mcap).

The evaluation itself (ground truth, levels, methods and their names) is mcaplace.evaluate.evaluation;
this stage reads the matches, writes the report's files, and warns where the recogniser trails its
baseline."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mcaplace._version import __version__
from mcaplace.evaluate import plots
from mcaplace.evaluate.evaluation import (Evaluation, evaluate_arrays, first_wrong, headline, place_error_metres,
                                          travelled_metres, true_frames, true_places)
from mcaplace.io import RecordingWriter, atomic_output, check_output, open_recording, public
from mcaplace.errors import McaplaceError
from mcaplace.outputs.channels import (MATCH_IMAGE_TOPIC, MATCH_TOPIC, NO_COHERENT_MATCH, NOT_ON_ROUTE, OUTCOME_TEXT, POSE_TOPIC,
                                  ROUTE_TOPICS, VERDICTS, ReportChannels, read_match_messages, verdict_of)
from mcaplace.io.digest import content_hash
from mcaplace.io.names import REPORT_META
from mcaplace.io.utf8 import text
from mcaplace.evaluate.scores import Scores, most_confident
from mcaplace.outputs.scores import load_scores
from mcaplace.outputs.reference_frames import ReferenceFrames
from mcaplace.options import EvaluateOptions

logger = logging.getLogger(__name__)
# The query's own channels a report carries (its map or 3D view), besides the route and the recognised pose.
CARRIED_SCHEMAS = ("foxglove.LocationFix", "foxglove.PoseInFrame", "foxglove.FrameTransform")


def main(matches: str | os.PathLike, out_dir: str | os.PathLike, opts: EvaluateOptions | None = None) -> dict:
    opts = opts or EvaluateOptions()
    matches, out_dir = Path(matches), Path(out_dir)
    inputs = (matches, opts.truth_file, opts.reference)
    check_output(out_dir, opts.overwrite, inputs, directory=True)
    z, meta = load_scores(matches)
    with open_recording(matches) as rec:  # checked before any work, as the scores are
        try:
            messages = read_match_messages(rec, most_confident(z.decision))
        except ValueError as exc:
            raise McaplaceError(matches, str(exc)) from None
    ev = evaluate_arrays(z, opts, public(matches), meta)
    truth_frames = true_frames(ev) if ev.unit == "frame" else None
    refs = None
    if opts.reference is not None:  # at segment level, the answer image has no true frame to show
        shown = set(ev.place[ev.place >= 0].tolist()) | (
            set(truth_frames[truth_frames >= 0].tolist()) if truth_frames is not None else set())
        refs = ReferenceFrames(Path(opts.reference), meta.get("reference_hash", ""),
                               meta.get("reference_image_topic") or None, shown, what=f"the reference of {public(matches)}")
    _warn_below_baseline(ev.report, matches)
    pictures, in_panels = _pictures(z, ev, matches, meta) if opts.pictures else ({}, {})
    with atomic_output(out_dir, opts.overwrite, directory=True, inputs=inputs) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(ev.report, indent=2, sort_keys=True) + "\n")
        _tables(tmp, z, ev)
        for name, png in pictures.items():
            (tmp / f"{name}.png").write_bytes(png)
        _report_mcap(tmp / "report.mcap", matches, messages, in_panels, ev, z, opts.self_contained, truth_frames, refs)
    return ev.report


def _pictures(z: Scores, ev: Evaluation, matches: Path, meta: dict) -> tuple[dict, dict]:
    """The report folder's PNGs, and report.mcap's (drawn for its Image panels: the recogniser alone, fonts
    that read there)."""
    title = f"{matches.stem}: {meta.get('features')} features, scales {ev.scales}, {ev.unit} level"
    pictures = {"pr_curves": plots.pr_curves(ev.curves, title),
                "ground_truth": plots.ground_truth_plot(ev.along_route, ev.unit,
                                                        f"answers along the route ({ev.unit}s)")}
    for sc in z.scales:
        if sc.P is not None:
            pictures[f"score_matrix_{sc.segments}"] = plots.score_matrix(sc.P, sc.segments)
    short = f"{meta.get('features')} features, {ev.unit} level"
    in_panels = {**pictures, "pr_curves": plots.pr_curves(ev.curves, f"precision-recall, {short}", panel=True),
                 "ground_truth": plots.ground_truth_plot(ev.along_route, ev.unit, "answers along the route", panel=True)}
    return pictures, in_panels


def _warn_below_baseline(report: dict, matches: Path) -> None:
    """A recogniser whose settings make it worse than its own baseline on the same features says so."""
    methods = report.get("methods", {})
    ours, base = methods.get("mcaplace"), methods.get("seqslam")
    if not ours or not base or ours["recall_at_1"] >= base["recall_at_1"]:
        return
    if report.get("recogniser") == "default":  # advice to use what is in use helps nobody: say what may be
        logger.warning("%s: the recogniser (R@1 %.3f) is below the SeqSLAM-style baseline on the same features "
                       "(R@1 %.3f): check that the query is of this model's route (a query of another route has "
                       "no true place by frame index: --ground-truth position or a CSV says where it is)",
                       public(matches), ours["recall_at_1"], base["recall_at_1"])
        return
    logger.warning("%s: the recogniser (R@1 %.3f) is below the SeqSLAM-style baseline on the same features (R@1 "
                   "%.3f): the settings it was trained with do not suit this data; the default recogniser "
                   "(no --scales, --segment-sizes or --config) is the measured best", public(matches),
                   ours["recall_at_1"], base["recall_at_1"])


def _tables(folder: Path, z: Scores, ev: Evaluation) -> None:
    pq.write_table(pa.table(ev.table), text(str(folder / "per_query.parquet")))
    rows = {"method": [], "sweep": [], "point": [], "threshold": [], "precision": [], "recall": []}
    for sweep, by_method in ev.curves.items():
        for name, c in by_method.items():
            for i in range(len(c.precision)):
                rows["method"].append(name)
                rows["sweep"].append(sweep)
                rows["point"].append(i)
                rows["threshold"].append(float(c.thresholds[i]))
                rows["precision"].append(float(c.precision[i]))
                rows["recall"].append(float(c.recall[i]))
    pq.write_table(pa.table(rows), text(str(folder / "pr_curves.parquet")))
    parts = []
    for sc in z.scales:
        if sc.P is None:
            continue
        P, F = sc.P, sc.F
        i, j = np.meshgrid(np.arange(P.shape[0]), np.arange(P.shape[1]), indexing="ij")
        parts.append(pa.table({"segments": np.full(P.size, sc.segments), "reference_segment": i.ravel(),
                               "query_segment": j.ravel(), "P": P.ravel(), "F": F.ravel()}))
    if parts:
        pq.write_table(pa.concat_tables(parts), text(str(folder / "scores.parquet")))


def _report_mcap(path: Path, matches: Path, messages: dict[int, dict], pictures: dict[str, bytes], ev: Evaluation, z: Scores,
                 self_contained: bool, truth_frames: np.ndarray | None, refs: ReferenceFrames | None) -> None:
    """What evaluation adds to the matches, for Foxglove: the pictures, per-frame correctness
    (mcaplace.Evaluation, and a border on the query image: green correct, red wrong, orange no answer, grey
    no truth) and, with the reference's frames (`refs`), the answer image of each frame; with what its map
    needs from the matches (route, track, poses) it opens alone. It names the matches file and its content
    hash in its metadata; self-contained, it carries every message of the matches too."""
    with open_recording(matches) as rec, open_recording(matches) as images, RecordingWriter(path) as out:
        times = rec.message_times(MATCH_TOPIC)
        # Where to look first (a viewer opens at the start): the first wrong answer, else the first frame.
        wrong = first_wrong(ev)
        out.add_metadata(REPORT_META, {"matches": matches.name, "matches_content_hash": content_hash(matches),
                                       "self_contained": str(self_contained).lower(), "mcaplace_version": __version__,
                                       "first_wrong_time_ns": int(times[wrong]) if wrong is not None and wrong < len(times) else -1})
        topic = rec.image_topic()
        size = next((f.image.shape[:2] for f in rec.iter_frames(topic)), (48, 64))
        match_size = (next((f.image.shape[:2] for f in rec.iter_frames(MATCH_IMAGE_TOPIC)), None)
                      if MATCH_IMAGE_TOPIC in rec.topics() else None)
        query_fixes = z.query_positions if z.position_kind == "gps" else None  # lines on the map: lat/lon
        channels = ReportChannels(out, ev.unit, ev.main, size, match_size, query_fixes is not None, list(pictures),
                                  answer_images=refs is not None)
        t0 = int(times[0]) if len(times) else 0
        unit = "frames" if ev.unit == "frame" else "segments"
        metres = place_error_metres(z, ev.place, truth_frames) if truth_frames is not None else None
        travelled = travelled_metres(z)
        truth = true_places(z, ev) if query_fixes is not None else None
        # Words for no answer: the paper's where its verification decided, else the filters' own.
        none = NO_COHERENT_MATCH if z.decision == "verify" else NOT_ON_ROUTE

        # The query's frames for the answer image, from a second reader, in order: the i-th is the i-th
        # answer's, as `match` paired them.
        frames = images.iter_frames(topic) if refs is not None else iter(())

        def streams():
            yield channels.log(t0, headline(ev))  # the verdict first, where a viewer opens
            for name, png in pictures.items():
                yield channels.picture(t0, name, png)
            for i, t in enumerate(times.tolist()):
                outcome = ev.outcome[i]
                match = messages.get(i, {})
                msg = {"frame_index": i, "query_segment": int(match.get("query_segment", 0)),
                       "answer": int(ev.answer[i]), "place_frame": int(ev.place[i]), "truth": ev.truth[i].tolist(),
                       "correct": int(outcome == "tp"), "outcome": outcome}
                if np.isfinite(ev.error[i]):
                    msg[f"error_{unit}"] = int(ev.error[i])
                confidence = float(match.get("confidence", 0.0))
                verdict = verdict_of(outcome, confidence, z.decision == "verify")
                msg.update(verdict=VERDICTS[verdict], confidence=round(confidence, 6))
                if "not_on_route" in match:
                    msg["not_on_route"] = float(match["not_on_route"])
                if truth_frames is not None:
                    msg["true_frame"] = int(truth_frames[i])
                if metres is not None and np.isfinite(metres[i]):
                    msg["error_m"] = round(float(metres[i]), 2)
                if travelled is not None and np.isfinite(travelled[i]):
                    msg["travelled_m"] = round(float(travelled[i]), 2)
                text = none if outcome == "no_match" else OUTCOME_TEXT[outcome]
                lines = [text] + ([f"error {int(ev.error[i]):+d} {unit}"] if np.isfinite(ev.error[i]) else [])
                yield from channels.frame(t, msg, lines, match, query_fixes[i] if query_fixes is not None else None,
                                          truth[i] if truth is not None else None)
                frame = next(frames, None)
                if frame is not None:
                    place, true = int(ev.place[i]), int(truth_frames[i]) if truth_frames is not None else -1
                    yield channels.answer_image(t, msg, verdict, frame.image, refs.get(place) if place >= 0 else None,
                                                refs.get(true) if true >= 0 else None, none)

        # Self-contained, the matches come too; otherwise what the report's own layout needs besides its own
        # channels (the route and the query's GPS track: small), so that it opens alone with every panel drawn.
        carried = set() if self_contained else {c.topic for c in rec.channels() if c.topic in (*ROUTE_TOPICS, POSE_TOPIC) or (
            c.schema_name in CARRIED_SCHEMAS and not c.topic.startswith("/mcaplace/"))}
        out.copy_channels(rec, exclude=set() if self_contained else set(rec.topics()) - carried, merge=streams())
        if self_contained:
            out.copy_records(rec)


