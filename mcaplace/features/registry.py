"""The descriptor functions and the named descriptor configurations (declared in
`mcaplace.confs`, typed by `mcaplace.featureconf`): a new descriptor is one function images -> (N, D) float32 here and one entry there."""

from __future__ import annotations

import os

import numpy as np

from mcaplace.confs import FEATURES
from mcaplace.featureconf import FeaturesConf
from mcaplace.features.gist import gist


def raw_pixels(images: np.ndarray) -> np.ndarray:
    """The preprocessed pixels themselves, in [0, 1]: the input of the paper's PCA descriptor."""
    return images.reshape(len(images), -1).astype(np.float32) / 255.0


def gist_threaded(images: np.ndarray) -> np.ndarray:
    return gist(images, threads=min(4, os.cpu_count() or 1))


DESCRIPTORS = {"raw": raw_pixels, "gist": gist_threaded}

CONFS = FEATURES  # the named descriptor configurations (mcaplace.confs)


def get_conf(name: str, pca_components: int | float | None = None) -> FeaturesConf:
    """The named configuration, with `pca_components` (int or variance fraction) overridden."""
    if name not in CONFS:
        raise KeyError(f"unknown features {name!r} (known: {', '.join(CONFS)})")
    return CONFS[name].with_components(pca_components)
