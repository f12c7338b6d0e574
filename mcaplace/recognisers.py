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
import math
from dataclasses import dataclass, field
from typing import Union

GRIDS = ("paper", "coarse", "fixed")
FIRINGS = ("logistic", "platt")
MOTIONS = ("auto", "distance", "time", "frames")


# The most any count of a configuration may be (places kept, windows, cells, speeds): a model file is
# untrusted, and a count of 10^12 would be an allocation of that many, not a setting.
MAX_COUNT = 1024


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
    share: int = 1                       # consecutive segments that draw their negatives together

    def __post_init__(self):
        _check(self.grid in GRIDS, f"svm.grid {self.grid!r} is not one of {', '.join(GRIDS)}")
        _check(self.firing in FIRINGS, f"svm.firing {self.firing!r} is not one of {', '.join(FIRINGS)}")
        _check(self.C > 0 and self.gamma > 0, "svm.C and svm.gamma must be positive")
        _check(self.negatives == "all" or (isinstance(self.negatives, int) and self.negatives >= 1),
               "svm.negatives must be a positive count or \"all\"")
        _check(self.exclusion >= 0, "svm.exclusion must be 0 or more")
        _check(isinstance(self.share, int) and self.share >= 1, "svm.share must be a positive count")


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
        _check(max(self.length, self.contrast_window, self.margin_window, self.candidates) <= MAX_COUNT,
               f"sequence: length, windows and candidates must be at most {MAX_COUNT}")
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


def _geometric(slowest: float, fastest: float, ratio: float) -> tuple[float, ...]:
    """Speeds `ratio` apart, 1.0 among them, from `slowest` or below to `fastest` or above."""
    below = math.ceil(math.log(1.0 / slowest, ratio) - 1e-9)
    above = math.ceil(math.log(fastest, ratio) - 1e-9)
    return tuple(round(ratio ** k, 4) for k in range(-below, above + 1))


@dataclass(frozen=True)
class TrackConf:
    """The hypothesis filter's structure and evidence (mcaplace.recognition.tracker); its probabilities are
    the recogniser's FilterConf. Speeds are relative (the query's progress per reference progress), each in
    both directions: by frames or time from a third to 4 times the reference's pace, 15 % apart (a speed
    between two of them drifts by at most 7 %, which the position noise absorbs); by distance the odometer's
    scale error."""

    frame_speeds: tuple[float, ...] = _geometric(0.33, 4.0, 1.15)
    distance_speeds: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.25)
    cells: int = 64            # the reference frames a window spans: a hypothesis and the places around it
    windows: int = 16          # windows held at most: the cost of a frame, whatever the route's length
    candidates: int = 32       # candidate places looked up in the index per frame
    spawn: int = 8             # new windows per frame at most, at the best candidates no window covers
    keep_over: float = 10.0    # a window is dropped when its best state is not this many times the pool's
    adapt_frames: float = 30.0  # the reference's feature moments count as this many query frames
    svm_weight: float = 0.5    # the SVMs' evidence relative to the feature distances'
    contrast_window: int = 10  # frames of the distances' local contrast

    def __post_init__(self):
        _check(all(v > 0 for v in self.frame_speeds + self.distance_speeds) and self.frame_speeds
               and self.distance_speeds, "track: speeds must be positive")
        _check(self.cells >= 4 and self.windows >= 1 and self.candidates >= 1 and self.spawn >= 0,
               "track: cells, windows and candidates must be positive")
        _check(max(self.cells, self.windows, self.candidates, self.spawn, self.contrast_window,
                   len(self.frame_speeds), len(self.distance_speeds)) <= MAX_COUNT,
               f"track: cells, windows, candidates and speeds must be at most {MAX_COUNT}")
        _check(self.keep_over >= 0 and self.adapt_frames >= 0 and self.svm_weight >= 0 and self.contrast_window >= 1,
               "track: keep_over, adapt_frames and svm_weight must be 0 or more")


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
    """The default decision rule: the fused evidence of the query frames, then the hypothesis filter
    (`decide` "hypotheses": candidate places followed either way, any length of route), the dense place
    filter of mcaplace 0.5 ("filter": every reference frame, forward only) or the straight-line sequence
    search ("sequence")."""

    scales: Scales
    svm: SVMConf
    sequence: SequenceConf = SequenceConf()
    filter: FilterConf = FilterConf()
    decide: str = "filter"
    query_cut: str = "size"
    in_segment: str = "offset"
    track: TrackConf = TrackConf()

    def __post_init__(self):
        _check(self.decide in DECIDE, f"decide must be one of {', '.join(DECIDE)}")
        _check(self.query_cut in ("count", "size"), "query_cut must be count or size")


