"""The recogniser's configuration, typed: one frozen dataclass per decision rule, checked when it is made.

- `Verification` (the paper): places from multi-scale verification of firing scores;
- `Fusion` (the default): every SVM's standardised evidence fused across scales and with the features'
  own distances, then the place filter (`decide="filter"`) or the straight-line sequence search
  (`decide="sequence"`, `--decision lines`).

`mcaplace.confs.RECOGNISERS` names instances; `from_options` applies `mcaplace train`'s options to one;
a model records the result as flat JSON (`to_params`, the keys mcaplace 0.4 wrote) and reads it back with
`from_params`. Imports nothing heavy, so that the command line can use it before numpy loads.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Union

GRIDS = ("paper", "coarse", "fixed")
FIRINGS = ("logistic", "platt")
MOTIONS = ("auto", "distance", "time", "frames")


class ConfError(ValueError):
    """A recogniser configuration whose values cannot work together."""


def _check(ok: bool, problem: str) -> None:
    if not ok:
        raise ConfError(problem)


@dataclass(frozen=True)
class Scales:
    """Segments per traverse at each scale (`counts`, the paper's), or frames per segment (`sizes`)."""

    counts: tuple[int, ...] = ()
    sizes: tuple[float, ...] = ()

    def __post_init__(self):
        _check(bool(self.counts) != bool(self.sizes), "scales: give counts or sizes, one of them")
        _check(all(c >= 1 for c in self.counts) and all(s > 0 for s in self.sizes), "scales must be positive")


@dataclass(frozen=True)
class SVMConf:
    """How each segment's SVM is trained: C and gamma (`fixed`, or cross-validated over a grid), its negative
    segments (how many, and how many frames away at least), and (the paper) how decisions become firing
    scores."""

    grid: str = "fixed"
    C: float = 1.0
    gamma: float = 2.0 ** -5
    negatives: Union[int, str] = 29      # or "all"
    exclusion: int = 10                  # frames either side of a segment that are never its negatives
    firing: str = "logistic"

    def __post_init__(self):
        _check(self.grid in GRIDS, f"svm.grid {self.grid!r} is not one of {', '.join(GRIDS)}")
        _check(self.firing in FIRINGS, f"svm.firing {self.firing!r} is not one of {', '.join(FIRINGS)}")
        _check(self.C > 0 and self.gamma > 0, "svm.C and svm.gamma must be positive")
        _check(self.negatives == "all" or (isinstance(self.negatives, int) and self.negatives >= 1),
               "svm.negatives must be a positive count or \"all\"")
        _check(self.exclusion >= 0, "svm.exclusion must be 0 or more")


@dataclass(frozen=True)
class SequenceConf:
    """The fused evidence's and the sequence search's constants (mcaplace.recognition.recogniser)."""

    length: int = 20                     # frames of the straight-line search
    velocities: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.25)
    contrast_window: int = 10            # frames of the distances' local contrast
    svm_weight: float = 0.25             # the SVMs' evidence relative to the feature distances'
    margin_window: int = 10              # a confidence's rival place is at least this many frames away
    candidates: int = 10                 # distinct places kept per frame (recall@k)

    def __post_init__(self):
        _check(self.length >= 1 and self.contrast_window >= 1 and self.margin_window >= 0 and self.candidates >= 1,
               "sequence: length, contrast_window and candidates must be positive")
        _check(len(self.velocities) >= 1 and all(v > 0 for v in self.velocities), "sequence.velocities must be positive")
        _check(self.svm_weight >= 0, "sequence.svm_weight must be 0 or more")


@dataclass(frozen=True)
class FilterConf:
    """The place filter's constants: probabilities per query frame, evidence levels in standard deviations."""

    motion: str = "auto"           # distance where both traverses have one, else frames (the images' own change)
    sharpness: float = 0.25        # observation exp(0.25 x evidence): a frame's evidence is weak alone
    elsewhere: float = 1.0         # "not on this route" is likelier than a place whose evidence is below 1 sd
    speed_change: float = 0.005    # per frame, to a neighbouring speed: speeds persist, as vehicles' do
    speed_jump: float = 0.002      # per frame, to any speed
    position_noise: float = 0.05   # per frame moved, to each neighbouring cell (steps are exact; frames never align)
    skip: float = 0.5              # where the reference stood still and the query moved: past those frames
    relocalise: float = 1e-4       # per frame, the place is lost and may be anywhere
    leave: float = 1e-3            # per frame, the query leaves the route
    join: float = 0.05             # per frame, from elsewhere, the query joins the route anywhere
    window: int = 2                # the confidence is the probability of the place within +-2 frames
    on_route: float = 0.9          # at the first frame: a query is taken to be on the route until its evidence says not

    def __post_init__(self):
        _check(self.motion in MOTIONS, f"filter.motion {self.motion!r} is not one of {', '.join(MOTIONS)}")
        rates = self.rates() + (self.skip, self.on_route)
        _check(all(0 <= p <= 1 for p in rates), "filter: probabilities must be between 0 and 1")
        _check(self.sharpness > 0 and self.window >= 0, "filter: sharpness must be positive, window 0 or more")

    def rates(self) -> tuple[float, ...]:
        """The per-frame transition probabilities, in the order the filter's kernel takes them."""
        return (self.speed_change, self.speed_jump, self.position_noise, self.relocalise, self.leave, self.join)


