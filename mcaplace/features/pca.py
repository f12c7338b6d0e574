"""PCA fitted on the reference traverse and applied unchanged to the query.

Randomized SVD (Halko et al.) finds the leading subspace of thousands of frames in a fraction of a second;
with enough power iterations it is the same subspace as the exact SVD (tests check the principal angles).
A variance fraction needs the total variance, which is the squared Frobenius norm: no full SVD needed.
"""

from __future__ import annotations

import numpy as np


class PCA:
    """`n_components`: an int (a fixed number, the paper's 38 for raw pixels) or a float in (0, 1) (the
    fraction of variance to keep, e.g. 0.90)."""

    def __init__(self, n_components: int | float = 38, seed: int = 0, n_iter: int = 7):
        if isinstance(n_components, bool) or not isinstance(n_components, (int, float, np.integer, np.floating)):
            raise ValueError(f"n_components must be an int or a variance fraction, got {n_components!r}")
        if isinstance(n_components, (float, np.floating)) and not 0 < n_components < 1:
            if float(n_components).is_integer() and n_components >= 1:
                n_components = int(n_components)
            else:
                raise ValueError(f"a variance fraction must be in (0, 1), got {n_components}")
        if isinstance(n_components, (int, np.integer)) and n_components < 1:
            raise ValueError(f"n_components must be at least 1, got {n_components}")
        self.n_components, self.seed, self.n_iter = n_components, seed, n_iter

    def fit(self, X: np.ndarray) -> "PCA":
        # One float64 copy, centred in place (not a copy and a centred copy and their squares: at 10,000
        # raw frames each is 0.25 GB).
        Xc = np.array(X, dtype=np.float64)
        n, d = Xc.shape
        if n < 2:
            raise ValueError(f"PCA needs at least 2 frames, got {n}")
        self.mean_ = Xc.mean(axis=0)
        Xc -= self.mean_
        total = float(np.einsum("ij,ij->", Xc, Xc) / (n - 1))
        limit = min(n - 1, d)
        if isinstance(self.n_components, (int, np.integer)):
            k = min(int(self.n_components), limit)
            U, S, Vt = self._svd(Xc, k)
        else:
            k_try = min(limit, 64)
            while True:
                U, S, Vt = self._svd(Xc, k_try)
                ratio = np.cumsum(S**2 / (n - 1)) / total if total > 0 else np.ones(len(S))
                if ratio[-1] >= self.n_components or k_try == limit:
                    k = min(int(np.searchsorted(ratio, self.n_components)) + 1, len(S))
                    break
                k_try = min(limit, k_try * 2)
            U, S, Vt = U[:, :k], S[:k], Vt[:k]
        self.components_ = Vt.astype(np.float64)
        self.explained_variance_ = S**2 / (n - 1)
        self.total_variance_ = total
        self.explained_variance_ratio_ = self.explained_variance_ / total if total > 0 else np.zeros(len(S))
        return self

    def _svd(self, Xc: np.ndarray, k: int):
        # Imported here: loading a model (match, info, locate) needs no scikit-learn, whose import is 1.4 s.
        from sklearn.utils.extmath import randomized_svd, svd_flip

        if k >= min(Xc.shape) // 2:  # a large share of the spectrum: the exact SVD is as fast
            U, S, Vt = np.linalg.svd(Xc, full_matrices=False)
            U, S, Vt = U[:, :k], S[:k], Vt[:k]
        else:
            U, S, Vt = randomized_svd(Xc, k, n_iter=self.n_iter, n_oversamples=max(10, k // 2),
                                      random_state=self.seed)
        U, Vt = svd_flip(U, Vt)  # deterministic signs
        return U, S, Vt

    def transform(self, X: np.ndarray, chunk: int = 10_000) -> np.ndarray:
        """Projections, float32; long inputs in chunks (the float64 copy of 30,000 raw frames is 0.7 GB)."""
        if len(X) <= chunk:
            return ((np.asarray(X, dtype=np.float64) - self.mean_) @ self.components_.T).astype(np.float32)
        return np.concatenate([self.transform(X[s:s + chunk], chunk) for s in range(0, len(X), chunk)])

    # -- plain arrays for the model file ---------------------------------------------------------------
    def to_arrays(self, prefix: str = "pca_") -> dict[str, np.ndarray]:
        return {f"{prefix}mean": self.mean_, f"{prefix}components": self.components_,
                f"{prefix}explained_variance": self.explained_variance_,
                f"{prefix}total_variance": np.array([self.total_variance_])}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "pca_") -> "PCA":
        pca = cls(int(arrays[f"{prefix}components"].shape[0]))
        pca.mean_ = arrays[f"{prefix}mean"]
        pca.components_ = arrays[f"{prefix}components"]
        pca.explained_variance_ = arrays[f"{prefix}explained_variance"]
        pca.total_variance_ = float(arrays[f"{prefix}total_variance"][0])
        pca.explained_variance_ratio_ = pca.explained_variance_ / pca.total_variance_ if pca.total_variance_ > 0 else 0 * pca.explained_variance_
        return pca
