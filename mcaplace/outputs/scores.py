"""The attachment scores.npz of a matches file: what `match` stores for `evaluate` (every scale's
distributions and bounds, the answers, each frame's place, times, positions, features), made from a
model (mcaplace.recognition.model.PlaceModel), a traverse (mcaplace.traverse.Traverse) and a
match result (mcaplace.recognition.matching.MatchResult), and read back without unpickling."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcaplace._version import __version__
from mcaplace.errors import McaplaceError
from mcaplace.evaluate.scores import Scores
from mcaplace.io import source_frames
from mcaplace.io.arrays import npz_bytes, read_npz
from mcaplace.io.names import MATCH_META
from mcaplace.io.reader import open_recording

SCORES_ATTACHMENT = "scores.npz"


def score_arrays(model, traverse, result) -> dict[str, np.ndarray]:
    """What evaluation reads back (the attachment scores.npz): every scale's distributions and bounds,
    the multi-scale answers and ranked hypotheses, each frame's place and confidence, frame times,
    distances, positions and features."""
    arrays = {}
    for s, (qb, P, F) in enumerate(zip(result.query_bounds, result.P, result.F)):
        arrays[f"scale{s}_query_bounds"], arrays[f"scale{s}_P"], arrays[f"scale{s}_F"] = qb, P, F
        arrays[f"scale{s}_reference_bounds"] = model.arrays[s].bounds
    if result.hypotheses:  # multi-scale verification (the paper)
        arrays["multi_answer"] = np.array([-1 if h.answer is None else h.answer for h in result.hypotheses], np.int64)
        arrays["multi_score"] = np.array([h.score for h in result.hypotheses])
        # Supported hypotheses ranked by summed score, padded with -1: the multi-scale rank sweep reads them.
        depth = max([len(h.supported) for h in result.hypotheses] + [1])
        ranked = np.full((len(result.hypotheses), depth), -1, np.int64)
        ranked_score = np.zeros((len(result.hypotheses), depth))
        for q, h in enumerate(result.hypotheses):
            for j, (r, v) in enumerate(h.supported):
                ranked[q, j], ranked_score[q, j] = r, v
        arrays["multi_ranked"], arrays["multi_ranked_score"] = ranked, ranked_score
    else:  # the recogniser answers every frame: its segments are the query cut by the reference's size
        for s, qb in enumerate(result.query_bounds):
            arrays[f"scale{s}_query_bounds"], arrays[f"scale{s}_reference_bounds"] = qb, model.arrays[s].bounds
    arrays["place_frame"], arrays["place_confidence"] = result.place_frame, result.confidence
    arrays["place_candidates"] = result.candidates
    arrays["recogniser"] = np.array([model.training.config])
    recogniser = model.recogniser
    arrays["decision"] = np.array([recogniser.decide])  # filter, sequence or verify
    arrays["sequence_length"] = np.array([recogniser.sequence.length if recogniser.decide != "verify" else 0])
    arrays["query_times"] = traverse.times
    # Each frame's index in its source (frames skipped as unreadable counted): what index truth pairs.
    arrays["query_source_index"] = (np.arange(len(traverse.times)) if traverse.source_index is None
                                    else np.asarray(traverse.source_index, np.int64))
    arrays["reference_source_index"] = source_frames.decode(model.reference.source_frames,
                                                            len(model.reference_times))
    # Frame features of both traverses, so that evaluation can run the baselines on the same features.
    arrays["query_features"] = result.features
    arrays["reference_features"] = model.reference_features
    if traverse.positions is not None and model.reference_positions is not None \
            and traverse.position_kind == model.reference.position_kind:
        arrays["query_positions"], arrays["reference_positions"] = traverse.positions, model.reference_positions
    if traverse.distances is not None:
        arrays["query_distances"] = traverse.distances
    arrays["reference_times"] = model.reference_times
    if model.reference_distances is not None:
        arrays["reference_distances"] = model.reference_distances
    return arrays


def match_metadata(model, traverse, summary: dict) -> dict[str, str]:
    """The matches file's metadata (MATCH_META): the run's summary, and what the model and query were."""
    return {**{k: str(v) for k, v in summary.items() if v is not None},
            "features": model.conf.name, "segment_by": model.training.segment_by,
            "reference_name": model.reference.name, "reference_hash": model.reference.content_hash,
            "reference_image_topic": model.reference.image_topic or "",
            "query_hash": traverse.content_hash, "tool_version": __version__,
            "position_kind": traverse.position_kind or "",
            **{f"query_{k}": v for k, v in (traverse.sources or {}).items()}}


def attach_scores(out, arrays: dict[str, np.ndarray]) -> None:
    """Store the arrays in a matches file being written (a RecordingWriter)."""
    out.attach(SCORES_ATTACHMENT, "application/x-npz", npz_bytes(arrays))


def scores_of(rec) -> dict[str, np.ndarray] | None:
    """The arrays of an open recording's scores.npz, or None where it has none."""
    data = next((a.data for a in rec.attachments() if a.name == SCORES_ATTACHMENT), None)
    if data is None:
        return None
    try:
        return read_npz(data, max_bytes=8 << 30)
    except ValueError as exc:
        raise McaplaceError(rec.path, str(exc)) from None


def load_scores(path: Path) -> tuple[Scores, dict[str, str]]:
    """A matches file's scores, typed, and its match metadata; anything else is an error naming the file."""
    with open_recording(path) as rec:
        meta = rec.metadata().get(MATCH_META)
        z = scores_of(rec) if meta is not None else None
    if z is None:
        raise McaplaceError(path, "not an mcaplace matches file (no scores.npz attachment); run `mcaplace match`")
    try:
        return Scores.from_arrays(z), meta
    except ValueError as exc:  # Scores.from_arrays checks every array it reads (evaluate.scores.check_arrays)
        raise McaplaceError(path, f"{exc} (a damaged matches file?)") from None
