"""Features: preprocessing, descriptors (raw pixels, GIST), PCA and scaling. numpy in, numpy out.

`describe(images, conf)` turns frames into descriptors (cacheable per recording); a `FeatureModel`
fitted on the reference's descriptors applies PCA and per-dimension scaling, identically to the query.
Scaling lives here (not in training) so that the saved model carries it with the PCA basis.
"""

from __future__ import annotations

import numpy as np

from mcaplace.determinism import one_blas_thread

from mcaplace.features.gist import gist
from mcaplace.features.pca import PCA
from mcaplace.features.preprocess import Preprocess
from mcaplace.featureconf import FeaturesConf
from mcaplace.features.registry import CONFS, DESCRIPTORS, get_conf

__all__ = ["CONFS", "FeatureModel", "FeaturesConf", "PCA", "Preprocess", "describe", "get_conf", "gist"]


def preprocess_of(conf: FeaturesConf) -> Preprocess:
    return Preprocess(size=conf.size, equalize=conf.equalize, interpolation=conf.interpolation)


def describe(images, conf: FeaturesConf) -> np.ndarray:
    """Frames (any size, grey or BGR) -> (N, D) float32 descriptors, before PCA."""
    pre = preprocess_of(conf).batch(images)
    out = DESCRIPTORS[conf.descriptor](pre)
    return np.ascontiguousarray(out, dtype=np.float32)


MAX_FIT = 10_000  # frames the PCA is fitted on, at most


class FeatureModel:
    """PCA + scaling fitted on reference descriptors (docs/method.md step 2)."""

    def __init__(self, conf: FeaturesConf, seed: int = 0):
        self.conf, self.seed = conf, seed  # (FeaturesConf has checked its scaling)

    @one_blas_thread
    def fit(self, descriptors: np.ndarray) -> "FeatureModel":
        # A long reference's PCA is fitted on MAX_FIT frames spread evenly along it: the subspace is the
        # same to the eye, and memory stays bounded (the SVD needs the descriptors in float64).
        fit_on = descriptors
        if len(descriptors) > MAX_FIT:
            fit_on = descriptors[np.linspace(0, len(descriptors) - 1, MAX_FIT).round().astype(np.int64)]
        self.pca = PCA(self.conf.pca_components, seed=self.seed).fit(fit_on)
        z = self.pca.transform(descriptors).astype(np.float64)
        if self.conf.scaling == "standard":
            center, width = z.mean(axis=0), z.std(axis=0)
        elif self.conf.scaling == "minmax":  # libsvm's svm-scale: [-1, 1]
            lo, hi = z.min(axis=0), z.max(axis=0)
            center, width = (hi + lo) / 2, (hi - lo) / 2
        else:
            center, width = np.zeros(z.shape[1]), np.ones(z.shape[1])
        # A dimension with no spread (e.g. constant reference) keeps unit width: finite, never NaN.
        self.center_, self.width_ = center, np.where(width > 1e-12, width, 1.0)
        return self

    @property
    def n_features(self) -> int:
        return int(self.pca.components_.shape[0])

    @one_blas_thread
    def transform(self, descriptors: np.ndarray) -> np.ndarray:
        z = self.pca.transform(descriptors).astype(np.float64)
        return ((z - self.center_) / self.width_).astype(np.float32)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {**self.pca.to_arrays(), "scale_center": self.center_, "scale_width": self.width_}

    @classmethod
    def from_arrays(cls, conf: FeaturesConf, arrays: dict[str, np.ndarray]) -> "FeatureModel":
        model = cls(conf)
        model.pca = PCA.from_arrays(arrays)
        model.center_, model.width_ = arrays["scale_center"], arrays["scale_width"]
        return model
