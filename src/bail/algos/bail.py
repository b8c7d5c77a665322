"""BAIL, static version (paper Algorithm 1): returns → upper envelope → best-action selection.

Step 4 of the algorithm, behavioural cloning on the selected pairs, is ``bail.imitation.train_bc``.
The naive selections of §5.1 (``highest``, ``recent``) and plain BC (``all``) share this entry
point so that every imitation baseline sees the same data path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bail.config import check_ranges
from bail.data import Batch
from bail.envelope import Envelope, EnvelopeConfig, EnvelopeEnsemble, fit_envelope
from bail.memory import release_freed_memory
from bail.returns import mc_returns
from bail.selection import (
    beta_for_fraction,
    border_score,
    imitation_weights,
    normalised_weights,
    select,
)

# Command-line algorithm name → selection rule (docs/design.md §4.4).
SELECTION_OF = {"bail": "border", "bail-td": "td", "bc": "all", "highest": "highest", "recent": "recent",
                "bail-weighted": "weighted"}


@dataclass(frozen=True)
class SelectionConfig:
    """Returns, envelope and best-action selection (Algorithm 1, steps 1-3): ``[selection]``.

    Attributes:
        fraction: selected fraction p, paper §4.2 ("p = 25") and Table 3
        augment: §4.1 augmentation: concat | wrap | none
        gamma: discount γ, paper Table 2
        horizon: H, where the augmented sum stops (§4.1: "when the discounting reduces the
            contribution of the rewards to a negligible amount"; 1000 terms, 0.99¹⁰⁰⁰ ≈ 4e-5, is our choice)
        td_x: x of BAIL-TD, eq. (5), paper Table 3
        weight_beta: bail-weighted (paper §6, third avenue; bail.selection.imitation_weights): β of
            the weights exp(min(G/V − 1, 0)/β); none: set from weight_fraction
        weight_fraction: bail-weighted's target effective fraction (Σw)²/(m·Σw²) that sets β; none:
            p (fraction), so that p keeps its meaning: as many effective pairs as BAIL imitates; our choice
        weight_pool: bail-weighted imitates the top weight_pool of the pairs by G/V, weighted (1:
            all pairs); our choice
        envelope: the upper envelope's settings (EnvelopeConfig)
    """

    fraction: float = 0.25
    augment: str = "concat"
    gamma: float = 0.99
    horizon: int = 1000
    td_x: float = 0.96
    weight_beta: float | None = None
    weight_fraction: float | None = None
    weight_pool: float = 1.0
    envelope: EnvelopeConfig = EnvelopeConfig()

    def __post_init__(self) -> None:
        check_ranges(self, "selection.", positive=("horizon", "weight_beta"),
                     unit=("fraction", "gamma", "td_x", "weight_fraction", "weight_pool"))


@dataclass
class Selection:
    """The selected pairs and what produced them."""

    mask: np.ndarray  # (m,) bool
    returns: np.ndarray  # (m,) float64, G of eq. (1)
    envelope: Envelope | EnvelopeEnsemble | None  # None for selections that need no envelope
    values: np.ndarray | None  # (m,) unclipped V(s_i)
    weights: np.ndarray | None = None  # (m,) bail-weighted's sampling probabilities (0 outside the mask)
    beta: float | None = None  # the β of those weights


def batch_returns(batch: Batch, cfg: SelectionConfig) -> np.ndarray:
    """Step 1: G_i of eq. (1) with the configured augmentation, inferred boundaries as timeouts."""
    timeouts = batch.episode_ends() & ~batch.terminals
    if not batch.timeouts[-1]:
        timeouts[-1] = False  # the buffer simply stops there: no evidence of a time limit
    return mc_returns(batch.rewards, batch.terminals, timeouts, gamma=cfg.gamma, horizon=cfg.horizon,
                      augment=cfg.augment, observations=batch.observations,
                      next_observations=batch.next_observations)


def pair_weights(score: np.ndarray, cfg: SelectionConfig) -> tuple[np.ndarray, float]:
    """bail-weighted's sampling probabilities over the batch and their β (paper §6, third avenue).

    The pool is the top ``weight_pool`` of the pairs by the score (all of them by default);
    within it the weights are :func:`bail.selection.imitation_weights`, normalised to sum 1,
    with β = ``weight_beta`` or else the β at which their effective fraction of the whole batch
    is ``weight_fraction`` (default p): :func:`bail.selection.beta_for_fraction`.
    """
    target = cfg.fraction if cfg.weight_fraction is None else cfg.weight_fraction
    pool = select("highest", returns=score, fraction=cfg.weight_pool)  # the top ⌈pool·m⌉ by score
    beta = cfg.weight_beta if cfg.weight_beta is not None else beta_for_fraction(score[pool], target, len(score))
    weights = np.zeros(len(score))
    weights[pool] = normalised_weights(imitation_weights(score[pool], beta))
    return weights, beta


def select_pairs(batch: Batch, algo: str, cfg: SelectionConfig = SelectionConfig(), seed: int = 0,
                 progress: bool = False) -> Selection:
    """Steps 1–3 of Algorithm 1 for ``algo`` in SELECTION_OF; returns the selection mask."""
    rule = SELECTION_OF[algo]
    G = batch_returns(batch, cfg)
    release_freed_memory()  # the returns' temporaries, before the envelope fit's peak
    if rule not in ("border", "td", "weighted"):
        return Selection(select(rule, returns=G, fraction=cfg.fraction), G, None, None)
    # Step 2: the upper envelope of eq. (3), fitted with early stopping, clipped by appendix B.3.
    envelope = fit_envelope(batch.observations, G, seed=seed, progress=progress, config=cfg.envelope)
    V = envelope.fitted_values
    assert V is not None  # fit_envelope sets the values of the fit's observations
    V_clipped = envelope.clipped(V)
    # Step 3: keep the pairs near the envelope, eq. (4) or (5), or weigh them by closeness.
    if rule == "weighted":
        weights, beta = pair_weights(border_score(G, V_clipped), cfg)
        release_freed_memory()
        return Selection(weights > 0, G, envelope, V, weights, beta)
    if rule == "border":
        mask = select("border", returns=G, values=V_clipped, fraction=cfg.fraction)
    else:
        mask = select("td", values=V_clipped, rewards=batch.rewards,
                      next_values=envelope.clipped_values(batch.next_observations),
                      terminals=batch.terminals, gamma=cfg.gamma, x=cfg.td_x)
    release_freed_memory()  # the selection's temporaries, before the imitation step
    return Selection(mask, G, envelope, V)
