"""The model as an MCAP file: attachments `model.json` + `arrays.npz`, metadata `mcaplace.model`, and on
the reference's timeline a `/mcaplace/segments` channel (mcaplace.Segment) and, for a viewer, the route
(`/mcaplace/basemap/route`, GPS) and up to MODEL_PLACES of its places evenly spread: their images
(`/mcaplace/reference/image`, where the reference recording is at hand) and fixes (`/mcaplace/reference/
location`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mcaplace._version import __version__
from mcaplace.errors import McaplaceError
from mcaplace.io import foxglove as fg
from mcaplace.io.arrays import npy_bytes, npz_bytes, read_npz
from mcaplace.outputs.channels import ROUTE_TOPIC, MatchChannels
from mcaplace.io.names import MODEL_META
from mcaplace.io.reader import open_recording
from mcaplace.io.schemas import CompressedImage, GeoJSON, LocationFix
from mcaplace.io.writer import RecordingWriter, dumps
from mcaplace.recognition.model import ModelFormatError, PlaceModel, expected_arrays

SEGMENTS_TOPIC = "/mcaplace/segments"
PLACE_IMAGE_TOPIC = "/mcaplace/reference/image"
PLACE_LOCATION_TOPIC = "/mcaplace/reference/location"
MODEL_PLACES = 500  # reference places a model file shows (images of a few kB each: a few MB at most)
MAX_DESCRIPTION_BYTES = 16 << 20


def shown_places(n: int) -> np.ndarray:
    """The reference frames a model file shows: at most MODEL_PLACES, evenly spread, first and last included."""
    return np.unique(np.linspace(0, n - 1, min(n, MODEL_PLACES)).round().astype(np.int64)) if n else np.zeros(0, np.int64)


def segment_records(model: PlaceModel) -> list[tuple[int, dict]]:
    times, dist = model.reference_times, model.reference_distances
    records = []
    for s, a in enumerate(model.arrays):
        known = not np.isnan(a.fire_rate).any()
        trivial = a.trivial(model.by_sign) if known else None
        for i in range(a.n_segments):
            first, last = int(a.bounds[i]), int(a.bounds[i + 1]) - 1
            record = {
                "scale": s, "segments": a.n_segments, "segment": i, "first_frame": first, "last_frame": last,
                "start_time_ns": int(times[first]), "end_time_ns": int(times[last]),
                "C": float(a.C[i]), "gamma": float(a.gamma[i]), "cv_accuracy": round(float(a.cv_accuracy[i]), 6),
                "support_vectors": int(a.sv_offsets[i + 1] - a.sv_offsets[i])}
            if dist is not None:  # absent, not null, where there is no distance (mcaplace.Segment version 2)
                record.update(start_distance_m=round(float(dist[first]), 3), end_distance_m=round(float(dist[last]), 3))
            for name in ("separation", "fire_rate"):
                if np.isfinite(getattr(a, name)[i]):
                    record[name] = round(float(getattr(a, name)[i]), 6)
            if trivial is not None:  # by the test this model's recogniser applies (fire_rate or separation)
                record["trivial"] = int(trivial[i])
            records.append((int(times[first]), record))
    records.sort(key=lambda r: (r[0], r[1]["scale"], r[1]["segment"]))
    return records


def write_model(path: str | os.PathLike, model: PlaceModel, images=None) -> None:
    """The model file; `images` (io.traverse.ReferenceFrames of shown_places, or None) adds their pictures."""
    description, arrays = model.to_payload()
    items = [(t, 0, SEGMENTS_TOPIC, record) for t, record in segment_records(model)]
    times, positions = model.reference_times, model.reference_positions
    gps = positions is not None and model.reference.position_kind == "gps"
    for i in shown_places(len(times)).tolist():
        t = int(times[i])
        if images is not None and images.encoded(i) is not None:
            data, fmt = images.encoded(i)
            items.append((t, 1, PLACE_IMAGE_TOPIC, fg.compressed_image(t, data, fmt, f"reference frame {i}")))
        if gps and np.all(np.isfinite(positions[i])):
            items.append((t, 2, PLACE_LOCATION_TOPIC, fg.location_fix(t, float(positions[i, 0]), float(positions[i, 1]),
                                                                    frame_id=f"reference frame {i}")))
    if gps:
        topic, t, route = MatchChannels.route(int(times[0]), positions, model.reference.name)
        items.append((t, -1, topic, route))
    with RecordingWriter(path) as out:
        out.json_channel(SEGMENTS_TOPIC, "mcaplace.Segment")
        topics = {topic for _, _, topic, _ in items}
        if ROUTE_TOPIC in topics:
            out.protobuf_channel(ROUTE_TOPIC, GeoJSON)
        if PLACE_IMAGE_TOPIC in topics:
            out.protobuf_channel(PLACE_IMAGE_TOPIC, CompressedImage)
        if PLACE_LOCATION_TOPIC in topics:
            out.protobuf_channel(PLACE_LOCATION_TOPIC, LocationFix)
        for t, _, topic, message in sorted(items, key=lambda item: item[:2]):  # in log-time order
            out.write(topic, t, message)
        out.attach("model.json", "application/json", dumps(description))
        out.attach("arrays.npz", "application/x-npz", npz_bytes(arrays))
        out.add_metadata(MODEL_META, {
            "format": description["format"], "format_version": description["format_version"],
            "features": model.conf.name, "scales": ",".join(map(str, model.scales)),
            "segment_by": model.training.segment_by, "negatives": model.recogniser.svm.negatives,
            "folds": model.training.folds, "grid": model.recogniser.svm.grid, "seed": model.training.seed,
            "reference_name": model.reference.name, "reference_hash": model.reference.content_hash,
            "reference_frames": model.reference.frames, "tool_version": __version__,
            "solver": model.training.solver, "library_versions": json.dumps(_library_versions(), sort_keys=True),
            "params": json.dumps(model.params, sort_keys=True)})


def _library_versions() -> dict[str, str]:
    from importlib.metadata import version

    return {name: version(name) for name in ("numpy", "scikit-learn", "numba")}


def _no_constant(name: str):
    raise ModelFormatError(f"model description holds {name}, which is not a number JSON allows")


def read_model(path: str | os.PathLike) -> PlaceModel:
    """Load and check a model file; a refusal names the file and the problem."""
    path = Path(path)
    with open_recording(path) as rec:
        attachments = {a.name: a for a in rec.attachments()}
    if "model.json" not in attachments or "arrays.npz" not in attachments:
        raise McaplaceError(path, "not an mcaplace model (no model.json / arrays.npz attachments)")
    try:
        raw = attachments["model.json"].data
        if len(raw) > MAX_DESCRIPTION_BYTES:
            raise ModelFormatError("model description is implausibly large")
        description = json.loads(raw, parse_constant=_no_constant)  # no NaN or Infinity: not JSON
        declared = description.get("arrays") if isinstance(description, dict) else None
        if not isinstance(declared, dict):
            raise ModelFormatError("model description lists no arrays")
        # What a model of its kind and counts may hold, before any array is read: every member's header is
        # then checked against it and against the member's real size, and nothing else is decompressed.
        expected = expected_arrays(description)
        arrays = read_npz(attachments["arrays.npz"].data, max_bytes=sum(npy_bytes(*v) for v in expected.values()),
                          declared={name: {"dtype": t, "shape": s} for name, (t, s) in expected.items()})
        return PlaceModel.from_payload(description, arrays, expected)
    except (ModelFormatError, ValueError, TypeError, KeyError) as exc:
        raise McaplaceError(path, f"refused model: {exc}") from None
    except RecursionError:
        raise McaplaceError(path, "refused model: its description is nested too deeply") from None

