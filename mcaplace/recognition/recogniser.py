"""The default recogniser: the SVM arrays' evidence for every query frame, made comparable, fused across
scales and with the features' own distances, then the sequence search. numpy only.

For query frame t and reference frame r:
1. every SVM's decision value on t, standardised over the whole query (an SVM that fires for every query
   frame, as summer SVMs do on winter, says nothing; one that fires for few says much);
2. per scale, the evidence of r is that of the SVM of the segment holding r; the scales are summed on the
   finest grid (frames) with weights inversely proportional to their segment size (a fine segment says
   where, a coarse one only roughly where), each scale's column standardised first;
3. plus the contrast-enhanced feature distance (SeqSLAM's local contrast) with its column standardised,
   the SVM evidence at `svm_weight` of it;
4. `decide` "filter" (the default): the place filter over the sum (mcaplace.recognition.place_filter),
   driven by the distance travelled or the frames' own change, online or smoothed; the place is the
   likeliest reference frame or "not on this route" (-1), the confidence the probability of the place;
   `decide` "sequence" (`--decision lines`): the straight-line sequence search of `length` frames
   (mcaplace.recognition.sequence); the place is the best reference frame, the confidence its margin to
   the best place farther than `margin_window` frames.

The query is processed in blocks of frames (with the context the lines need), so that memory is bounded by
a block times the reference, whatever the query's length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcaplace.determinism import one_blas_thread
from mcaplace.recognition import place_filter
from mcaplace.recognition.motion import SPEEDS, choose_motion, motion, visual_progress
from mcaplace.recognisers import Fusion, SequenceConf
from mcaplace.recognition.segmentation import segment_of_frames
from mcaplace.recognition.sequence import local_contrast, search, standardise_columns
from mcaplace.recognition.svm_array import SVMArray, squared_distances

BLOCK_CELLS = 1 << 21  # query frames x reference frames per block: a block's matrices stay in tens of MB
PER_SCALE = 5  # candidates per scale kept for the match messages
MIN_QUERY = 30  # query frames below which each SVM is standardised by its decisions on the reference


@dataclass
class Recognition:
    place: np.ndarray                  # (n,) int64 reference frame recognised
    confidence: np.ndarray             # (n,) margin of the place's sequence score over the next distinct place
    score: np.ndarray                  # (n,) the place's sequence score
    candidates: np.ndarray             # (n, k) int64 the best distinct places, best first
    scale_segments: list[np.ndarray] = field(default_factory=list)  # per scale (n, 5): best segments of frame t alone
    scale_scores: list[np.ndarray] = field(default_factory=list)    # per scale (n, 5): their standardised decisions
    elsewhere: np.ndarray | None = None  # (n,) the filter's probability of "not on this route"
    motion: str = ""                     # the filter's motion: distance, time or frames
    direction: np.ndarray | None = None  # (n,) int64 the filters' direction of travel at the place (1, -1; 0 none)
    held: np.ndarray | None = None       # (n,) int64 the filters' place hypotheses held


class _Decisions:
    """All SVMs of all scales on a block of query frames: one kernel against the reference frames (all SVMs
    share one gamma) times each scale's sparse dual weights; else each array's own decision()."""

    def __init__(self, arrays: list[SVMArray], reference: np.ndarray):
        self.arrays, self.reference = arrays, np.asarray(reference, np.float64)
        gammas = np.unique(np.concatenate([a.gamma for a in arrays]))
        self.gamma = float(gammas[0]) if len(gammas) == 1 else None
        self.weights = [a.weights(len(reference)) for a in arrays] if self.gamma is not None else None

    def __call__(self, Q: np.ndarray, d2: np.ndarray) -> list[np.ndarray]:
        if self.gamma is None:
            return [a.decision(Q) for a in self.arrays]
        K = np.exp(-self.gamma * d2)
        return [np.asarray(W.T.dot(K.T).T) + a.intercept[None, :] for W, a in zip(self.weights, self.arrays)]


class FusedEvidence:
    """The fused evidence of query frames (steps 1-3 above): `evidence(lo, hi)` gives the (n_ref, hi - lo)
    evidence columns of query frames lo..hi-1, higher = more alike, each column of about unit spread. The
    SVMs' statistics over the whole query are gathered once, when it is made (pass 1); each call also
    records every scale's best segments of those frames alone, for the match messages."""

    def __init__(self, arrays: list[SVMArray], reference: np.ndarray, Q: np.ndarray, seq: SequenceConf,
                 block: int | None = None):
        self.n, self.n_ref = len(Q), len(reference)
        self.block = block or int(np.clip(BLOCK_CELLS // max(self.n_ref, 1), 32, 512))
        self._parts(arrays, reference, seq)
        self.Q = np.asarray(Q, np.float64)
        # Pass 1: each SVM's mean and spread of decisions over the whole query; a query of a few frames (as
        # `mcaplace locate` gives) says too little of them, and the reference's own decisions stand in.
        self.mean, self.spread = self._statistics(self.Q if self.n >= MIN_QUERY else self.X)
        self.scale_segments = [np.empty((self.n, PER_SCALE), np.int64) for _ in arrays]
        self.scale_scores = [np.empty((self.n, PER_SCALE)) for _ in arrays]

    def _parts(self, arrays: list[SVMArray], reference: np.ndarray, seq: SequenceConf) -> None:
        self.decide = _Decisions(arrays, reference)
        self.X = np.asarray(reference, np.float64)
        self.frame_seg = [segment_of_frames(a.bounds, self.n_ref) for a in arrays]
        self.weights = np.array([a.n_segments for a in arrays], np.float64) / arrays[-1].n_segments  # 1 / size
        self.contrast_window, self.svm_weight = int(seq.contrast_window), np.float32(seq.svm_weight)

    def _sums(self, sample: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per scale, each SVM's sum and sum of squares of decisions over the frames `sample`."""
        total = [np.zeros(a.n_segments) for a in self.decide.arrays]
        square = [np.zeros(a.n_segments) for a in self.decide.arrays]
        for start in range(0, len(sample), self.block):
            Qb = sample[start:start + self.block]
            for s, d in enumerate(self.decide(Qb, squared_distances(Qb, self.X))):
                total[s] += d.sum(axis=0)
                square[s] += (d * d).sum(axis=0)
        return total, square

    def _statistics(self, sample: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        total, square = self._sums(sample)
        mean = [t / len(sample) for t in total]
        return mean, [_spread(q / len(sample) - m * m) for q, m in zip(square, mean)]

    def _fuse(self, Qb: np.ndarray, decisions: list[np.ndarray], d2: np.ndarray, mean, spread):
        """The evidence columns of the frames Qb, each SVM's decisions standardised by `mean` and `spread`
        (per scale, per SVM; or per frame and SVM); and per scale each frame's best segments and scores."""
        distance = standardise_columns(local_contrast(-np.sqrt(d2).T, self.contrast_window))
        svm = np.zeros((self.n_ref, len(Qb)), np.float64)
        tops = []
        for s, d in enumerate(decisions):
            z = (d - mean[s]) / spread[s]                               # (frames, S_s): each SVM across the query
            svm += self.weights[s] * standardise_columns(z[:, self.frame_seg[s]].T)
            top = np.argsort(-z, axis=1, kind="stable")[:, :PER_SCALE]
            tops.append((top, np.take_along_axis(z, top, axis=1)))
        return distance + self.svm_weight * standardise_columns(svm), tops

    def __call__(self, lo: int, hi: int) -> np.ndarray:
        Qb = self.Q[lo:hi]
        d2 = squared_distances(Qb, self.X)
        evidence, tops = self._fuse(Qb, self.decide(Qb, d2), d2, self.mean, self.spread)
        for s, (top, score) in enumerate(tops):
            self.scale_segments[s][lo:hi], self.scale_scores[s][lo:hi] = top, score
        return evidence


def _spread(variance: np.ndarray) -> np.ndarray:
    spread = np.sqrt(np.maximum(variance, 0.0))
    return np.where(spread > 1e-12, spread, 1.0)


class OnlineEvidence(FusedEvidence):
    """The fused evidence of one query frame at a time (`frame(q)`, frames in order), each SVM standardised
    by its decisions on the query's frames so far, that one included: an SVM that fires for every query
    frame says nothing, online too. Nothing of a later frame is used. (Measured on the bundled sample,
    winter against summer, R@1 at +-2 frames: 0.97 so, 0.94 with the whole query's statistics, 0.91 and
    0.85 with the SVMs weighted in over the first 30 frames or not at all; the reference's own statistics
    as a prior sent the first frames astray: a summer SVM's decisions on winter frames are shifted by an
    amount of its own.)"""

    def __init__(self, arrays: list[SVMArray], reference: np.ndarray, seq: SequenceConf):
        self.n_ref = len(reference)
        self._parts(arrays, reference, seq)
        self.total = [np.zeros(a.n_segments) for a in arrays]
        self.square = [np.zeros(a.n_segments) for a in arrays]
        self.count = 0

    def frame(self, q: np.ndarray) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """The (n_ref,) evidence column of query frame q (its scaled features), and per scale its best
        segments and their standardised decisions."""
        Qb = np.asarray(q, np.float64)[None, :]
        d2 = squared_distances(Qb, self.X)
        decisions = self.decide(Qb, d2)
        self.count += 1
        for s, d in enumerate(decisions):
            self.total[s] += d[0]
            self.square[s] += d[0] * d[0]
        mean = [t / self.count for t in self.total]
        spread = [_spread(q2 / self.count - m * m) for q2, m in zip(self.square, mean)]
        evidence, tops = self._fuse(Qb, decisions, d2, mean, spread)
        return evidence[:, 0], [(top[0], score[0]) for top, score in tops]


@one_blas_thread
def recognise(arrays: list[SVMArray], reference: np.ndarray, Q: np.ndarray, conf: Fusion,
              block: int | None = None) -> Recognition:
    """Places for every query frame (Q: the query's scaled features, reference: the reference's)."""
    seq = conf.sequence
    evidence = FusedEvidence(arrays, reference, Q, seq, block)
    places, values, confidence = search(evidence, evidence.n, seq.length, tuple(seq.velocities), seq.candidates,
                                        seq.margin_window, evidence.block, evidence.n_ref)
    return Recognition(places[:, 0].copy(), confidence, values[:, 0].copy(), places,
                       scale_segments=evidence.scale_segments, scale_scores=evidence.scale_scores)


@dataclass
class Traverses:
    """What the filter's motion reads of both traverses: times (ns) and distances (m, or None)."""

    query_times: np.ndarray
    query_distances: np.ndarray | None
    reference_times: np.ndarray
    reference_distances: np.ndarray | None


@one_blas_thread
def filter_places(arrays: list[SVMArray], reference: np.ndarray, Q: np.ndarray, conf: Fusion,
                  traverses: Traverses, motion_kind: str | None = None, block: int | None = None) -> Recognition:
    """Places for every query frame by the place filter, smoothed over the whole query (forward-backward;
    online, frame by frame: mcaplace.recognition.online)."""
    kind = choose_motion(motion_kind or conf.filter.motion,
                         traverses.query_distances is not None and traverses.reference_distances is not None)
    evidence = FusedEvidence(arrays, reference, Q, conf.sequence, block)
    ref_progress, _ = visual_progress(reference)
    progress, _ = visual_progress(Q)
    move = motion(kind, SPEEDS[kind], traverses.query_times, traverses.reference_times,
                  traverses.query_distances, traverses.reference_distances, progress, ref_progress)
    pf = place_filter.PlaceFilter(evidence.n_ref, move, conf.filter, conf.sequence.candidates,
                                  conf.sequence.margin_window)
    # A frame that did not change (a stop, a repeated frame) says nothing new: its evidence counts for what changed.
    out = pf.run(evidence, evidence.n, False, novelty=progress)
    places = np.where(out.place[:, None] >= 0, out.places, -1)
    return Recognition(out.place, out.confidence, out.posterior[:, 0].copy(), places, evidence.scale_segments,
                       evidence.scale_scores, out.elsewhere, kind, (out.place >= 0).astype(np.int64),
                       np.full(len(out.place), evidence.n_ref, np.int64))
