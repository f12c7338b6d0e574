"""Pictures of an evaluation: PR curves, the score matrices (the paper's Figure 2), the ground-truth plot
along the route (Figure 10). Written as PNG bytes with matplotlib's Agg backend (no display needed)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mcaplace.evaluate.metrics import Curve  # noqa: E402


def _png(fig) -> bytes:
    buf = io.BytesIO()
    # No timestamps or software versions in the PNG: the same evaluation gives the same bytes.
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def pr_curves(curves: dict[str, dict[str, Curve]], title: str) -> bytes:
    """curves[sweep][method] -> one panel per sweep."""
    sweeps = list(curves)
    fig, axes = plt.subplots(1, len(sweeps), figsize=(6 * len(sweeps), 4.6), squeeze=False)
    for ax, sweep in zip(axes[0], sweeps):
        for name, c in curves[sweep].items():
            style = {"linewidth": 2.4, "color": "black"} if name == "multi" else {"linewidth": 1.2}
            ax.plot(np.r_[0.0, c.recall], np.r_[c.precision[:1], c.precision], drawstyle="steps-post",
                    label=name, **style)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"{sweep} sweep")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)


def score_matrix(P: np.ndarray, segments: int) -> bytes:
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    im = ax.imshow(P, aspect="auto", origin="lower", cmap="viridis", interpolation="nearest")
    ax.set_xlabel("query segment j")
    ax.set_ylabel("reference segment (SVM) i")
    ax.set_title(f"P(i | j), {segments} segments per traverse")
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    return _png(fig)


def ground_truth_plot(panels: dict[str, list[int | None]], truth: np.ndarray, title: str) -> bytes:
    """Per method: true positives (green circles), false positives (blue squares), misses (red stars at
    the true segment), against the ground-truth line, along the route."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.6), squeeze=False)
    true_seg = np.array([np.nonzero(row)[0].mean() if row.any() else np.nan for row in truth])
    q = np.arange(len(truth))
    for ax, (name, answers) in zip(axes[0], panels.items()):
        ax.plot(q, true_seg, color="0.7", linewidth=1, label="ground truth")
        a = np.array([np.nan if x is None else x for x in answers], dtype=float)
        ok = np.array([x is not None and truth[i, x] for i, x in enumerate(answers)])
        wrong = np.array([x is not None and not truth[i, x] for i, x in enumerate(answers)])
        miss = ~ok & truth.any(axis=1)
        ax.scatter(q[ok], a[ok], s=18, facecolors="none", edgecolors="green", label="true positive")
        ax.scatter(q[wrong], a[wrong], s=16, marker="s", color="tab:blue", label="false positive")
        ax.scatter(q[miss], true_seg[miss], s=26, marker="*", color="red", label="false negative")
        ax.set_xlabel("query segment")
        ax.set_ylabel("reference segment")
        ax.set_title(name)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)
