"""Precision-recall by the paper's rank sweep and by the threshold sweep, and the figures drawn from them.

A method's output for each query is a ranked list of (reference segment, score), possibly empty (no
coherent match). `truth` is (S_query, S_ref) boolean; queries with no true segment are left out of recall's
denominator. AUC is the average precision: sum over the sweep of (R_k - R_{k-1}) * P_k, from recall 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Curve:
    precision: np.ndarray
    recall: np.ndarray
    thresholds: np.ndarray   # rank k (rank sweep) or score (threshold sweep) of each point

    @classmethod
    def no_answer(cls) -> "Curve":
        """A method that answered nothing: one point at recall 0 (precision 1 by convention, nothing wrong)."""
        return cls(np.array([1.0]), np.array([0.0]), np.array([np.inf]))

    @property
    def answered(self) -> bool:
        return bool(np.isfinite(self.thresholds).any())


def _correct(ranked: list[list[tuple[int, float]]], truth: np.ndarray) -> list[np.ndarray]:
    return [np.array([bool(truth[q, r]) for r, _ in lst], dtype=bool) for q, lst in enumerate(ranked)]


def rank_sweep(ranked: list[list[tuple[int, float]]], truth: np.ndarray) -> Curve:
    """Include every query's rank-1 answer, then rank 2, ... (paper section 5.1)."""
    has_truth = truth.any(axis=1)
    n_true = max(int(has_truth.sum()), 1)
    correct = _correct(ranked, truth)
    depth = max([len(c) for c in correct] + [0])
    if depth == 0:
        return Curve.no_answer()
    P, R, K = [], [], []
    included = hits = 0
    found = np.zeros(len(ranked), dtype=bool)
    for k in range(depth):
        for q, c in enumerate(correct):
            if k < len(c):
                included += 1
                if c[k]:
                    hits += 1
                    found[q] = True
        P.append(hits / included if included else 1.0)
        R.append(found[has_truth].sum() / n_true)
        K.append(k + 1)
    return Curve(np.array(P), np.array(R), np.array(K, dtype=float))


def threshold_sweep(ranked: list[list[tuple[int, float]]], truth: np.ndarray) -> Curve:
    """Accept each query's best answer when its score is at least t, for every distinct score t."""
    has_truth = truth.any(axis=1)
    n_true = max(int(has_truth.sum()), 1)
    best = [(q, lst[0][1], bool(truth[q, lst[0][0]])) for q, lst in enumerate(ranked) if lst]
    if not best:
        return Curve.no_answer()
    scores = np.array([b[1] for b in best])
    ok = np.array([b[2] for b in best])
    order = np.argsort(-scores, kind="stable")
    scores, ok = scores[order], ok[order]
    hits, included = np.cumsum(ok), np.arange(1, len(ok) + 1)
    last = np.r_[scores[1:] != scores[:-1], True]  # one point per distinct score (ties enter together)
    return Curve(hits[last] / included[last], hits[last] / n_true, scores[last])


def recall_at_100_precision(curve: Curve) -> float:
    perfect = curve.precision >= 1.0 - 1e-12
    return float(curve.recall[perfect].max()) if perfect.any() else 0.0


def average_precision(curve: Curve) -> float:
    r = np.concatenate([[0.0], curve.recall])
    return float(np.sum(np.diff(r) * curve.precision))


def best_f1(curve: Curve) -> float:
    p, r = curve.precision, curve.recall
    f = np.where(p + r > 0, 2 * p * r / np.where(p + r > 0, p + r, 1), 0.0)
    return float(f.max()) if len(f) else 0.0


def recall_at(ranked: list[list[tuple[int, float]]], truth: np.ndarray, n: int) -> float:
    """Fraction of queries with a true segment that have one among their first n answers."""
    has_truth = truth.any(axis=1)
    hits = [any(truth[q, r] for r, _ in lst[:n]) for q, lst in enumerate(ranked) if has_truth[q]]
    return float(np.mean(hits)) if hits else 0.0


def figures(ranked: list[list[tuple[int, float]]], truth: np.ndarray, sweep: str) -> tuple[dict, Curve]:
    curve = rank_sweep(ranked, truth) if sweep == "rank" else threshold_sweep(ranked, truth)
    return {
        "recall_at_100p": recall_at_100_precision(curve), "auc": average_precision(curve),
        "recall_at_1": recall_at(ranked, truth, 1), "recall_at_5": recall_at(ranked, truth, 5),
        "recall_at_10": recall_at(ranked, truth, 10), "best_f1": best_f1(curve),
        "no_match_fraction": float(np.mean([len(lst) == 0 for lst in ranked])) if ranked else 0.0,
        "sweep": sweep,
    }, curve
