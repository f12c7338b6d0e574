"""The Python API: one class in the manner of scikit-learn, the code path the `train` and `match` stages use.

    from mcaplace import PlaceRecognizer

    recognizer = PlaceRecognizer(config="default")            # the options of `mcaplace train`
    recognizer.fit(summer_images, times=summer_times)         # images (arrays) or descriptors (N, D)
    places = recognizer.match(winter_images)                  # a Places: one place per query frame
    places.frame, places.confidence, places.time_ns           # reference frame, how sure, its time
    recognizer.save("model.mcap")                             # the model file `mcaplace match` reads
    recognizer = PlaceRecognizer.load("model.mcap")

Images are decoded frames (grey or BGR uint8 arrays of any size), preprocessed and described as the
features configuration says (`features="pca"` or `"gist"`); or a descriptor array (N, D) of your own
(NetVLAD, CosPlace, DINOv2, ...), which then takes the place of the configuration's descriptor: PCA and
scaling are fitted on it as on raw pixels or GIST.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcaplace.errors import McaplaceError
from mcaplace.featureconf import FeaturesConf
from mcaplace.features import describe, get_conf
from mcaplace.options import SCALES, SIZES, Recognising, RecordingInput, TrainOptions
from mcaplace.recognition.matching import MatchResult, match_traverse
from mcaplace.recognition.model import PlaceModel
from mcaplace.recognition.training import train_model

logger = logging.getLogger(__name__)


@dataclass
class Places:
    """One recognised place per query frame (-1: "not on this route" by the place filter, or no coherent
    match by the paper's verification)."""

    frame: np.ndarray              # (n,) int64 reference frame
    confidence: np.ndarray         # (n,) how sure (the filter: the probability of the place within +-2 frames)
    time_ns: np.ndarray            # (n,) int64 the reference frame's time (0 where none)
    position: np.ndarray | None    # (n, 2) lat/lon or (n, 3) x/y/z where the reference has positions (NaN: none)
    candidates: np.ndarray         # (n, k) int64 the best distinct places, best first (-1 padded)
    result: MatchResult = field(repr=False)  # everything else: segments, per-scale candidates, the paper's P

    @property
    def not_on_route(self) -> np.ndarray | None:
        """(n,) the probability that each frame's place is not on the route (the place filter), else None."""
        return self.result.not_on_route

    def __len__(self) -> int:
        return len(self.frame)


def _array(descriptors) -> np.ndarray:
    descriptors = np.ascontiguousarray(descriptors, dtype=np.float32)
    if descriptors.ndim != 2 or not np.all(np.isfinite(descriptors)):
        raise ValueError("descriptors must be a finite (N, D) array")
    return descriptors


def _times(times, n: int) -> np.ndarray:
    if times is None:
        return np.arange(n, dtype=np.int64) * 1_000_000_000  # one frame a second
    times = np.asarray(times, np.int64)
    if times.shape != (n,) or np.any(np.diff(times) <= 0):
        raise ValueError(f"times must be {n} increasing integers (ns)")
    return times


def descriptor_conf(conf: FeaturesConf, descriptors: np.ndarray, name: str) -> FeaturesConf:
    """The features configuration of descriptors made elsewhere (FeaturesConf.made_elsewhere)."""
    return conf.made_elsewhere(name, descriptors.shape[1], descriptors_hash(descriptors))


def descriptors_hash(descriptors: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(descriptors, np.float32).tobytes()).hexdigest()[:16]


# The recogniser's parameters: the training options of `mcaplace train` that are not about reading a
# recording (topics, clocks, descriptor tables, caches). `jobs` and `threads` say how to run, not what is
# learnt (results do not depend on them), so a saved model does not record them.
PARAMS = tuple(f.name for f in dataclasses.fields(TrainOptions)
               if f.name not in {g.name for g in dataclasses.fields(RecordingInput)})
_NOT_RECORDED = ("jobs", "threads")


class PlaceRecognizer:
    """Place recognition on arrays, in the manner of a scikit-learn estimator: the constructor stores the
    training options (those of `mcaplace train`, `PARAMS`), `fit` checks them and learns a reference
    traverse, `match` recognises the place of every query frame; `get_params` / `set_params` read and
    change the options, and `save` / `load` keep every one of them that decides the model.

    The constructor takes keyword arguments rather than listing each option (scikit-learn's own estimators
    list theirs): the options are declared once, in mcaplace.options (TrainOptions, whose fields `PARAMS`
    names), and a second list here would have to be kept in step with it. What explicit arguments give is
    kept: an unknown name is a TypeError at once, `get_params` returns every option with its default (so
    that scikit-learn's `clone` and grid searches work), and the values are checked when `fit` starts."""

    def __init__(self, **params):
        self._params: dict = {}
        self.set_params(**params)
        self.model_: PlaceModel | None = None

    def get_params(self, deep: bool = True) -> dict:
        """Every option, set or default (`deep` is accepted for scikit-learn's sake: there are no parts)."""
        defaults = TrainOptions()
        return {k: self._params.get(k, getattr(defaults, k)) for k in PARAMS}

    def set_params(self, **params) -> "PlaceRecognizer":
        unknown = sorted(set(params) - set(PARAMS))
        if unknown:
            raise TypeError(f"unknown option(s) {', '.join(unknown)}; PlaceRecognizer takes {', '.join(PARAMS)}")
        self._params.update(params)
        return self

    @property
    def options(self) -> TrainOptions:
        """The options as `mcaplace train` takes them, checked (OptionError names a bad one)."""
        return TrainOptions(cache=False, **self._params)

    @classmethod
    def from_options(cls, options: TrainOptions) -> "PlaceRecognizer":
        return cls(**{k: getattr(options, k) for k in PARAMS})

    # -- learning -------------------------------------------------------------------------------------------
    def fit(self, images=None, *, descriptors=None, times=None, distances=None, positions=None,
            position_kind: str | None = None, name: str = "reference",
            descriptor_name: str = "descriptors") -> "PlaceRecognizer":
        """Learn the reference traverse: its images (decoded frames), or `descriptors` (N, D) made
        elsewhere; with its frame times (ns; default one a second), distance travelled (m) and positions
        ((N, 2) lat/lon with `position_kind` "gps", or (N, 3) x/y/z with "pose") where known."""
        conf = get_conf(self.options.features, pca_components=self.options.pca_components)
        if (images is None) == (descriptors is None):
            raise ValueError("give the reference's images or its descriptors (one of them)")
        if descriptors is not None:
            descriptors = _array(descriptors)
            conf = descriptor_conf(conf, descriptors, descriptor_name)
        else:
            descriptors = describe(list(images), conf)
        return self.fit_descriptors(descriptors, conf, times, distances, positions, position_kind,
                                    {"name": name, "content_hash": descriptors_hash(descriptors)})

    def fit_descriptors(self, descriptors: np.ndarray, conf: FeaturesConf, times=None, distances=None, positions=None,
                        position_kind: str | None = None, reference: dict | None = None,
                        mapper=None) -> "PlaceRecognizer":
        """`fit` on descriptors made by `conf` (what the `train` stage calls with a recording's)."""
        opts = self.options  # checked here, as scikit-learn checks parameters in fit
        recorded = {k: v for k, v in self.get_params().items() if k not in _NOT_RECORDED}
        self.model_ = train_model(descriptors, conf, opts, _times(times, len(descriptors)), distances, positions,
                                  position_kind, reference, recorded, mapper)
        return self

    # -- recognising ----------------------------------------------------------------------------------------
    def match(self, images=None, *, descriptors=None, times=None, distances=None, online: bool = False,
              motion: str | None = None) -> Places:
        """The place of every query frame: its images, or descriptors made as the reference's were, with
        their times (ns) and distance travelled (m) where known. The place filter's `online` (each answer
        from that frame and the ones before it) and `motion` (auto, distance, time, frames) are those of
        `mcaplace match`."""
        model = self._fitted()
        if (images is None) == (descriptors is None):
            raise ValueError("give the query's images or its descriptors (one of them)")
        if descriptors is not None:
            descriptors = _array(descriptors)
            self.check_descriptors(descriptors)
        elif model.conf.given is not None:
            raise ValueError(f"this model was trained on {model.conf.given.name} descriptors; give the "
                             "query's descriptors, not images")
        else:
            descriptors = describe(list(images), model.conf)
        Recognising(online=online, motion=motion)  # checked as the command line checks them
        result = match_traverse(model, descriptors, _times(times, len(descriptors)),
                                None if distances is None else np.asarray(distances, np.float64),
                                online=online, motion=motion)
        return self.places(result)

    def places(self, result: MatchResult) -> Places:
        model = self._fitted()
        place = result.place_frame
        ok = place >= 0
        time_ns = np.where(ok, model.reference_times[np.maximum(place, 0)], 0)
        position = None
        if model.reference_positions is not None:
            position = np.where(ok[:, None], model.reference_positions[np.maximum(place, 0)], np.nan)
        return Places(place, result.confidence, time_ns, position, result.candidates, result)

    def check_descriptors(self, descriptors: np.ndarray) -> None:
        """Refuse a query's descriptors that are not of the kind the model was trained on."""
        model = self._fitted()
        want = int(model.features.pca.mean_.shape[0])
        if descriptors.ndim != 2 or descriptors.shape[1] != want:
            raise ValueError(f"descriptors of dimension {descriptors.shape[-1]}; the model's are {want}"
                             + (f" ({model.conf.given.name})" if model.conf.given is not None else ""))

    def _fitted(self) -> PlaceModel:
        if self.model_ is None:
            raise RuntimeError("PlaceRecognizer is not fitted: call fit() or load() first")
        return self.model_

    # -- files ----------------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write the model file (the one `mcaplace match` reads), atomically."""
        from mcaplace.io import atomic_output
        from mcaplace.outputs.modelfile import write_model

        with atomic_output(path, overwrite) as tmp:
            write_model(tmp, self._fitted())
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PlaceRecognizer":
        """A recognizer from a model file (checked as `match` checks it)."""
        from mcaplace.outputs.modelfile import read_model

        model = read_model(path)
        kinds = {f.name: f.metadata.get("kind") for f in dataclasses.fields(TrainOptions)}
        recorded = model.training.options
        if isinstance(recorded, dict):  # mcaplace 0.5 on: every option that decides the model
            options = {k: tuple(v) if kinds.get(k) in (SCALES, SIZES) and isinstance(v, list) else v
                       for k, v in recorded.items() if k in PARAMS}
        else:  # older models recorded these four
            options = {k: v for k, v in model.params.items() if k in ("config", "features", "segment_by", "seed")}
        recognizer = cls(**options)
        recognizer.model_ = model
        return recognizer

    @property
    def model(self) -> PlaceModel:
        return self._fitted()


__all__ = ["PlaceRecognizer", "Places", "McaplaceError", "PARAMS"]
