"""What bail's selection rules change on a real batch, against the rules they replaced.

    python bench/selection_rules.py [DATASET] [--seed 0]

Fits the envelope as ``bail train --algo bail`` does (default settings, DATASET default: the
shipped batch) and prints:

- the clipping value C of appendix B.3 (``bail.envelope.clip_value``) and the value the earlier
  block rule gave (windows of W points cut from the top, C = min V when every window passed);
- the number of points with min(V, C) ≤ 0, where the selection measures the gap relative to
  |V| (``bail.selection.border_score``);
- how many of the selected pairs differ from two other ways of ordering them: the earlier rule
  (G and V shifted by 1 − min V when some V ≤ 0) and the authors' plain G/V.
"""

from __future__ import annotations

import math

import numpy as np

from bail.cli import Parser
from bail.data import prepare_batch
from bail.envelope import clip_value, clip_window, fit_envelope
from bail.selection import select
from bail.selection.pipeline import SelectionConfig, batch_returns


def block_clip(V: np.ndarray, G: np.ndarray, window: int) -> float:
    """The clipping rule bail used before (for comparison only)."""
    order = np.argsort(V, kind="stable")
    below = (V > G)[order]
    lowest = len(V)
    for top in range(len(V), 0, -window):
        if not below[max(0, top - window):top].all():
            break
        lowest = max(0, top - window)
    return float(V[order[min(lowest, len(V) - 1)]])


def top_k(score: np.ndarray, fraction: float) -> np.ndarray:
    mask = np.zeros(len(score), bool)
    mask[np.argsort(-score, kind="stable")[:math.ceil(fraction * len(score))]] = True
    return mask


def main() -> None:
    parser = Parser(prog="selection_rules", description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    batch, env_id, _, _ = prepare_batch(args.dataset, None)
    cfg = SelectionConfig()
    G = batch_returns(batch, cfg)
    env = fit_envelope(batch.observations, G, seed=args.seed, config=cfg.envelope)
    V = env.fitted_values
    W = clip_window(len(G), cfg.envelope.clip_window)
    C, C_old = clip_value(V, G, W), block_clip(V, G, W)
    Vc = np.minimum(V, C)
    ours = select("border", returns=G, values=Vc, fraction=cfg.fraction)
    shift = 1.0 - Vc.min() if Vc.min() <= 0 else 0.0
    shifted = top_k((G + shift) / (Vc + shift), cfg.fraction)
    with np.errstate(divide="ignore", invalid="ignore"):
        direct = top_k(np.nan_to_num(G / Vc, nan=-np.inf), cfg.fraction)
    k = int(ours.sum())
    print(f"{env_id}: {len(G)} transitions, returns {G.min():.1f} .. {G.max():.1f}; "
          f"envelope best at update {env.best_update} of {env.history[-1]['updates']}")
    print(f"clipping value C = {C:.3f} (earlier block rule: {C_old:.3f}; max V {V.max():.3f}, W = {W})")
    print(f"points with min(V, C) <= 0: {int(np.sum(Vc <= 0))} of {len(G)}; selected: {k}")
    print(f"selected pairs that differ from the shift rule: {int(np.sum(ours & ~shifted))} of {k}")
    print(f"selected pairs that differ from plain G/V (the authors'): {int(np.sum(ours & ~direct))} of {k}")


if __name__ == "__main__":
    main()
