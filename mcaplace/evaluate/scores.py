"""What evaluation reads of a matches file: its scores.npz (written by mcaplace.outputs.scores), typed. numpy only."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ScaleScores:
    """One scale of a matches file: its segments, the query's and the reference's bounds, and (the paper's
    verification) the place recognition distributions P and firing scores F, (S_ref, S_query)."""

    segments: int
    query_bounds: np.ndarray
    reference_bounds: np.ndarray
    P: np.ndarray | None = None
    F: np.ndarray | None = None


@dataclass
class Scores:
    """A matches file's scores.npz, typed, as evaluation reads it: arrays a file of an older version does not
    hold get the value that version meant (frames 0..n-1 of their sources; the paper's rule)."""

    query_times: np.ndarray
    reference_times: np.ndarray
    query_source_index: np.ndarray
    reference_source_index: np.ndarray
    query_features: np.ndarray
    reference_features: np.ndarray
    scales: list[ScaleScores]
    decision: str                              # verify (the paper), filter or sequence (the default recogniser)
    recogniser: str                            # the configuration's name
    sequence_length: int = 0                   # the line search's, 0 where there is none
    place_candidates: np.ndarray | None = None  # (n, k) places ranked, best first (mcaplace 0.3 on)
    place_confidence: np.ndarray | None = None
    multi_answer: np.ndarray | None = None      # verify: per finest query segment, the answer (-1: none)
    multi_score: np.ndarray | None = None
    multi_ranked: np.ndarray | None = None      # verify: supported hypotheses ranked, -1 padded
    multi_ranked_score: np.ndarray | None = None
    query_positions: np.ndarray | None = None   # both or neither, of one kind (GPS or poses)
    reference_positions: np.ndarray | None = None
    query_distances: np.ndarray | None = None
    reference_distances: np.ndarray | None = None

    @property
    def position_kind(self) -> str | None:
        if self.query_positions is None or self.reference_positions is None:
            return None
        return "gps" if self.query_positions.shape[1] == 2 else "pose"

    @property
    def segments(self) -> list[int]:
        return [sc.segments for sc in self.scales]

    @property
    def fine(self) -> ScaleScores:
        return self.scales[-1]

    @classmethod
    def from_arrays(cls, z: dict[str, np.ndarray]) -> "Scores":
        """The typed scores of a scores.npz's arrays, each checked first (check_arrays)."""
        check_arrays(z)
        n_q, n_ref = len(z["query_times"]), len(z["reference_times"])
        scales = []
        s = 0
        while f"scale{s}_reference_bounds" in z:
            rb = z[f"scale{s}_reference_bounds"]
            scales.append(ScaleScores(len(rb) - 1, z[f"scale{s}_query_bounds"], rb, z.get(f"scale{s}_P"),
                                      z.get(f"scale{s}_F")))
            s += 1
        recogniser = str(z["recogniser"][0]) if "recogniser" in z else "paper"
        decision = decision_of(z)
        both = "query_positions" in z and "reference_positions" in z
        return cls(z["query_times"], z["reference_times"],
                   np.asarray(z["query_source_index"]) if "query_source_index" in z else np.arange(n_q),
                   np.asarray(z["reference_source_index"]) if "reference_source_index" in z else np.arange(n_ref),
                   z["query_features"], z["reference_features"], scales, decision, recogniser,
                   int(z["sequence_length"][0]) if "sequence_length" in z else 0,
                   z.get("place_candidates"), z.get("place_confidence"), z.get("multi_answer"), z.get("multi_score"),
                   z.get("multi_ranked"), z.get("multi_ranked_score"),
                   z["query_positions"] if both else None, z["reference_positions"] if both else None,
                   z.get("query_distances"), z.get("reference_distances"))


DECISIONS = ("verify", "filter", "sequence", "hypotheses")


def decision_of(z) -> str:
    """The decision rule of a scores.npz. Files of mcaplace 0.2 name none: the paper's was verify, the
    others' the line search."""
    if "decision" in z:
        return str(z["decision"][0])
    return "verify" if ("recogniser" not in z or str(z["recogniser"][0]) == "paper") else "sequence"


def most_confident(decision: str) -> float:
    """The largest confidence a decision rule gives: a probability, but for the line search, whose
    confidence is the margin of its best line's score over the next place's (above 1 on long routes)."""
    return np.inf if decision == "sequence" else 1.0
MAX_SEQUENCE = 1_000_000


def check_arrays(z: dict[str, np.ndarray]) -> None:
    """Every array of a scores.npz that evaluation reads, of the kind, dimension and length it must have and
    with values it can use (a crafted or damaged matches file is refused in one line: ValueError naming the
    array, never a crash or a run on nonsense). Arrays an older version did not write may be absent."""

    def need(name: str, kind: str, shape: tuple, optional: bool = False, finite: bool = True) -> np.ndarray | None:
        if name not in z:
            if optional:
                return None
            raise ValueError(f"scores.npz has no {name}")
        a = z[name]
        if a.dtype.kind not in kind or a.ndim != len(shape) or any(w is not None and n != w for n, w in zip(a.shape, shape)):
            want = "x".join("N" if w is None else str(w) for w in shape)
            raise ValueError(f"scores.npz: {name} is {a.dtype}{list(a.shape)}, not a {want} array of "
                             + {"iu": "whole numbers", "f": "floats", "fiu": "numbers", "U": "words"}[kind])
        if finite and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ValueError(f"scores.npz: {name} holds NaN or infinite values")
        return a

    def increasing(name: str, a: np.ndarray, strictly: bool) -> None:
        d = np.diff(a)
        if np.any(d <= 0) if strictly else np.any(d < 0):
            raise ValueError(f"scores.npz: {name} does not increase")

    qt, rt = need("query_times", "iu", (None,)), need("reference_times", "iu", (None,))
    n_q, n_ref = len(qt), len(rt)
    if n_ref < 1:
        raise ValueError("scores.npz: no reference frames")
    increasing("query_times", qt, strictly=False)
    increasing("reference_times", rt, strictly=False)
    for name, n in (("query_source_index", n_q), ("reference_source_index", n_ref)):
        a = need(name, "iu", (n,), optional=True)
        if a is not None and (np.any(a < 0) or np.any(np.diff(a) <= 0)):
            raise ValueError(f"scores.npz: {name} is not increasing from 0")
    qf = need("query_features", "f", (n_q, None))
    need("reference_features", "f", (n_ref, qf.shape[1]))
    s = 0
    while f"scale{s}_reference_bounds" in z:
        rb, qb = need(f"scale{s}_reference_bounds", "iu", (None,)), need(f"scale{s}_query_bounds", "iu", (None,))
        for name, b, n in ((f"scale{s}_reference_bounds", rb, n_ref), (f"scale{s}_query_bounds", qb, n_q)):
            if len(b) < 1 or b[0] != 0 or b[-1] != n or np.any(np.diff(b) < 0):
                raise ValueError(f"scores.npz: {name} do not run from 0 to {n}")
        for name in ("P", "F"):
            need(f"scale{s}_{name}", "f", (len(rb) - 1, len(qb) - 1), optional=True)
        s += 1
    if s == 0:
        raise ValueError("scores.npz has no scales")
    for name in ("recogniser", "decision"):
        need(name, "U", (1,), optional=True)
    if "decision" in z and str(z["decision"][0]) not in DECISIONS:
        raise ValueError(f"scores.npz: decision {str(z['decision'][0])[:40]!r} is none of {', '.join(DECISIONS)}")
    length = need("sequence_length", "iu", (1,), optional=True)
    if length is not None and not 0 <= int(length[0]) <= MAX_SEQUENCE:
        raise ValueError(f"scores.npz: sequence_length {int(length[0])} is outside 0..{MAX_SEQUENCE}")
    cand = need("place_candidates", "iu", (n_q, None), optional=True)
    if cand is not None:
        if cand.shape[1] < 1 or np.any(cand < -1) or np.any(cand >= n_ref):
            raise ValueError(f"scores.npz: place_candidates name frames outside -1..{n_ref - 1}")
        conf = need("place_confidence", "f", (n_q,))
        most = most_confident(decision_of(z))
        if np.any(conf < 0) or np.any(conf > most):
            raise ValueError("scores.npz: place_confidence is " + ("negative" if most == np.inf else "outside 0..1"))
    finest = len(z[f"scale{s - 1}_query_bounds"]) - 1
    segments = len(z[f"scale{s - 1}_reference_bounds"]) - 1
    answer = need("multi_answer", "iu", (finest,), optional=True)
    if answer is not None:
        if np.any(answer < -1) or np.any(answer >= segments):
            raise ValueError(f"scores.npz: multi_answer names segments outside -1..{segments - 1}")
        need("multi_score", "f", (finest,))
    ranked = need("multi_ranked", "iu", (finest, None), optional=True)
    if ranked is not None:
        if np.any(ranked < -1) or np.any(ranked >= segments):
            raise ValueError(f"scores.npz: multi_ranked names segments outside -1..{segments - 1}")
        need("multi_ranked_score", "f", ranked.shape)
    if cand is None and answer is None:
        raise ValueError("scores.npz holds no answers (neither place_candidates nor multi_answer)")
    if "query_positions" in z and "reference_positions" in z:  # a fix may be missing: NaN, never infinite
        qp = need("query_positions", "f", (n_q, None), finite=False)
        need("reference_positions", "f", (n_ref, qp.shape[1]), finite=False)
        if qp.shape[1] not in (2, 3) or np.any(np.isinf(qp)) or np.any(np.isinf(z["reference_positions"])):
            raise ValueError("scores.npz: positions are not finite 2- or 3-column rows")
    for name, n in (("query_distances", n_q), ("reference_distances", n_ref)):
        d = need(name, "f", (n,), optional=True, finite=False)
        if d is not None and np.any(np.isinf(d)):
            raise ValueError(f"scores.npz: {name} holds infinite values")