@dataclass(frozen=True)
class Verification:
    """The paper's decision rule: the query cut into as many segments as the reference (`query_cut`
    "count"), every SVM's firing score on every query segment, an answer only where every scale agrees;
    a frame's place is the answer segment's frame at the same relative offset (`in_segment` "offset") or
    the nearest in feature space ("nearest")."""

    scales: Scales
    svm: SVMConf
    query_cut: str = "count"
    in_segment: str = "offset"
    decide: str = field(default="verify", init=False)

    def __post_init__(self):
        _check(self.query_cut in ("count", "size"), "query_cut must be count or size")
        _check(self.in_segment in ("offset", "nearest"), "in_segment must be offset or nearest")


@dataclass(frozen=True)
class Fusion:
    """The default decision rule: the fused evidence of every query frame, then the place filter
    (`decide` "filter") or the straight-line sequence search ("sequence")."""

    scales: Scales
    svm: SVMConf
    sequence: SequenceConf = SequenceConf()
    filter: FilterConf = FilterConf()
    decide: str = "filter"
    query_cut: str = "size"
    in_segment: str = "offset"

    def __post_init__(self):
        _check(self.decide in ("filter", "sequence"), "decide must be filter or sequence")
        _check(self.query_cut in ("count", "size"), "query_cut must be count or size")


Recogniser = Union[Verification, Fusion]
DECISIONS = {"filter": "filter", "lines": "sequence"}  # --decision's words -> the rule's


def from_options(base: Recogniser, opts) -> Recogniser:
    """`base` (a named configuration) with every `mcaplace train` option that is set (TrainOptions, which
    has already refused the options that do not apply to it)."""
    svm = base.svm
    svm = dataclasses.replace(
        svm, grid=opts.grid or svm.grid, firing=opts.firing or svm.firing,
        negatives=svm.negatives if opts.negatives is None else opts.negatives,
        exclusion=0 if opts.include_neighbours else svm.exclusion)
    scales = base.scales
    if opts.segment_sizes is not None:
        scales = Scales(sizes=tuple(opts.segment_sizes))
    changes = {"svm": svm, "scales": scales}
    if isinstance(base, Fusion):
        if opts.sequence_length:
            changes["sequence"] = dataclasses.replace(base.sequence, length=opts.sequence_length)
        if opts.decision is not None:
            changes["decide"] = DECISIONS[opts.decision]
    return dataclasses.replace(base, **changes)


def to_params(conf: Recogniser) -> dict:
    """The flat record a model keeps (the keys of mcaplace 0.4's models, which still load)."""
    svm = conf.svm
    out = {"grid": svm.grid, "firing": svm.firing, "negatives": svm.negatives, "exclusion": svm.exclusion,
           "query_cut": conf.query_cut, "decide": conf.decide, "in_segment": conf.in_segment}
    if svm.grid == "fixed":
        out["C"], out["gamma"] = svm.C, svm.gamma
    if isinstance(conf, Fusion):
        out["sequence"] = _plain(conf.sequence)
        out["filter"] = _plain(conf.filter)
    if conf.scales.counts:
        out["counts"] = list(conf.scales.counts)
    else:
        out["sizes"] = list(conf.scales.sizes)
    return out


def from_params(params: dict) -> Recogniser:
    """The configuration a model recorded (any mcaplace version's). ConfError if it cannot be one."""
    try:
        svm = SVMConf(grid=params.get("grid", "paper"), C=float(params.get("C", 1.0)),
                      gamma=float(params.get("gamma", 2.0 ** -5)), negatives=params.get("negatives", 9),
                      exclusion=int(params.get("exclusion", 0)), firing=params.get("firing", "logistic"))
        sizes = params.get("sizes")
        scales = Scales(sizes=tuple(sizes)) if sizes else Scales(counts=tuple(params.get("counts")
                                                                             or params.get("scales") or ()))
        common = {"query_cut": params.get("query_cut", "count"), "in_segment": params.get("in_segment", "offset")}
        decide = params.get("decide", "verify")
        if decide == "verify":
            return Verification(scales, svm, **common)
        seq = params.get("sequence", {})
        sequence = SequenceConf(**{k: tuple(v) if k == "velocities" else v for k, v in seq.items()
                                   if k in SequenceConf.__dataclass_fields__})
        filt = FilterConf(**{k: v for k, v in params.get("filter", {}).items() if k in FilterConf.__dataclass_fields__})
        return Fusion(scales, svm, sequence, filt, decide=decide, **common)
    except (TypeError, AttributeError) as exc:
        raise ConfError(f"recogniser parameters are not a configuration ({exc})") from None


def _plain(conf) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(conf).items()}
