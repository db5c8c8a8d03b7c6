"""Per-frame curves of several solvers on one scene, and render grids."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = {"pcg": "black"}


def plot_curves(series, key, ylabel, path=None, title=None, logy=False, ax=None):
    """series: {label: list of metric rows}; one line per label of ``key`` against frame."""
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for label, rows in series.items():
        f = np.array([float(r["frame"]) for r in rows])
        y = np.array([float(r[key]) for r in rows])
        ax.plot(f, y, label=label, lw=1.6 if label == "pcg" else 1.2,
                color=COLORS.get(label), ls="--" if label == "pcg" else "-")
    ax.set_xlabel("frame")
    ax.set_ylabel(ylabel)
    if logy:
        ax.set_yscale("log")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if own:
        fig.tight_layout()
        if path:
            fig.savefig(path)
        return fig
    return ax


def render_grid(images, path, row_labels, col_labels, title=None):
    """images[r][c] (RGB float arrays) as one figure with labelled rows and columns."""
    nr, nc = len(images), max(len(r) for r in images)
    h, w, _ = images[0][0].shape
    fig, axes = plt.subplots(nr, nc, figsize=(nc * w / 140, nr * h / 140 + 0.4), dpi=140,
                             squeeze=False)
    for r in range(nr):
        for c in range(nc):
            ax = axes[r][c]
            ax.axis("off")
            if c < len(images[r]):
                ax.imshow(np.clip(images[r][c], 0, 1))
            if r == 0 and c < len(col_labels):
                ax.set_title(col_labels[c], fontsize=8)
            if c == 0:
                ax.text(-0.02, 0.5, row_labels[r], transform=ax.transAxes, rotation=90,
                        ha="right", va="center", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
