"""mcaplace: multi-scale SVM place recognition (Chen et al., ICRA 2014) on MCAP recordings.

`from mcaplace import PlaceRecognizer` is the Python API (mcaplace.api); it is imported when first used, so
that the command line starts without numba and scikit-learn.
"""

__version__ = "0.4.0"


def __getattr__(name: str):
    if name in ("PlaceRecognizer", "Places"):
        from mcaplace import api

        return getattr(api, name)
    raise AttributeError(f"module 'mcaplace' has no attribute {name!r}")
