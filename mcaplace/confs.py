"""Named configurations, as plain data (in the manner of hloc's `confs`): the descriptor configurations
(`FEATURES`, what `--features` names). Nothing heavy is imported here, so that the command line can offer
the names as choices without loading numpy or scikit-learn.

A new descriptor is one function in `mcaplace.features.registry.DESCRIPTORS` and one entry here. The
configuration that made a model is stored in the model, and a query is described by the same one.
"""

from __future__ import annotations

FEATURES: dict[str, dict] = {
    # Paper section 3.5: PCA of 64x48 histogram-equalised pixels, 38 components (90 % of the variance).
    "pca": {"preprocess": {"size": [64, 48], "equalize": True, "interpolation": "area"},
            "descriptor": "raw", "pca": {"n_components": 38}, "scaling": "standard"},
    # Paper section 3.6: LMgist of the 64x48 image (512 values), then PCA to 32 components.
    "gist": {"preprocess": {"size": [64, 48], "equalize": True, "interpolation": "area"},
             "descriptor": "gist", "pca": {"n_components": 32}, "scaling": "standard"},
}
