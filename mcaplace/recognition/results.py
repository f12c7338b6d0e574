"""What matching gives: a MatchResult for a whole query, a FrameMatch for one frame, and the PlaceMatch
message of a frame. numpy only."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcaplace.recognition.model import PlaceModel
from mcaplace.recognition.recogniser import Recognition
from mcaplace.recognition.segmentation import segment_of_frames
from mcaplace.recognition.verification import Hypothesis


@dataclass
class MatchResult:
    query_bounds: list[np.ndarray]        # per scale, coarse to fine
    frame_segment: np.ndarray             # (n,) finest query segment of each frame
    features: np.ndarray                  # (n, k) the query's scaled features
    place_frame: np.ndarray               # (n,) int64 reference frame recognised, -1 = none
    confidence: np.ndarray                # (n,) how sure (the threshold sweep's score)
    answer: np.ndarray                    # (n,) int64 finest reference segment holding the place, -1 = none
    score: np.ndarray                     # (n,) the answer's summed score (verify) or sequence score
    agreement: np.ndarray                 # (n,) int64 scales whose best candidates overlap the answer
    candidates: np.ndarray                # (n, k) int64 places ranked best first (-1 padded): recall@k
    scale_candidates: list[list[list[tuple[int, float]]]]  # per scale, per frame: [(segment, score)] best first
    P: list[np.ndarray] = field(default_factory=list)      # verify: per scale (S_ref, S_query) distributions
    F: list[np.ndarray] = field(default_factory=list)      # verify: per scale firing scores
    hypotheses: list[Hypothesis] = field(default_factory=list)  # verify: per finest query segment
    not_on_route: np.ndarray | None = None  # filter: (n,) probability that the frame's place is not on the route
    motion: str = ""                        # filter: distance, time or frames
    online: bool = False                    # filter: each answer from that frame and the ones before it
    direction: np.ndarray | None = None     # filters: (n,) int64 direction of travel at the place (1, -1; 0 none)
    held: np.ndarray | None = None          # filters: (n,) int64 place hypotheses held

    @property
    def coherent(self) -> np.ndarray:
        return self.place_frame >= 0


    def frame(self, i: int, query_segments: list[np.ndarray]) -> "FrameMatch":
        """Query frame i's match (`query_segments[s]`: the query segment of every frame at scale s)."""
        return FrameMatch(i, int(self.place_frame[i]), int(self.answer[i]), int(self.frame_segment[i]),
                          float(self.confidence[i]), float(self.score[i]), int(self.agreement[i]),
                          None if self.hypotheses else self.candidates[i],
                          None if self.not_on_route is None else float(self.not_on_route[i]),
                          [cands[i] for cands in self.scale_candidates], [int(qs[i]) for qs in query_segments],
                          None if self.direction is None else int(self.direction[i]),
                          None if self.held is None else int(self.held[i]))


@dataclass
class FrameMatch:
    """One query frame's match: what its mcaplace.PlaceMatch message says (`place_match`)."""

    index: int
    place: int                        # reference frame, -1 = none
    answer: int                       # finest reference segment holding the place, -1 = none
    query_segment: int                # finest query segment of the frame
    confidence: float
    score: float
    agreement: int                    # scales whose best candidates overlap the answer
    candidates: np.ndarray | None     # (k,) places ranked best first (None: the paper's verification)
    not_on_route: float | None        # the place filter's probability of "not on this route"
    scale_candidates: list[list[tuple[int, float]]]  # per scale: [(segment, score)] best first
    query_segments: list[int]         # per scale: the query segment of the frame
    direction: int | None = None      # the filters: direction of travel at the place (1, -1; 0 none)
    held: int | None = None           # the filters: place hypotheses held


def place_match(model: PlaceModel, f: FrameMatch) -> dict:
    """The mcaplace.PlaceMatch message of a frame's match (version 2: -1 where there is no value)."""
    fine = model.arrays[-1]
    place, answer = f.place, f.answer
    msg = {"frame_index": f.index, "query_segment": f.query_segment, "answer": answer,
           "coherent": int(place >= 0), "place_frame": place,
           "place_time_ns": int(model.reference_times[place]) if place >= 0 else 0,
           "confidence": round(f.confidence, 9), "score": round(f.score, 9),
           **({"not_on_route": round(f.not_on_route, 9)} if f.not_on_route is not None else {}),
           **({"direction": f.direction} if f.direction is not None else {}),
           **({"hypotheses": f.held} if f.held is not None else {}),
           **({"place_candidates": [int(c) for c in f.candidates]} if f.candidates is not None else {}),
           "scales_in_agreement": f.agreement, "answer_first_frame": -1, "answer_last_frame": -1,
           "answer_start_time_ns": 0, "answer_end_time_ns": 0,
           "scales": [{"segments": a.n_segments, "query_segment": qs, "k": len(cands), "best": cands[0][0],
                       "candidates": [{"segment": c, "score": round(v, 9)} for c, v in cands]}
                      for a, qs, cands in zip(model.arrays, f.query_segments, f.scale_candidates)]}
    if answer >= 0:
        first, last = int(fine.bounds[answer]), int(fine.bounds[answer + 1]) - 1
        msg.update(answer_first_frame=first, answer_last_frame=last,
                   answer_start_time_ns=int(model.reference_times[first]),
                   answer_end_time_ns=int(model.reference_times[last]))
    if place >= 0 and model.reference_positions is not None:
        pos = model.reference_positions[place]
        if model.reference.position_kind == "gps":
            msg.update(place_latitude=float(pos[0]), place_longitude=float(pos[1]))
        else:
            msg.update(place_x=float(pos[0]), place_y=float(pos[1]), place_z=float(pos[2]))
    return msg


def overlaps(arrays, s: int, segment: np.ndarray, answer: np.ndarray) -> np.ndarray:
    """Whether scale s's segment overlaps the finest reference segment `answer` (elementwise)."""
    b, fine = arrays[s].bounds, arrays[-1].bounds
    ok = (segment >= 0) & (answer >= 0)
    sa, an = np.where(ok, segment, 0), np.where(ok, answer, 0)
    return ok & (np.maximum(b[sa], fine[an]) < np.minimum(b[sa + 1], fine[an + 1]))


def sequenced(model, bounds, segs, rec: Recognition, Q) -> MatchResult:
    """The MatchResult of a recognition by fused evidence (the query cut into `bounds`, `segs` per scale)."""
    fine_r = model.arrays[-1].bounds
    n_ref = len(model.reference_times)
    answer = np.where(rec.place >= 0, segment_of_frames(fine_r, n_ref)[np.maximum(rec.place, 0)], -1)
    agreement = sum(overlaps(model.arrays, s, rec.scale_segments[s][:, 0], answer).astype(np.int64)
                    for s in range(len(model.arrays)))
    scale_candidates = [[list(zip(map(int, seg_row), map(float, score_row)))
                         for seg_row, score_row in zip(rec.scale_segments[s], rec.scale_scores[s])]
                        for s in range(len(model.arrays))]
    return MatchResult(bounds, segs[-1], Q, rec.place, rec.confidence, answer.astype(np.int64), rec.score,
                       np.asarray(agreement, np.int64), rec.candidates, scale_candidates, not_on_route=rec.elsewhere,
                       motion=rec.motion, direction=rec.direction, held=rec.held)
