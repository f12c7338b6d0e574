"""mcaplace: multi-scale SVM place recognition (Chen et al., ICRA 2014) on MCAP recordings.

`from mcaplace import PlaceRecognizer` is the Python API (mcaplace.api): `fit` a reference traverse,
`match` a query, `save` and `load` models; `Places` is what `match` returns; `SAMPLE` is the folder of the
bundled Nordland sample (`summer/` and `winter/`, 300 frames each). They are imported when first used, so
that the command line starts without numba and scikit-learn.
"""

from mcaplace._version import __version__

__all__ = ["PlaceRecognizer", "Places", "SAMPLE", "__version__"]


def __getattr__(name: str):
    if name in ("PlaceRecognizer", "Places"):
        from mcaplace import api

        return getattr(api, name)
    if name == "SAMPLE":
        from mcaplace.resources import sample_dir

        return sample_dir()
    raise AttributeError(f"module 'mcaplace' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
