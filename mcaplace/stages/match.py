"""`mcaplace match`: a model and a query recording -> the query with the fused match streams added.

Adds, at each query frame's log time:
- /mcaplace/match (mcaplace.PlaceMatch): the recognised place (reference frame, time, position), its
  confidence, and the multi-scale answer with each scale's candidates;
- /mcaplace/match/annotations (foxglove.ImageAnnotations on the query image): a coloured border (an answer,
  or no coherent match) and the answer as text;
- /mcaplace/match/location (foxglove.LocationFix) where the reference has GPS, or /mcaplace/match/pose
  (foxglove.PoseInFrame, in the reference's pose frame) where it has odometry: where mcaplace thinks the
  query is, for the Map or 3D panel beside the query's own track;
- /mcaplace/match/place_line (foxglove.GeoJSON, where both traverses have GPS): a line from the query's
  own fix to the recognised place, for the Map panel (an error shows as a long line);
- /mcaplace/match/image (foxglove.CompressedImage, with --reference): the query beside the recognised
  reference frame;
- /mcaplace/scores (mcaplace.ScaleScores per finest query segment) and /mcaplace/log (foxglove.Log);
and the attachment scores.npz, which `evaluate` reads.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from mcaplace._version import __version__
from mcaplace.errors import McaplaceError
from mcaplace.io import RecordingWriter, atomic_output, check_output, open_recording, public
from mcaplace.outputs.channels import MATCH_IMAGE_TOPIC, MATCH_TOPICS, MatchChannels
from mcaplace.outputs.modelfile import read_model
from mcaplace.options import MatchOptions
from mcaplace.progress import progress
from mcaplace.recognition.matching import match_traverse
from mcaplace.recognition.online import unsupported
from mcaplace.recognition.model import PlaceModel
from mcaplace.recognition.segmentation import SegmentationError, segment_of_frames
from mcaplace.outputs.reference_frames import ReferenceFrames
from mcaplace.traverse import descriptor_chunks, given_descriptors, open_traverse
from mcaplace.stages.stream import MatchStream

logger = logging.getLogger(__name__)


def _given_descriptors(model: PlaceModel, traverse, opts: MatchOptions, model_path: Path, query: Path) -> np.ndarray:
    """The query's descriptors made elsewhere, refused unless they are of the model's kind."""
    given = model.conf.given
    if given is None:
        raise McaplaceError(model_path, f"computes its own {model.conf.name} descriptors: --descriptors and "
                                        "--descriptor-topic do not apply")
    if not opts.given_descriptors:
        raise McaplaceError(model_path, f"was trained on {given.name} descriptors made elsewhere ({given.dim}-D): "
                                        "give the query's with --descriptors or --descriptor-topic")
    descriptors, name = given_descriptors(traverse, opts, query)
    if name != given.name or descriptors.shape[1] != given.dim:
        raise McaplaceError(opts.descriptors_for(query) or query,
                            f"{name!r} descriptors of dimension {descriptors.shape[1]} do not match the model's "
                            f"{given.name!r} of dimension {given.dim}")
    return descriptors


def _first_image_size(rec, topic: str) -> tuple[int, int]:
    for frame in rec.iter_frames(topic):
        return frame.image.shape[:2]
    return (48, 64)


def main(model_path: str | os.PathLike, query: str | os.PathLike, output: str | os.PathLike,
         opts: MatchOptions | None = None, source: str | os.PathLike | None = None) -> dict:
    """Match the query recording against the model into `output`; `source` is what the matches record as
    the query where it is not the recording read (`run`: the user's folder, converted on the way)."""
    opts = opts or MatchOptions()
    model_path, query, output = Path(model_path), Path(query), Path(output)
    inputs = (model_path, query, opts.reference, opts.descriptors_for(query))
    check_output(output, opts.overwrite, inputs)
    model = read_model(model_path)
    traverse = open_traverse(query, opts.topic, opts.time, opts.gps_topic, opts.odometry_topic)
    if model.conf.given is not None or opts.given_descriptors:
        chunks = _given_descriptors(model, traverse, opts, model_path, query)
    else:
        # Descriptors stream chunk by chunk (from the cache or computed): bounded memory on long queries.
        chunks = descriptor_chunks(traverse, model.conf, cache=opts.cache, cache_dir=opts.cache_dir)
    if opts.online and unsupported(model):
        raise McaplaceError(model_path, f"{unsupported(model)}: --online does not apply")
    try:
        result = match_traverse(model, chunks, traverse.times, traverse.distances, online=opts.online,
                                motion=opts.motion)
    except SegmentationError as exc:
        raise McaplaceError(query, f"cannot segment the query as the model's reference: {exc}") from None
    refs = None
    if opts.reference is not None:
        refs = ReferenceFrames.of_model(Path(opts.reference), model, set(result.place_frame[result.place_frame >= 0].tolist()))
    else:
        logger.info("no --reference given: %s is not written", MATCH_IMAGE_TOPIC)
    stream = MatchStream(model, public(model_path), traverse, refs, scores=bool(result.P))
    answered = int(result.coherent.sum())
    summary = stream.summary(public(Path(source) if source is not None else query), len(traverse.times), answered,
                             finest_segments=len(result.query_bounds[-1]) - 1, unanswered=stream.none,
                             **({"motion": result.motion, "online": result.online} if result.motion else {}))
    query_segments = [segment_of_frames(qb, len(traverse.times)) for qb in result.query_bounds]
    with atomic_output(output, opts.overwrite, inputs=inputs) as tmp, open_recording(query) as rec, \
            open_recording(query) as images, RecordingWriter(tmp) as out:
        stream.register(out, _first_image_size(rec, traverse.image_topic))
        fine_q = result.query_bounds[-1]
        t0 = int(traverse.times[0])
        # The query's frames are decoded again (from a second reader) for the match image rather than kept
        # from the feature pass: memory stays bounded on long recordings.
        frames = images.iter_frames(traverse.image_topic) if refs is not None else None

        def streams():
            """The match streams in log-time order, to be interleaved with the query's own messages."""
            yield from stream.route(t0)
            # The summary where a viewer opens, not at the last instant.
            yield stream.log(t0, f"mcaplace {__version__} match: model {model_path.name} (scales {model.scales}, "
                                 f"{model.conf.name}), query {query.name}, {len(traverse.times)} frames")
            yield stream.log(t0, f"{answered} of {len(traverse.times)} query frames have a place; "
                                 f"{summary['no_coherent_match']} {stream.none}")
            for i, t in enumerate(progress(traverse.times.tolist(), desc=f"match {query.name}")):
                q = int(result.frame_segment[i])
                if result.P and i == fine_q[q]:  # a segment's distributions at its first frame
                    h = result.hypotheses[q]
                    yield MatchChannels.scores(t, {"query_segment": q, "scales": [
                        {"segments": a.n_segments, "query_segment": ps["query_segment"],
                         "distribution": [round(float(v), 9) for v in P[:, ps["query_segment"]]]}
                        for a, ps, P in zip(model.arrays, h.per_scale, result.P)]})
                yield from stream.frame(i, t, result.frame(i, query_segments),
                                        next(frames).image if frames is not None else None)

        # One file in log-time order: the query's messages with the match streams between them (a frame's
        # match after the frame), so that readers need not seek back and strict checkers have nothing to say.
        # A matches file given as the query (run keeps no other copy of a converted query) brings its own
        # match streams: this run's replace them, as live's do.
        out.copy_channels(rec, exclude=MATCH_TOPICS, merge=streams())
        stream.finish(out, traverse, result, summary, rec)
    how = f", place filter by {result.motion}, {'online' if result.online else 'smoothed'}" if result.motion else ""
    logger.info("%s: %d of %d query frames have a place (%s recogniser%s)", public(output), answered,
                len(traverse.times), summary["config"], how)
    if model.tracks:
        from mcaplace.recognition.tracker import describe as engine_parts
        logger.info("%s: %s", public(output), engine_parts(model))
    return summary