Recogniser = Union[Verification, Fusion]
DECIDE = ("hypotheses", "filter", "sequence")
DECISIONS = {"hypotheses": "hypotheses", "filter": "filter", "lines": "sequence"}  # --decision's words -> the rule's
# The dense filter's probabilities (0.5's, measured with it): what --decision filter uses whatever the config.
DENSE = FilterConf()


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
    changes: dict[str, object] = {"svm": svm, "scales": scales}
    if isinstance(base, Fusion):
        if opts.sequence_length:
            changes["sequence"] = dataclasses.replace(base.sequence, length=opts.sequence_length)
        if opts.decision is not None:
            changes["decide"] = DECISIONS[opts.decision]
            if changes["decide"] == "filter":
                changes["filter"] = DENSE
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]  # (each checked by its dataclass)


def to_params(conf: Recogniser) -> dict:
    """The flat record a model keeps (the keys of mcaplace 0.4's models, which still load)."""
    svm = conf.svm
    out: dict[str, object] = {"grid": svm.grid, "firing": svm.firing, "negatives": svm.negatives, "exclusion": svm.exclusion,
           **({"share": svm.share} if svm.share > 1 else {}),
           "query_cut": conf.query_cut, "decide": conf.decide, "in_segment": conf.in_segment}
    if svm.grid == "fixed":
        out["C"], out["gamma"] = svm.C, svm.gamma
    if isinstance(conf, Fusion):
        out["sequence"] = _plain(conf.sequence)
        out["filter"] = _plain(conf.filter)
        if conf.decide == "hypotheses":
            out["track"] = _plain(conf.track)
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
                      exclusion=int(params.get("exclusion", 0)), firing=params.get("firing", "logistic"),
                      share=int(params.get("share", 1)))
        sizes = params.get("sizes")
        scales = Scales(sizes=tuple(sizes)) if sizes else Scales(counts=tuple(params.get("counts")
                                                                             or params.get("scales") or ()))
        common = {"query_cut": params.get("query_cut", "count"), "in_segment": params.get("in_segment", "offset")}
        decide = params.get("decide", "verify")
        if decide == "verify":
            return Verification(scales, svm, **common)
        # (a model's JSON, untrusted: each dataclass checks its values' types and ranges)
        seq = params.get("sequence", {})
        sequence = SequenceConf(**{k: tuple(v) if k == "velocities" else v for k, v in seq.items()  # type: ignore[arg-type]
                                   if k in SequenceConf.__dataclass_fields__})
        filt = FilterConf(**{k: v for k, v in params.get("filter", {}).items() if k in FilterConf.__dataclass_fields__})
        track = TrackConf(**{k: tuple(v) if k.endswith("speeds") else v  # type: ignore[arg-type]
                             for k, v in params.get("track", {}).items() if k in TrackConf.__dataclass_fields__})
        return Fusion(scales, svm, sequence, filt, decide=decide, track=track, **common)
    except (TypeError, AttributeError) as exc:
        raise ConfError(f"recogniser parameters are not a configuration ({exc})") from None


def _plain(conf) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(conf).items()}
