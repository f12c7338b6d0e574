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
    fig, axes = plt.subplots(1, len(sweeps), figsize=(6 * len(sweeps), 5.4), squeeze=False)
    for ax, sweep in zip(axes[0], sweeps):
        for name, c in curves[sweep].items():
            style = {"linewidth": 2.4, "color": "black"} if name == "multi" else {"linewidth": 1.2}
            if not c.answered:  # a legal outcome (e.g. no coherent match anywhere): said, not drawn
                ax.plot([], [], label=f"{name} (no answer: recall 0)", linestyle=":", **style)
                continue
            ax.plot(np.r_[0.0, c.recall], np.r_[c.precision[:1], c.precision], drawstyle="steps-post",
                    label=name, **style)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"{sweep} sweep")
        ax.grid(alpha=0.3)
    # One legend below both panels: inside the axes it covers the curves it names.
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, max(1, len(labels))), fontsize=8, frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.04 + 0.035 * ((len(labels) + 3) // 4), 1, 1))
    return _png(fig)


def score_matrix(P: np.ndarray, segments: int) -> bytes:
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    im = ax.imshow(P, aspect="auto", origin="lower", cmap="viridis", interpolation="nearest")
    ax.set_xlabel("query segment j")
    ax.set_ylabel("reference segment (SVM) i")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # segments are whole numbers
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(f"P(i | j), {segments} segments per traverse")
    bar = fig.colorbar(im, ax=ax, fraction=0.046)
    bar.set_label("place recognition probability P(i | j)")
    fig.tight_layout()
    return _png(fig)


def ground_truth_plot(panels: dict[str, list[int | None]], truth: np.ndarray, title: str) -> bytes:
    """Per method, along the route: true positives (green circles) drawn over false positives (blue
    squares) at the answer, wrong answers' misses (small red stars at the true place) behind both, and
    "no coherent match" (grey crosses at the true place) with a marker of its own."""
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 5.0), squeeze=False)
    true_seg = np.array([np.nonzero(row)[0].mean() if row.any() else np.nan for row in truth])
    q = np.arange(len(truth))
    has_truth = truth.any(axis=1)
    for ax, (name, answers) in zip(axes[0], panels.items()):
        ax.plot(q, true_seg, color="0.75", linewidth=1, label="ground truth", zorder=1)
        a = np.array([np.nan if x is None else x for x in answers], dtype=float)
        ok = np.array([x is not None and bool(truth[i, x]) for i, x in enumerate(answers)], dtype=bool)
        wrong = np.array([x is not None and not truth[i, x] for i, x in enumerate(answers)], dtype=bool)
        none = np.array([x is None for x in answers], dtype=bool)
        ax.scatter(q[wrong & has_truth], true_seg[wrong & has_truth], s=10, marker="*", color="red", alpha=0.6,
                   label="false negative (true place)", zorder=2)
        ax.scatter(q[none & has_truth], true_seg[none & has_truth], s=22, marker="x", color="0.35",
                   label="no coherent match (true place)", zorder=3)
        ax.scatter(q[wrong], a[wrong], s=16, marker="s", color="tab:blue", label="false positive", zorder=4)
        ax.scatter(q[ok], a[ok], s=20, facecolors="none", edgecolors="green", linewidths=1.2,
                   label="true positive", zorder=5)
        ax.set_xlabel("query segment")
        ax.set_ylabel("reference segment")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(name)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _png(fig)
