"""Candidate places: the reference frames most like a query frame, from a nearest-neighbour index (FAISS).
numpy and faiss only.

The index holds the reference's scaled features, centred on their mean and normalised (the cosine of the
centred features: a query's appearance is matched to the reference's moments first, mcaplace.recognition.
tracker.Adaptation). A route of up to `EXACT_UP_TO` frames is searched exactly (`IndexFlatIP`); a longer one
by an inverted file (`IndexIVFFlat`: about sqrt(n) lists from k-means, `PROBES` of them searched), so that a
look-up costs about sqrt(n) comparisons instead of n.

FAISS (faiss-cpu) is Meta's similarity-search library, kept up on PyPI for every platform mcaplace runs on;
its inverted file is the standard way to cut a linear scan. What the model stores is plain arrays, never
FAISS's own file format: the k-means centroids and each frame's list (`to_arrays`). Loading rebuilds the index
from them and the reference features (`from_arrays`: each frame is added to its list as stored, no search),
which takes a second for a million frames.
"""

from __future__ import annotations

import numpy as np

EXACT_UP_TO = 8192  # frames searched exactly; beyond, an inverted file
PROBES = 16         # lists searched per look-up
TRAIN_PER_LIST = 64  # k-means sample: frames per list (FAISS's default is 256; 64 keeps a million frames quick)


def unit(X: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Rows centred on `centre` and normalised: what the index holds and is asked."""
    Y = np.asarray(X, np.float32) - np.asarray(centre, np.float32)[None, :]
    norm = np.linalg.norm(Y, axis=1, keepdims=True)
    return np.ascontiguousarray(Y / np.maximum(norm, 1e-12), np.float32)


def lists_for(n: int) -> int:
    """The inverted file's lists for a route of n frames (0: searched exactly)."""
    return 0 if n <= EXACT_UP_TO else int(min(4096, round(np.sqrt(n))))


class CandidateIndex:
    """Nearest reference frames by cosine of the centred features."""

    def __init__(self, X: np.ndarray, centroids: np.ndarray | None = None, lists: np.ndarray | None = None):
        import faiss

        self.centre = np.asarray(X, np.float64).mean(axis=0)
        Y = unit(X, self.centre)
        n, d = Y.shape
        self.n = n
        if centroids is None:
            self.index = faiss.IndexFlatIP(d)
            self.index.add(Y)
            self.centroids = np.zeros((0, d), np.float32)
            self.lists = np.zeros(0, np.int64)
        else:
            from faiss.contrib.ivf_tools import add_preassigned

            quantizer = faiss.IndexFlatIP(d)
            quantizer.add(np.ascontiguousarray(centroids, np.float32))
            self.index = faiss.IndexIVFFlat(quantizer, d, len(centroids), faiss.METRIC_INNER_PRODUCT)
            self.index.is_trained = True
            add_preassigned(self.index, Y, np.ascontiguousarray(lists, np.int64), np.arange(n, dtype=np.int64))
            self.index.nprobe = min(PROBES, len(centroids))
            self.quantizer = quantizer  # FAISS does not own it: keep it alive as long as the index
            self.centroids, self.lists = np.asarray(centroids, np.float32), np.asarray(lists, np.int64)

    @classmethod
    def build(cls, X: np.ndarray, seed: int) -> "CandidateIndex":
        """The index of a reference (k-means for a long one, seeded and in one thread: the same lists
        whatever the machine)."""
        import faiss

        n, d = X.shape
        nlist = lists_for(n)
        if nlist == 0:
            return cls(X)
        Y = unit(X, np.asarray(X, np.float64).mean(axis=0))
        threads = faiss.omp_get_max_threads()
        faiss.omp_set_num_threads(1)
        try:
            km = faiss.Kmeans(d, nlist, niter=10, seed=int(seed) % (2**31), spherical=True,
                              max_points_per_centroid=TRAIN_PER_LIST, verbose=False)
            km.train(Y)
            _, lists = km.index.search(Y, 1)
        finally:
            faiss.omp_set_num_threads(threads)
        return cls(X, km.centroids, lists[:, 0].astype(np.int64))

    def describe(self) -> str:
        """Which index this is, for the log."""
        if len(self.centroids) == 0:
            return f"FAISS exact search (IndexFlatIP) over {self.n} frames"
        return (f"FAISS inverted file (IndexIVFFlat) over {self.n} frames, {len(self.centroids)} lists, "
                f"{self.index.nprobe} searched")

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"index_centroids": self.centroids, "index_lists": self.lists}

    @classmethod
    def from_arrays(cls, X: np.ndarray, arrays: dict[str, np.ndarray]) -> "CandidateIndex":
        centroids = arrays["index_centroids"]
        return cls(X) if len(centroids) == 0 else cls(X, centroids, arrays["index_lists"])

    def search(self, Q: np.ndarray, k: int) -> np.ndarray:
        """(n, k) the k nearest reference frames of each (adapted, scaled) query frame, best first (-1 where
        the index holds fewer)."""
        _, ids = self.index.search(unit(np.atleast_2d(Q), self.centre), int(min(k, self.n)))
        if ids.shape[1] < k:
            ids = np.pad(ids, ((0, 0), (0, k - ids.shape[1])), constant_values=-1)
        return ids.astype(np.int64)

