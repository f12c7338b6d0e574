"""`mcaplace match`: a model and a query recording -> the query with the fused match streams added.

Adds /mcaplace/match (mcaplace.PlaceMatch per query frame), /mcaplace/match/annotations
(foxglove.ImageAnnotations on the query image), /mcaplace/match/image (foxglove.CompressedImage: the query
beside the matched reference segment; needs --reference), /mcaplace/scores (mcaplace.ScaleScores per
finest query segment, and the attachment scores.npz of every scale's distributions) and /mcaplace/log.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np

from mcaplace import __version__
from mcaplace.errors import McaplaceError
from mcaplace.io import RecordingWriter, atomic_output, check_output, open_recording, public
from mcaplace.io import foxglove as fg
from mcaplace.io.arrays import npz_bytes
from mcaplace.io.digest import content_hash
from mcaplace.io.images import encode_image
from mcaplace.io.modelfile import read_model
from mcaplace.io.schemas import CompressedImage, ImageAnnotations, Log
from mcaplace.matching import MatchResult, match_traverse
from mcaplace.model import PlaceModel
from mcaplace.options import MatchOptions
from mcaplace.progress import progress
from mcaplace.segmentation import SegmentationError
from mcaplace.stages.features import descriptor_chunks, open_traverse

logger = logging.getLogger("mcaplace")

MATCH_TOPIC = "/mcaplace/match"
IMAGE_TOPIC = "/mcaplace/match/image"
ANNOTATIONS_TOPIC = "/mcaplace/match/annotations"
SCORES_TOPIC = "/mcaplace/scores"
LOG_TOPIC = "/mcaplace/log"
PANEL_HEIGHT = 192  # the side-by-side image is scaled up so that small frames are visible


def match_messages(model: PlaceModel, result: MatchResult) -> list[dict]:
    """The mcaplace.PlaceMatch message of every finest query segment (shared by its frames)."""
    fine = model.arrays[-1]
    out = []
    for h in result.hypotheses:
        span = None
        if h.answer is not None:
            first, last = int(fine.bounds[h.answer]), int(fine.bounds[h.answer + 1]) - 1
            span = {"first_frame": first, "last_frame": last, "start_time_ns": int(model.reference_times[first]),
                    "end_time_ns": int(model.reference_times[last])}
        scales = [{"segments": a.n_segments, "query_segment": ps["query_segment"], "k": ps["k"],
                   "best": ps["candidates"][0][0],
                   "candidates": [{"segment": c, "score": round(v, 9)} for c, v in ps["candidates"]]}
                  for a, ps in zip(model.arrays, h.per_scale)]
        out.append({"query_segment": h.query_segment, "answer": h.answer, "coherent": h.coherent,
                    "score": round(h.score, 9), "scales_in_agreement": h.agreement, "answer_span": span,
                    "scales": scales})
    return out


def _panel(image: np.ndarray, label: str, colour: tuple[int, int, int]) -> np.ndarray:
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    scale = PANEL_HEIGHT / image.shape[0]
    image = cv2.resize(image, (max(1, int(round(image.shape[1] * scale))), PANEL_HEIGHT), interpolation=cv2.INTER_NEAREST)
    cv2.rectangle(image, (0, 0), (image.shape[1], 22), (0, 0, 0), -1)
    cv2.putText(image, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return image


def side_by_side(query: np.ndarray, reference: np.ndarray | None, q_label: str, r_label: str) -> np.ndarray:
    left = _panel(query, q_label, (255, 255, 255))
    if reference is None:
        right = np.zeros_like(left)
        cv2.putText(right, "no coherent match", (8, PANEL_HEIGHT // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (60, 60, 255), 2, cv2.LINE_AA)
    else:
        right = _panel(reference, r_label, (120, 255, 120))
        right = cv2.resize(right, (left.shape[1], PANEL_HEIGHT), interpolation=cv2.INTER_NEAREST)
    return np.hstack([left, np.full((PANEL_HEIGHT, 4, 3), 255, np.uint8), right])


def reference_frames(path: Path, model: PlaceModel) -> dict[int, np.ndarray]:
    """The middle frame of every finest reference segment (what the match image shows)."""
    if content_hash(path) != model.reference["content_hash"]:
        raise McaplaceError(path, "is not the recording this model was trained on (content hash differs)")
    b = model.arrays[-1].bounds
    wanted = {int((b[i] + b[i + 1] - 1) // 2): i for i in range(len(b) - 1)}
    frames = {}
    with open_recording(path) as rec:
        for frame in rec.iter_frames(model.reference.get("image_topic")):
            if frame.index in wanted:
                frames[wanted[frame.index]] = frame.image
    return frames


def score_arrays(model: PlaceModel, traverse, result: MatchResult) -> dict[str, np.ndarray]:
    """What evaluation reads back (the attachment scores.npz): every scale's distributions and bounds,
    the multi-scale answers and ranked hypotheses, frame times, distances, positions and features."""
    arrays = {}
    for s, (qb, P, F) in enumerate(zip(result.query_bounds, result.P, result.F)):
        arrays[f"scale{s}_query_bounds"], arrays[f"scale{s}_P"], arrays[f"scale{s}_F"] = qb, P, F
        arrays[f"scale{s}_reference_bounds"] = model.arrays[s].bounds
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
    arrays["query_times"] = traverse.times
    # Frame features of both traverses, so that evaluation can run the baselines on the same features.
    arrays["query_features"] = result.features
    arrays["reference_features"] = model.reference_features
    if traverse.positions is not None and model.reference_positions is not None \
            and traverse.position_kind == model.reference.get("position_kind"):
        arrays["query_positions"], arrays["reference_positions"] = traverse.positions, model.reference_positions
    if traverse.distances is not None:
        arrays["query_distances"] = traverse.distances
    arrays["reference_times"] = model.reference_times
    if model.reference_distances is not None:
        arrays["reference_distances"] = model.reference_distances
    return arrays


def main(model_path: str | os.PathLike, query: str | os.PathLike, output: str | os.PathLike,
         opts: MatchOptions | None = None) -> dict:
    opts = opts or MatchOptions()
    model_path, query, output = Path(model_path), Path(query), Path(output)
    inputs = (model_path, query, opts.reference)
    check_output(output, opts.overwrite, inputs)
    model = read_model(model_path)
    traverse = open_traverse(query, opts.topic)
    try:
        # Descriptors stream chunk by chunk (from the cache or computed): bounded memory on long queries.
        chunks = descriptor_chunks(traverse, model.conf, cache=opts.cache, cache_dir=opts.cache_dir)
        result = match_traverse(model, chunks, traverse.times, traverse.distances)
    except SegmentationError as exc:
        raise McaplaceError(query, f"cannot segment the query as the model's reference: {exc}") from None
    except ValueError as exc:
        raise McaplaceError(query, f"frames could not all be read ({exc})") from None
    refs = None
    if opts.reference is not None:
        refs = reference_frames(Path(opts.reference), model)
    else:
        logger.info("no --reference given: %s is not written", IMAGE_TOPIC)
    messages = match_messages(model, result)
    n_coherent = sum(h.coherent for h in result.hypotheses)
    summary = {"query": str(public(query)), "model": str(public(model_path)), "frames": len(traverse.times),
               "finest_segments": len(result.hypotheses), "coherent": n_coherent,
               "no_coherent_match": len(result.hypotheses) - n_coherent, "scales": model.scales}
    with atomic_output(output, opts.overwrite, inputs=inputs) as tmp, open_recording(query) as rec, RecordingWriter(tmp) as out:
        out.copy_channels(rec)
        out.copy_records(rec)
        out.json_channel(MATCH_TOPIC, "mcaplace.PlaceMatch")
        out.protobuf_channel(ANNOTATIONS_TOPIC, ImageAnnotations)
        out.json_channel(SCORES_TOPIC, "mcaplace.ScaleScores")
        out.protobuf_channel(LOG_TOPIC, Log)
        if refs is not None:
            out.protobuf_channel(IMAGE_TOPIC, CompressedImage)
        fine_q = result.query_bounds[-1]
        # The query's frames are decoded again for the match image rather than kept from the feature pass:
        # memory stays bounded on long recordings.
        frames = rec.iter_frames(traverse.image_topic) if refs is not None else None
        for i, t in enumerate(progress(traverse.times.tolist(), desc=f"match {query.name}")):
            q = int(result.frame_segment[i])
            h, msg = result.hypotheses[q], messages[q]
            if i == fine_q[q]:  # a segment's distributions at its first frame
                out.write(SCORES_TOPIC, t, {"query_segment": q, "scales": [
                    {"segments": a.n_segments, "query_segment": ps["query_segment"],
                     "distribution": [round(float(v), 9) for v in P[:, ps["query_segment"]]]}
                    for a, ps, P in zip(model.arrays, h.per_scale, result.P)]})
            out.write(MATCH_TOPIC, t, {"frame_index": i, **msg})
            text = (f"match: reference segment {h.answer} (score {h.score:.3f})" if h.coherent
                    else "no coherent match")
            agree = f"scales in agreement: {h.agreement}/{len(model.scales)}; query segment {q}"
            colour = fg.color(0.2, 0.9, 0.2) if h.coherent else fg.color(0.95, 0.25, 0.25)
            out.write(ANNOTATIONS_TOPIC, t, fg.image_annotations(t, [(2, 10, text), (2, 24, agree)], None, colour,
                                                                  font_size=10))
            if frames is not None:
                frame = next(frames)
                ref_img = refs.get(h.answer) if h.coherent else None
                fb = model.arrays[-1].bounds
                r_label = (f"reference segment {h.answer} (frames {fb[h.answer]}-{fb[h.answer + 1] - 1})"
                           if h.coherent else "")
                img = side_by_side(frame.image, ref_img, f"query frame {i} (segment {q})", r_label)
                out.write(IMAGE_TOPIC, t, fg.compressed_image(t, encode_image(img, "jpeg", 85), "jpeg", "match"))
        t_end = int(traverse.times[-1])
        out.write(LOG_TOPIC, int(traverse.times[0]), fg.log(int(traverse.times[0]),
                  f"mcaplace {__version__} match: model {model_path.name} (scales {model.scales}, {model.conf['name']}), "
                  f"query {query.name}, {len(traverse.times)} frames"))
        out.write(LOG_TOPIC, t_end, fg.log(t_end, f"{n_coherent} of {len(result.hypotheses)} finest query segments "
                                                  f"matched coherently; {summary['no_coherent_match']} no coherent match"))
        arrays = score_arrays(model, traverse, result)
        out.attach("scores.npz", "application/x-npz", npz_bytes(arrays))
        out.add_metadata("mcaplace.match", {**{k: str(v) for k, v in summary.items()},
                                            "features": model.conf["name"], "segment_by": model.params["segment_by"],
                                            "reference_name": model.reference["name"],
                                            "reference_hash": model.reference["content_hash"],
                                            "query_hash": traverse.content_hash, "tool_version": __version__,
                                            "position_kind": traverse.position_kind or ""})
    logger.info("%s: %d of %d finest query segments matched coherently", public(output), n_coherent, len(result.hypotheses))
    return summary
