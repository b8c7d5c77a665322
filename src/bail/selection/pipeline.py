"""BAIL's selection, paper Algorithm 1 lines 2-7 with appendix B.3's clipping, top to bottom in four
steps (docs/design.md §4.2-§4.4):

1. Monte-Carlo returns G of every pair (line 2, eq. 1) with the §4.1 augmentation:
   :func:`batch_returns`;
2. the upper envelope V of eq. (3) (lines 3-6), fitted with early stopping (§4.1):
   :func:`upper_envelope`;
3. its clipping value C (appendix B.3), part of the same fit;
4. the pairs whose return is near min(V, C) (line 7): the top p by G/V, eq. (4) (or eq. (5) for
   BAIL-TD, or weights for bail-weighted): :func:`select_pairs`.

Step 5, behavioural cloning on them (lines 8-10), and the algorithms that select this way are
registered in ``bail.algos.bail``. ``bail select`` writes the selected pairs (:func:`selected_batch`).
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

import bail
from bail.config import check_ranges
from bail.data import Batch
from bail.data.batch import KEYS
from bail.envelope import Envelope, EnvelopeConfig, EnvelopeEnsemble, fit_envelope
from bail.errors import ConfigError
from bail.memory import release_freed_memory
from bail.returns import AUGMENT_MODES, mc_returns
from bail.selection.rules import (
    beta_for_fraction,
    border_score,
    effective_fraction,
    imitation_weights,
    normalised_weights,
    select,
)


@dataclass(frozen=True)
class SelectionConfig:
    """Returns, envelope and best-action selection (Algorithm 1 lines 2-7, with B.3's clipping): ``[selection]``.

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
    augment: str = field(default="concat", metadata={"choices": AUGMENT_MODES})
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
    """The selected pairs and what produced them (a run resuming from its saved selection has the
    mask and weights only)."""

    mask: np.ndarray  # (m,) bool
    rule: str  # the bail.selection rule that made it
    returns: np.ndarray | None = None  # (m,) float64, G of eq. (1)
    envelope: Envelope | EnvelopeEnsemble | None = None  # None for selections that need no envelope
    values: np.ndarray | None = None  # (m,) unclipped V(s_i)
    weights: np.ndarray | None = None  # (m,) bail-weighted's sampling probabilities (0 outside the mask)
    beta: float | None = None  # the β of those weights


# Step 1 -------------------------------------------------------------------------------------------

def batch_returns(batch: Batch, cfg: SelectionConfig) -> np.ndarray:
    """G_i of eq. (1) with the configured augmentation (§4.1), inferred boundaries as timeouts."""
    timeouts = batch.episode_ends() & ~batch.terminals
    if not batch.timeouts[-1]:
        timeouts[-1] = False  # the buffer simply stops there: no evidence of a time limit
    return mc_returns(batch.rewards, batch.terminals, timeouts, gamma=cfg.gamma, horizon=cfg.horizon,
                      augment=cfg.augment, observations=batch.observations,
                      next_observations=batch.next_observations)


# Steps 2 and 3 ------------------------------------------------------------------------------------

def upper_envelope(batch: Batch, returns: np.ndarray, cfg: SelectionConfig, seed: int = 0,
                   progress: bool = False) -> tuple[Envelope | EnvelopeEnsemble, np.ndarray]:
    """The upper envelope of eq. (3) fitted to ``returns`` with early stopping, its clipping
    value C of appendix B.3 set (``envelope.clip``), and its unclipped values V on the batch.
    Warns, with the numbers, where the batch is far smaller than the paper's (1 M points, about a
    thousand episodes and more): the fit then runs, but the procedure was not made for it."""
    envelope = fit_envelope(batch.observations, returns, seed=seed, progress=progress, config=cfg.envelope)
    episodes = int(batch.episode_ends().sum())
    if len(batch) < SMALL_BATCH or episodes < FEW_EPISODES:
        warnings.warn(f"the upper envelope is fitted on {len(batch)} transitions of {episodes} episode(s); the "
                      f"paper's batches have 1 000 000 transitions, and below {SMALL_BATCH} transitions or "
                      f"{FEW_EPISODES} episodes its early stopping and clipping have little to work with",
                      stacklevel=2)
    assert envelope.fitted_values is not None  # fit_envelope sets the values of the fit's observations
    return envelope, envelope.fitted_values


SMALL_BATCH, FEW_EPISODES = 1_000, 5  # below these the envelope fit warns (our choice)


# Step 4 -------------------------------------------------------------------------------------------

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


PIPELINE_RULES = ("border", "td", "weighted", "highest", "recent")  # what select_pairs selects by


def select_pairs(batch: Batch, rule: str, cfg: SelectionConfig = SelectionConfig(), seed: int = 0,
                 progress: bool = False) -> Selection:
    """Steps 1-4 with the selection rule ``rule`` (one of PIPELINE_RULES: a rule of
    bail.selection.rules, or ``weighted`` for bail-weighted's weights): the pairs to imitate."""
    if rule not in PIPELINE_RULES:
        raise ConfigError(f"unknown selection rule {rule!r}; choose from {', '.join(PIPELINE_RULES)}")
    G = batch_returns(batch, cfg)
    release_freed_memory()  # the returns' temporaries, before the envelope fit's peak
    if rule in ("highest", "recent"):
        return Selection(select(rule, returns=G, fraction=cfg.fraction), rule, G)
    envelope, V = upper_envelope(batch, G, cfg, seed, progress)
    V_clipped = envelope.clipped(V)
    if rule == "weighted":
        weights, beta = pair_weights(border_score(G, V_clipped), cfg)
        release_freed_memory()
        return Selection(weights > 0, rule, G, envelope, V, weights, beta)
    if rule == "border":
        mask = select("border", returns=G, values=V_clipped, fraction=cfg.fraction)
    else:
        mask = select("td", values=V_clipped, rewards=batch.rewards,
                      next_values=envelope.clipped_values(batch.next_observations),
                      terminals=batch.terminals, gamma=cfg.gamma, x=cfg.td_x)
    release_freed_memory()  # the selection's temporaries, before the imitation step
    return Selection(mask, rule, G, envelope, V)


# Step 4's pairs as a batch (bail select) ------------------------------------------------------------

def selected_batch(batch: Batch, config: Any, selection: Selection, source: str | None = None
                   ) -> tuple[Batch, dict[str, np.ndarray]]:
    """The pairs ``selection`` kept of ``batch`` (``bail select``), in the batch's order with the
    D4RL keys, as a Batch (attrs: ``env_id``, ``source``, the source's ``source_attrs`` and the
    settings ``selection``), and the per-row arrays to store with them: ``returns`` (G of eq. 1),
    ``index`` (the row in the source batch), and where the selection has them ``values``
    (min(V, C), the clipped envelope it used) and ``weights`` (bail-weighted's sampling
    probabilities). Behavioural cloning on the file (``bail train --algo bc``) trains on exactly
    the pairs ``bail train --algo bail`` imitates, in the same order. The rows are not episodes:
    their ``terminals`` and ``timeouts`` are the source rows' flags.
    """
    index = np.flatnonzero(selection.mask)
    extra: dict[str, np.ndarray] = {"index": index.astype(np.int64)}
    if selection.returns is not None:
        extra = {"returns": selection.returns[index], **extra}
    tables = asdict(config.selection) if hasattr(config, "selection") else {  # an algorithm with its own
        k: v for k, v in asdict(config).items() if isinstance(v, dict)}  # selection settings: its tables
    settings = {"algo": config.algo, "rule": selection.rule, "seed": config.seed, "selected": len(index),
                "source_size": len(batch), "config": tables, "bail_version": bail.__version__}
    if selection.envelope is not None:
        assert selection.values is not None  # a selection with an envelope has its values
        extra["values"] = selection.envelope.clipped(selection.values)[index]
        settings["clip"] = selection.envelope.clip
    if selection.weights is not None:
        extra["weights"] = selection.weights[index]
        settings.update(weight_beta=selection.beta, effective_fraction=effective_fraction(selection.weights))
    attrs = {"env_id": batch.env_id, "source": source, "source_attrs": batch.attrs, "selection": settings}
    rows = Batch(**{key: getattr(batch, key)[index] for key in KEYS},
                 attrs={k: v for k, v in attrs.items() if v is not None})
    return rows, extra
