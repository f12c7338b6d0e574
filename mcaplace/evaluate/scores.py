"""What evaluation reads of a matches file: its scores.npz (written by mcaplace.io.scores), typed. numpy only."""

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
        n_q, n_ref = len(z["query_times"]), len(z["reference_times"])
        scales = []
        s = 0
        while f"scale{s}_reference_bounds" in z:
            rb = z[f"scale{s}_reference_bounds"]
            scales.append(ScaleScores(len(rb) - 1, z[f"scale{s}_query_bounds"], rb, z.get(f"scale{s}_P"),
                                      z.get(f"scale{s}_F")))
            s += 1
        recogniser = str(z["recogniser"][0]) if "recogniser" in z else "paper"
        # Files of mcaplace 0.2 name no rule: the paper's was verify, the others' the line search.
        decision = str(z["decision"][0]) if "decision" in z else "verify" if recogniser == "paper" else "sequence"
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
