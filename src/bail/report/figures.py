"""The figures of ``bail report`` and ``bail plot``: learning curves per batch (the paper's Figures
2-6 and every column's) and each batch's upper envelope (Figure 1)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from bail.algos.registry import algorithm, names, paper
from bail.envs import D4RL_REF_SCORES, normalized_score, reference_scores
from bail.errors import ConfigError
from bail.plots import Curve, plot_curves, tile_images
from bail.report.runs import read_evaluations, setting_labels
from bail.report.stats import behaviour_stats
from bail.report.tables import Layout


def legend(name: str) -> str:
    """The legend of a variant or algorithm name: the paper's variants' own (``Paper.legends``),
    an algorithm's registered label, else the name."""
    if name in paper().legends:
        return paper().legends[name]
    return algorithm(name).label if name in names() else name


def learning_curves(lay: Layout, out: Path) -> list[Path]:
    """The learning-curve figures (``Paper.figures``): per batch, each compared column's mean ±
    std over seeds; returns the files written."""
    written = []
    final_behaviour = {b: behaviour_stats([lay.batches[b]]) if b in lay.batches else None for b in lay.batch_names}
    for name, paper_figure, compared in paper().figures:
        present = [a for a in compared or lay.algos if any(r.algo == a for r in lay.runs)]
        if not present or (compared is not None and len(present) < 2):
            continue
        panels = {}
        for b in lay.batch_names:
            curves = {}
            for a in present:
                group = lay.of_batch(b, a)
                n = min((len(r.returns) for r in group), default=0)
                if n:
                    y = np.stack([r.returns[:n] for r in group])
                    # the every-method figure names its curves as the tables name their columns
                    label = f"{legend(a) if compared else a} ({len(group)} seed{'s' if len(group) > 1 else ''})"
                    curves[label] = (group[0].updates[:n], y.mean(0), y.std(0), present.index(a))
            if curves:
                panels[b] = curves
        title = (f"{' vs '.join(legend(a) for a in present)} (paper {paper_figure}); mean ± std over seeds"
                 if paper_figure else "Every method's learning curves; mean ± std over seeds")
        plot_curves(panels, final_behaviour, out / name, title)
        written.append(out / name)
    return written


def envelopes(lay: Layout, out: Path) -> list[Path]:
    """Figure 1: the upper envelope of each batch, from the first seed of the column that draws it
    (``Paper.envelopes``), and all of them tiled; returns the files written."""
    written, found = [], {}
    for b in lay.batch_names:
        group = sorted(lay.of_batch(b, paper().envelopes), key=lambda r: r.seed)
        src = group[0].path / "envelope.png" if group else None
        if src is not None and src.is_file():
            shutil.copyfile(src, out / f"envelope_{b}.png")
            written.append(out / f"envelope_{b}.png")
            found[b] = src
    if len(found) > 1:
        tile_images(found, out / "fig1_envelopes.png",
                    "Upper envelopes with their clipping values (paper Figure 1), each batch's first BAIL seed")
        written.append(out / "fig1_envelopes.png")
    return written


def plot_runs(run_dirs: list[str | Path], path: str | Path, normalised: bool = False) -> Path:
    """``bail plot``: the learning curves of run directories, one panel per batch and a curve, in
    a colour of its own, per setting: runs that differ only in their seed are drawn together as
    their mean ± std over seeds, each curve named by :func:`setting_labels` (a lone run also by
    its directory). ``normalised`` draws D4RL-normalised scores. Returns the PNG's path; raises
    ConfigError for a directory that is not a run or has no evaluation yet, for a seed given twice,
    and with ``normalised`` for an environment without reference scores."""
    read = []
    for d in map(Path, run_dirs):
        config, updates, returns = read_evaluations(d)
        if not isinstance(config, dict) or "algo" not in config:
            raise ConfigError(f"{d}: not a readable run directory (config.json names no algo)")
        if not len(updates):
            raise ConfigError(f"{d}: no evaluated updates to plot yet")
        if normalised:
            env_id = config.get("resolved_env_id")
            if reference_scores(env_id) is None:
                raise ConfigError(f"{d}: --normalised needs D4RL's reference scores, which "
                                  f"{env_id or 'a run without an environment'} does not have (they exist for "
                                  f"{', '.join(D4RL_REF_SCORES)})")
            returns = np.array([normalized_score(env_id, float(r)) for r in returns])
        read.append((d, config, updates, returns))
    groups: dict[tuple[str, str], list[tuple[Path, dict, np.ndarray, np.ndarray]]] = {}
    for run, label in zip(read, setting_labels([(d, c) for d, c, *_ in read], legend)):
        dataset = Path(str(run[1].get("resolved_dataset") or "batch")).stem
        groups.setdefault((f"{dataset} ({run[1].get('resolved_env_id') or 'no env'})", label), []).append(run)
    panels: dict[str, dict[str, Curve]] = {}
    colours: dict[str, int] = {}
    for (batch, label), group in groups.items():
        d, _, updates, _ = group[0]
        n = min(len(g[3]) for g in group)
        y = np.stack([g[3][:n] for g in group])
        name = f"{label} ({len(group)} seeds)" if len(group) > 1 else f"{label}: {d}"
        panels.setdefault(batch, {})[name] = (updates[:n], y.mean(0), y.std(0), colours.setdefault(label, len(colours)))
    path = Path(path)
    together = any(len(g) > 1 for g in groups.values())
    what = "normalised score" if normalised else "return"
    plot_curves(panels, {}, path, f"Learning curves: {what} at each evaluation"
                + (" (mean ± std over seeds)" if together else ""), ylabel=what)
    return path
