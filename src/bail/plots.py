"""Figures drawn from run outputs (matplotlib, Agg backend, PNG), written atomically."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bail.errors import ConfigError  # noqa: E402
from bail.files import atomic_write, check_writable  # noqa: E402


def check_figure_path(path: str | Path) -> None:
    """Raise, before any work, unless a figure can be written at ``path``: ConfigError for a file
    extension matplotlib does not draw (none means PNG), WriteError for a place bail cannot write."""
    suffix = Path(path).suffix.lower().lstrip(".")
    formats = matplotlib.backend_bases.FigureCanvasBase.get_supported_filetypes()
    if suffix and suffix not in formats:
        raise ConfigError(f"{path}: unknown figure format '.{suffix}' (expected "
                          f"{', '.join('.' + f for f in sorted(formats))})")
    check_writable(path)


def plot_envelope(values: np.ndarray, returns: np.ndarray, clip: float | None, path: str | Path,
                  title: str = "Upper envelope") -> None:
    """Figure 1 of the paper: points sorted by V, returns G as dots, V as a line, C as a level."""
    order = np.argsort(values, kind="stable")
    x = np.arange(len(order))
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120, layout="constrained")
    ax.scatter(x, returns[order], s=1, alpha=0.3, color="tab:blue", label="return G", rasterized=True)
    ax.plot(x, values[order], color="tab:red", lw=1.5, label="upper envelope V")
    if clip is not None:
        ax.axhline(clip, color="black", ls="--", lw=1, label=f"clipping value C = {clip:.1f}")
    ax.set_xlabel("state index, sorted by V(s)")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend(loc="upper left", markerscale=8)
    _save(fig, path)


Curve = tuple[np.ndarray, np.ndarray, np.ndarray, int]  # updates, mean, std, colour index


def plot_curves(panels: dict[str, dict[str, Curve]],
                behaviour: dict[str, tuple[float, float] | None], path: str | Path, title: str,
                ylabel: str = "return") -> None:
    """Learning curves (paper Fig. 2–3): one panel per batch, for each algorithm its mean return
    over seeds against updates with a ±1 std band, and the final behaviour policy as a line with
    its ±1 std band; each panel's legend sits below it. ``panels[batch][label] = (updates, mean,
    std, colour index)``: an algorithm keeps its colour across the panels."""
    n = len(panels)
    cols = 2 if n == 4 else min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.6 * rows), dpi=110, squeeze=False,
                             layout="constrained")
    for ax, (batch, curves) in zip(axes.flat, panels.items()):
        handles, labels = [], []
        for algo, (x, mean, std, index) in curves.items():
            color = f"C{index}"
            line, = ax.plot(x, mean, color=color, lw=1.6)
            band = ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, lw=0)
            handles.append((line, band))
            labels.append(algo)
        final = behaviour.get(batch)
        if final is not None:
            m, s = final
            line = ax.axhline(m, color="black", ls="--", lw=1.2)
            band = ax.axhspan(m - s, m + s, color="black", alpha=0.08, lw=0)
            handles.append((line, band))
            labels.append("final behaviour policy ± std")
        ax.set_title(batch, fontsize=10)
        ax.set_xlabel("updates")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        # below the axes, so that it never covers a curve
        ax.legend(handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False,
                  ncol=1 if max(map(len, labels)) > 30 else 2)  # a long label (bail plot's run paths) a line each
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def tile_images(images: Mapping[str, str | Path], path: str | Path, title: str) -> None:
    """Several saved figures (e.g. each batch's Figure-1 envelope) side by side in one PNG,
    two per row, each under its key."""
    n = len(images)
    cols = min(n, 2)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(7 * cols, 4.6 * rows), dpi=110, squeeze=False,
                             layout="constrained")
    for ax, (name, image) in zip(axes.flat, images.items()):
        ax.imshow(plt.imread(image))
        ax.set_title(name, fontsize=10)
        ax.axis("off")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def _save(fig, path: str | Path) -> None:
    """Write ``fig`` atomically to ``path``, in the format its suffix names (PNG without one),
    cropped to what is drawn plus a margin, so that no title or legend touches the edges."""
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png",
                                                   bbox_inches="tight", pad_inches=0.2))
    finally:
        plt.close(fig)
