"""The model format: plain arrays plus JSON, versioned. Loading never executes anything from the file.

A model is the fitted features (PCA basis, scaling), the reference's frame times and distances, and one
SVM array per scale (coarse to fine). `to_payload()` gives (description, arrays); `from_payload()` checks
every array's name, dtype and shape against the description, and their values, before building the model.
The MCAP container (attachments `model.json` and `arrays.npz`) is written and read by mcaplace.outputs.modelfile.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import numpy as np

from mcaplace.featureconf import FeaturesConf
from mcaplace.features import FeatureModel
from mcaplace.features.gist import BLOCKS, ORIENTATIONS
from mcaplace.features.preprocess import INTERPOLATIONS
from mcaplace.features.registry import DESCRIPTORS
from mcaplace.recognisers import ConfError, Recogniser, from_params
from mcaplace.recognition.svm_array import SVMArray

FORMAT = "mcaplace.model"
FORMAT_VERSION = 4
MAX_SIDE = 4096  # a preprocessed frame's side (the paper's is 64 x 48)
# 1: mcaplace 0.1-0.2 (no separation, fire_rate); 2: 0.3-0.4 (support vectors stored, a copy of reference
# features); 3: support vectors are the reference features of their support frames, rebuilt on loading;
# 4: 0.6, a model of the hypothesis filter also holds each SVM's statistics and the candidate index.
READABLE_VERSIONS = (1, 2, 3, 4)
MAX_ARRAY_BYTES = 2 << 30  # a model array larger than 2 GiB is refused as implausible
DESCRIPTOR_KINDS = (*DESCRIPTORS, "given")  # the registry's, and descriptors made elsewhere
GIST_SIDES = (8, 512)  # the smallest and largest side a GIST model's frames may have
GIST_DIM = sum(ORIENTATIONS) * BLOCKS * BLOCKS  # its filters times its blocks: 512
MAX_VALUE = 1e15  # the largest magnitude a model's number may have (times and counts are integers)
MIN_WIDTH = 1e-12  # the narrowest a feature's scaling may be (dividing by less overflows)
MAX_SCALES = 256  # scales a model may hold (the paper uses 3; an archive holds at most 4,096 arrays)


class ModelFormatError(ValueError):
    """The model file is not one this version can use (unknown version, tampered or inconsistent arrays)."""


_SCALE_FIELDS = {  # name -> dtype; shapes are checked from the counts in the description
    "bounds": "int64", "support_vectors": "float32", "support_frames": "int64", "sv_offsets": "int64",
    "dual": "float64", "intercept": "float64", "gamma": "float64", "C": "float64", "cv_accuracy": "float64",
    "platt_a": "float64", "platt_b": "float64", "separation": "float64", "fire_rate": "float64",
}
_ADDED_IN = {"separation": 2, "fire_rate": 2}  # per-scale arrays newer than format 1
# The hypothesis filter's: each SVM's decisions over reference frames away from it (mean, spread).
_STATISTICS = {"svm_mean": "float64", "svm_spread": "float64"}
_DROPPED_IN = {"support_vectors": 3}  # per-scale arrays later formats rebuild instead of storing


def _scale_fields(version: int) -> dict[str, str]:
    return {k: v for k, v in _SCALE_FIELDS.items()
            if _ADDED_IN.get(k, 1) <= version < _DROPPED_IN.get(k, FORMAT_VERSION + 1)}


@dataclass(frozen=True)
class ReferenceInfo:
    """What a model records of its reference traverse (`reference` in model.json)."""

    name: str = "reference"
    content_hash: str = ""           # of the reference recording (the match image checks its --reference by it)
    frames: int = 0
    path: str = ""
    image_topic: str = ""
    position_kind: str | None = None  # "gps", "pose" or None: what reference_positions hold
    position_frame: str = ""         # the frame id of pose positions
    sources: dict | None = None      # the clock and channels the traverse was read by (`mcaplace train`)
    source_frames: object = None     # which source frames the reference's are (mcaplace.io.source_frames)
    extra: dict | None = None        # keys of another version, kept as they were

    @classmethod
    def from_dict(cls, d: dict) -> "ReferenceInfo":
        known = {f.name for f in fields(cls)} - {"extra"}
        rest = {k: v for k, v in d.items() if k not in known}
        return cls(**{k: v for k, v in d.items() if k in known}, extra=rest or None)

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        out = {k: v for k, v in out.items() if v is not None or k == "position_kind"}
        return {**out, **(self.extra or {})}


@dataclass(frozen=True)
class TrainingRecord:
    """How a model was trained: the keys of its `params` beside the recogniser's own (which `recogniser`
    reads, typed). A key an older version did not record has the value it then had."""

    config: str = "paper"            # the named recogniser configuration (mcaplace.confs)
    segment_by: str = "frames"       # what cut the reference into segments: frames, time or distance
    seed: int = 0
    folds: int | None = None         # cross-validation folds (None: not recorded)
    include_neighbours: bool = False
    features: str = ""               # the features configuration's name
    solver: str = ""                 # the SVM solver's name and version
    options: dict | None = None      # every option that decides the model, as given

    @classmethod
    def from_params(cls, params: dict) -> "TrainingRecord":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in params.items() if k in known})


@dataclass
class PlaceModel:
    conf: FeaturesConf               # the features configuration (mcaplace.confs.FEATURES, or given descriptors)
    params: dict                     # the record of training: the recogniser (conf.to_params), segment_by, seed, options
    reference: ReferenceInfo
    features: FeatureModel
    arrays: list[SVMArray]           # one per scale, coarse to fine
    reference_times: np.ndarray      # (N,) int64
    reference_distances: np.ndarray | None
    reference_features: np.ndarray   # (N, k) float32 scaled features of every reference frame (baselines)
    reference_positions: np.ndarray | None = None  # (N, 2) lat/lon or (N, 3) x/y/z (pose ground truth)
    statistics: list[tuple[np.ndarray, np.ndarray]] | None = None  # hypotheses: per scale each SVM's mean, spread
    index_arrays: dict[str, np.ndarray] | None = None  # hypotheses: the candidate index (candidates.to_arrays)

    @property
    def scales(self) -> list[int]:
        return [a.n_segments for a in self.arrays]

    @functools.cached_property
    def training(self) -> TrainingRecord:
        """How the model was trained, typed (read once from its flat record)."""
        return TrainingRecord.from_params(self.params)

    @functools.cached_property
    def recogniser(self) -> Recogniser:
        """The recogniser configuration the model was trained with, typed (read once from its flat record)."""
        return from_params(self.params)

    @functools.cached_property
    def candidate_index(self):
        """The nearest-neighbour index of the reference (mcaplace.recognition.candidates), rebuilt from the
        stored arrays (a model of the hypothesis filter always has them: `_check`)."""
        from mcaplace.recognition.candidates import CandidateIndex

        return CandidateIndex.from_arrays(self.reference_features, self.index_arrays)

    @property
    def tracks(self) -> bool:
        """Whether the recogniser is the hypothesis filter (which needs the statistics and the index)."""
        return getattr(self.recogniser, "decide", "") == "hypotheses"

    @property
    def by_sign(self) -> bool:
        """Whether the recogniser reads an SVM's decisions by their sign (the paper's firing scores)."""
        return self.recogniser.decide == "verify"

    def svm_summary(self) -> list[dict]:
        """Per scale: SVMs, frames per segment, trivial ones (SVMArray.trivial), mean CV accuracy (-1: fixed C
        and gamma, no cross-validation), support vectors."""
        n = len(self.reference_times)
        return [{"segments": a.n_segments, "svms": a.n_segments, "frames_per_segment": round(n / a.n_segments, 1),
                 "trivial": None if np.isnan(a.fire_rate).any() else int(a.trivial(self.by_sign).sum()),
                 "mean_cv_accuracy": round(float(a.cv_accuracy.mean()), 4), "support_vectors": int(len(a.dual))}
                for a in self.arrays]

    # -- payload ---------------------------------------------------------------------------------------
    def to_payload(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {k: np.asarray(v) for k, v in self.features.to_arrays().items()}
        arrays["reference_times"] = np.asarray(self.reference_times, np.int64)
        arrays["reference_features"] = np.asarray(self.reference_features, np.float32)
        if self.reference_positions is not None:
            arrays["reference_positions"] = np.asarray(self.reference_positions, np.float64)
        if self.reference_distances is not None:
            arrays["reference_distances"] = np.asarray(self.reference_distances, np.float64)
        for s, a in enumerate(self.arrays):
            # Every SVM is trained on reference frames' scaled features: its support vectors are rows of
            # reference_features (stored once, not once per SVM that uses them).
            if not np.array_equal(a.support_vectors, arrays["reference_features"][a.support_frames]):
                raise RuntimeError(f"scale {s}: support vectors are not the reference features of their frames")
            for name, dtype in _scale_fields(FORMAT_VERSION).items():
                arrays[f"scale{s}_{name}"] = np.asarray(getattr(a, name)).astype(dtype)
            if self.statistics is not None:
                arrays[f"scale{s}_svm_mean"], arrays[f"scale{s}_svm_spread"] = (
                    np.asarray(v, np.float64) for v in self.statistics[s])
        if self.index_arrays is not None:
            arrays.update({k: np.asarray(v) for k, v in self.index_arrays.items()})
        description = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "conf": self.conf.to_params(), "params": self.params,
            "reference": self.reference.to_dict(), "scales": self.scales, "n_features": self.features.n_features,
            "descriptor_dim": int(self.features.pca.mean_.shape[0]),
            "support_vectors": [int(len(a.dual)) for a in self.arrays],
            "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape)} for k, v in sorted(arrays.items())},
        }
        return description, arrays

    @classmethod
    def from_payload(cls, description: dict, arrays: dict[str, np.ndarray],
                     expected: dict[str, tuple[str, list[int]]] | None = None) -> "PlaceModel":
        """A model from its description and arrays, checked (`expected`: what expected_arrays said of the
        description, where the caller has it already)."""
        _check(description, arrays, expected)
        conf = FeaturesConf.from_params(description["conf"])
        features = FeatureModel.from_arrays(conf, arrays)
        scale_arrays = []
        version = description["format_version"]
        for s, S in enumerate(description["scales"]):
            fields = {name: arrays[f"scale{s}_{name}"] for name in _scale_fields(version)}
            for name in _ADDED_IN:  # format 1 did not record them
                fields.setdefault(name, np.full(int(S), np.nan))
            if "support_vectors" not in fields:
                fields["support_vectors"] = arrays["reference_features"][fields["support_frames"]]
            scale_arrays.append(SVMArray(**fields))
        statistics = index = None
        if "scale0_svm_mean" in arrays:
            statistics = [(arrays[f"scale{s}_svm_mean"], arrays[f"scale{s}_svm_spread"]) for s in range(len(scale_arrays))]
            index = {k: arrays[k] for k in ("index_centroids", "index_lists")}
        return cls(conf, description["params"], ReferenceInfo.from_dict(description["reference"]), features, scale_arrays,
                   arrays["reference_times"], arrays.get("reference_distances"), arrays["reference_features"],
                   arrays.get("reference_positions"), statistics, index)


def _fail(problem: str):
    raise ModelFormatError(problem)


def expected_arrays(d: dict) -> dict[str, tuple[str, list[int]]]:
    """The arrays a model description may declare, {name: (dtype, shape)}, from its own kind and counts,
    checked against what it declares: known before any array is read (mcaplace.outputs.modelfile reads none
    that is not here, and none larger than its shape)."""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        _fail(f"not an mcaplace model (format {d.get('format') if isinstance(d, dict) else None!r})")
    if d.get("format_version") not in READABLE_VERSIONS:
        _fail(f"model format version {d.get('format_version')!r} is not supported (this mcaplace reads "
              f"{', '.join(map(str, READABLE_VERSIONS))})")
    version = d["format_version"]
    try:
        scales = [int(s) for s in d["scales"]]
        n_sv = [int(v) for v in d["support_vectors"]]
        k, dim = int(d["n_features"]), int(d["descriptor_dim"])
        declared = d["arrays"]
        conf = d["conf"]
        n_ref = int(d["reference"]["frames"])
        _ = conf["preprocess"], conf["descriptor"], conf["pca"], d["params"]
    except (KeyError, TypeError, ValueError) as exc:
        _fail(f"model description is incomplete ({exc})")
    if len(scales) == 0 or len(n_sv) != len(scales) or min(scales) < 1 or min(n_sv) < 0 or k < 1 or dim < 1 or n_ref < 1:
        _fail("model description has impossible counts")
    if len(scales) > MAX_SCALES:
        _fail(f"model description has {len(scales)} scales (at most {MAX_SCALES})")
    # The sizes a query is described at, checked against each other before anything is allocated.
    pre = conf["preprocess"] if isinstance(conf["preprocess"], dict) else {}
    size = pre.get("size")
    if not (isinstance(size, list) and len(size) == 2 and all(type(v) is int for v in size)):
        _fail(f"model description's preprocessing size is {str(size)[:40]}, not two whole numbers")
    width, height = size
    if not (1 <= width <= MAX_SIDE and 1 <= height <= MAX_SIDE):
        _fail(f"model preprocesses frames to {width} x {height}, beyond {MAX_SIDE} pixels a side")
    if pre.get("interpolation") not in INTERPOLATIONS or type(pre.get("equalize")) is not bool:
        _fail(f"model preprocessing {str(pre)[:80]} names no known interpolation or equalisation")
    descriptor = conf["descriptor"]
    if descriptor not in DESCRIPTOR_KINDS:
        _fail(f"model descriptor {str(descriptor)[:40]!r} is none of {', '.join(DESCRIPTOR_KINDS)}")
    try:
        typed = FeaturesConf.from_params(conf)
    except (KeyError, TypeError, ValueError) as exc:
        _fail(f"model features configuration is not one this version reads ({str(exc)[:80]})")
    if typed.given is not None and typed.given.dim != dim:
        _fail(f"model's given descriptors are declared {typed.given.dim}-D, its PCA {dim}-D")
    if descriptor == "raw" and dim != width * height:
        _fail(f"model's raw descriptors have {dim} values, not the {width} x {height} of its preprocessing")
    # GIST is defined on images of tens to hundreds of pixels a side (LMgist's own are 256): its 32 filters
    # cost 32 complex images of the frame's size, and its 4 x 4 blocks need pixels to average.
    if descriptor == "gist" and not (GIST_SIDES[0] <= min(width, height) and max(width, height) <= GIST_SIDES[1]):
        _fail(f"model's GIST is of {width} x {height} frames, outside {GIST_SIDES[0]} to {GIST_SIDES[1]} pixels a side")
    if descriptor == "gist" and dim != GIST_DIM:
        _fail(f"model's GIST descriptors have {dim} values, not GIST's {GIST_DIM}")
    expected = {"pca_mean": ("float64", [dim]), "pca_components": ("float64", [k, dim]),
                "pca_explained_variance": ("float64", [k]), "pca_total_variance": ("float64", [1]),
                "scale_center": ("float64", [k]), "scale_width": ("float64", [k]),
                "reference_times": ("int64", [n_ref]), "reference_features": ("float32", [n_ref, k])}
    if "reference_distances" in declared:
        expected["reference_distances"] = ("float64", [n_ref])
    if "reference_positions" in declared:
        cols = declared["reference_positions"].get("shape", [0, 0])[-1] if isinstance(declared["reference_positions"], dict) else 0
        if cols not in (2, 3):
            _fail("model reference positions must have 2 or 3 columns")
        expected["reference_positions"] = ("float64", [n_ref, cols])
    try:
        tracks = from_params(d["params"]).decide == "hypotheses"
    except ConfError as exc:
        _fail(f"model {exc}")
    if tracks and version < 4:
        _fail(f"model format {version} cannot hold the hypothesis filter's statistics")
    for s, (S, nsv) in enumerate(zip(scales, n_sv)):
        shapes = {"bounds": [S + 1], "support_vectors": [nsv, k], "support_frames": [nsv], "sv_offsets": [S + 1],
                  "dual": [nsv], "intercept": [S], "gamma": [S], "C": [S], "cv_accuracy": [S],
                  "platt_a": [S], "platt_b": [S], "separation": [S], "fire_rate": [S]}
        for name, dtype in _scale_fields(version).items():
            expected[f"scale{s}_{name}"] = (dtype, shapes[name])
        if tracks:
            for name, dtype in _STATISTICS.items():
                expected[f"scale{s}_{name}"] = (dtype, [S])
    if tracks:
        from mcaplace.recognition.candidates import lists_for

        nlist = lists_for(n_ref)
        expected["index_centroids"] = ("float32", [nlist, k])
        expected["index_lists"] = ("int64", [n_ref if nlist else 0])
    if not isinstance(declared, dict) or set(declared) != set(expected):
        names = set(declared) if isinstance(declared, dict) else set()
        _fail(f"model arrays do not match its description: {', '.join(sorted(names ^ set(expected))[:5])}")
    for name, (dtype, shape) in expected.items():
        if declared[name] != {"dtype": dtype, "shape": shape}:
            _fail(f"model array {name} is declared {declared[name]}, expected {dtype}{shape}")
        if math.prod(shape) * np.dtype(dtype).itemsize > MAX_ARRAY_BYTES:
            _fail(f"model array {name} is implausibly large ({dtype}{shape})")
    return expected


def _check(d: dict, arrays: dict[str, np.ndarray], expected: dict[str, tuple[str, list[int]]] | None = None) -> None:
    """Every declared array present with its dtype and shape, nothing undeclared, values consistent."""
    expected = expected or expected_arrays(d)
    # The counts as expected_arrays read them: each scale's segments and support vectors, the frames.
    n_scales = sum(1 for name in expected if name.endswith("_intercept"))
    scales = [expected[f"scale{s}_intercept"][1][0] for s in range(n_scales)]
    n_sv = [expected[f"scale{s}_dual"][1][0] for s in range(n_scales)]
    n_ref = expected["reference_times"][1][0]
    tracks = "index_lists" in expected
    if set(arrays) != set(expected):
        _fail(f"model arrays do not match its description: {', '.join(sorted(set(arrays) ^ set(expected))[:5])}")
    for name, (dtype, shape) in expected.items():
        a = arrays[name]
        if str(a.dtype) != dtype or list(a.shape) != shape:
            _fail(f"model array {name} is {a.dtype}{list(a.shape)}, expected {dtype}{shape}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            _fail(f"model array {name} holds NaN or infinite values")
        # Finite but beyond what any fit gives (a dual of 1e308): the arithmetic on it would overflow.
        if a.dtype.kind == "f" and a.size and float(np.max(np.abs(a))) > MAX_VALUE:
            _fail(f"model array {name} holds values beyond +-{MAX_VALUE:g}, which no fitted model does")
    if tracks:  # (their shapes are checked above with every array's)
        lists = arrays["index_lists"]
        if len(lists) and (lists.min() < 0 or lists.max() >= len(arrays["index_centroids"])):
            _fail("model candidate index lists name no centroid")
        for s in range(len(scales)):
            if np.any(arrays[f"scale{s}_svm_spread"] <= 0):
                _fail(f"model scale {s}: SVM statistics with a spread that is not positive")
    if np.any(arrays["scale_width"] < MIN_WIDTH):
        _fail(f"model scaling has widths below {MIN_WIDTH:g}")
    for s, (_, nsv) in enumerate(zip(scales, n_sv)):
        b, off = arrays[f"scale{s}_bounds"], arrays[f"scale{s}_sv_offsets"]
        if b[0] != 0 or b[-1] != n_ref or np.any(np.diff(b) < 1):
            _fail(f"model scale {s}: segment bounds are not increasing from 0 to {n_ref}")
        if off[0] != 0 or off[-1] != nsv or np.any(np.diff(off) < 0):
            _fail(f"model scale {s}: support vector offsets are inconsistent")
        frames = arrays[f"scale{s}_support_frames"]
        if nsv and (frames.min() < 0 or frames.max() >= n_ref):
            _fail(f"model scale {s}: support vector frames out of range")
        if np.any(arrays[f"scale{s}_gamma"] <= 0) or np.any(arrays[f"scale{s}_C"] <= 0):
            _fail(f"model scale {s}: non-positive C or gamma")
