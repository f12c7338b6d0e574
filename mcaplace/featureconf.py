"""The features configuration, typed: how a frame becomes a descriptor and the descriptors features.

`mcaplace.confs.FEATURES` names instances (what `--features` names); a model records the one that made it
(`conf` in model.json, the nested JSON every version wrote: `to_params` / `from_params`) and a query is
described by the same one. Imports nothing heavy, so that the command line can offer the names before numpy
loads; `mcaplace.features` turns a configuration into preprocessing, descriptors and a fitted PCA.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

SCALINGS = ("standard", "minmax", "none")  # per-dimension scaling of the PCA features
INTERPOLATION_NAMES = ("area", "linear", "cubic", "nearest")  # mcaplace.features.preprocess's, by name
GIVEN = "given"  # the descriptor of a model trained on descriptors made elsewhere


@dataclass(frozen=True)
class GivenDescriptors:
    """Descriptors made elsewhere (a ROS topic, a table, another network): a query's must match by name and
    dimension; the hash is of the reference's, so that a model says which it learnt."""

    name: str
    dim: int
    hash: str = ""


@dataclass(frozen=True)
class FeaturesConf:
    """One features configuration. `descriptor` names a function of mcaplace.features.registry ("raw"
    pixels, "gist") or is "given" (then `given` says of what); `pca_components` is a count, or a fraction
    of the variance to keep; `size` is (cols, rows) of the preprocessed frame."""

    name: str
    descriptor: str
    size: tuple[int, int] = (64, 48)
    equalize: bool = True
    interpolation: str = "area"
    pca_components: int | float = 38
    scaling: str = "standard"
    given: GivenDescriptors | None = None
    extra: dict | None = None  # keys of another version, kept as they were

    def __post_init__(self):
        if self.scaling not in SCALINGS:
            raise ValueError(f"scaling must be one of {SCALINGS}, got {self.scaling!r}")
        if self.interpolation not in INTERPOLATION_NAMES:
            raise ValueError(f"interpolation must be one of {INTERPOLATION_NAMES}, got {self.interpolation!r}")
        if (self.descriptor == GIVEN) != (self.given is not None):
            raise ValueError("descriptors made elsewhere need their name and dimension, and only they do")
        object.__setattr__(self, "size", tuple(int(v) for v in self.size))

    def with_components(self, pca_components: int | float | None) -> "FeaturesConf":
        """The configuration with `pca_components` overridden (None: as it is)."""
        return self if pca_components is None else dataclasses.replace(self, pca_components=pca_components)

    def made_elsewhere(self, name: str, dim: int, digest: str) -> "FeaturesConf":
        """The configuration of descriptors made elsewhere: their name, dimension and hash take the place of
        the preprocessing and descriptor (PCA and scaling stay this configuration's)."""
        return dataclasses.replace(self, descriptor=GIVEN, given=GivenDescriptors(name, int(dim), digest))

    @property
    def key(self) -> str:
        """What decides a frame's descriptor (preprocessing + descriptor, not PCA): names feature caches."""
        part = {"preprocess": self.to_params()["preprocess"], "descriptor": self.descriptor, "v": 1}
        return hashlib.sha256(json.dumps(part, sort_keys=True).encode()).hexdigest()[:16]

    def to_params(self) -> dict:
        out = {"name": self.name, "descriptor": self.descriptor,
               "preprocess": {"size": list(self.size), "equalize": self.equalize, "interpolation": self.interpolation},
               "pca": {"n_components": self.pca_components}, "scaling": self.scaling}
        if self.given is not None:
            out["given"] = dataclasses.asdict(self.given)
        return {**out, **(self.extra or {})}

    @classmethod
    def from_params(cls, d: dict) -> "FeaturesConf":
        """A model's record, read back (mcaplace.recognition.model has checked its types and sizes)."""
        pre, given = d["preprocess"], d.get("given")
        known = {"name", "descriptor", "preprocess", "pca", "scaling", "given"}
        return cls(name=d.get("name", ""), descriptor=d["descriptor"], size=tuple(pre["size"]),
                   equalize=pre["equalize"], interpolation=pre["interpolation"],
                   pca_components=d["pca"]["n_components"], scaling=d["scaling"],
                   given=None if given is None else GivenDescriptors(given["name"], int(given["dim"]), given.get("hash", "")),
                   extra={k: v for k, v in d.items() if k not in known} or None)
