"""Figures drawn from run outputs (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_envelope(values: np.ndarray, returns: np.ndarray, clip: float | None, path: str | Path,
                  title: str = "Upper envelope") -> None:
    """Figure 1 of the paper: points sorted by V, returns G as dots, V as a line, C as a level."""
    order = np.argsort(values, kind="stable")
    x = np.arange(len(order))
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    ax.scatter(x, returns[order], s=1, alpha=0.3, color="tab:blue", label="return G", rasterized=True)
    ax.plot(x, values[order], color="tab:red", lw=1.5, label="upper envelope V")
    if clip is not None:
        ax.axhline(clip, color="black", ls="--", lw=1, label=f"clipping value C = {clip:.1f}")
    ax.set_xlabel("state index, sorted by V(s)")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend(loc="upper left", markerscale=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
