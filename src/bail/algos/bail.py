"""BAIL, static version (paper Algorithm 1 with appendix B.3's clipping), top to bottom in five
steps (docs/design.md §4.2-§4.5):

1. Monte-Carlo returns G of every pair (line 2, eq. 1) with the §4.1 augmentation:
   :func:`batch_returns`;
2. the upper envelope V of eq. (3) (lines 3-6), fitted with early stopping (§4.1):
   :func:`upper_envelope`;
3. its clipping value C (appendix B.3), part of the same fit;
4. the pairs whose return is near min(V, C) (line 7): the top p by G/V, eq. (4) (or eq. (5) for
   BAIL-TD, or weights for bail-weighted): :func:`select_pairs`;
5. behavioural cloning on them (lines 8-10, Table 3): :func:`imitation_program`.

``bail train``, ``bail envelope`` and ``bail select`` (:func:`selected_batch`) all run these steps.
The module registers BAIL (``bail``), BAIL-TD (``bail-td``, eq. 5), bail-weighted (§6's third
avenue) and the naive selections of §5.1 (``highest``, ``recent``), which share steps 1, 4 and 5.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

import bail
from bail.algos.registry import Algorithm, register
from bail.config import check_ranges
from bail.data import Batch
from bail.data.batch import KEYS
from bail.envelope import Envelope, EnvelopeConfig, EnvelopeEnsemble, fit_envelope
from bail.errors import ConfigError
from bail.imitation import BCConfig, bc_program, check_minibatch
from bail.loop import Program
from bail.memory import aligned_rows, release_freed_memory
from bail.nets import Policy
from bail.returns import mc_returns
from bail.selection import (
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

RULE_OF = {"bail": "border", "bail-td": "td", "bail-weighted": "weighted", "highest": "highest", "recent": "recent"}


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
    """Steps 1-4 for the selecting algorithm ``algo`` (a key of RULE_OF): the pairs to imitate."""
    rule = RULE_OF[algo]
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


# Step 5 -------------------------------------------------------------------------------------------

def imitation_program(config: Any, batch: Batch, act_low: np.ndarray, act_high: np.ndarray,
                      selection: Selection) -> Program:
    """Behavioural cloning (Table 3, ``config.bc``) on the selected pairs, drawn by their weights
    where the selection has them (bail-weighted)."""
    mask = selection.mask
    check_minibatch(int(mask.sum()), config.bc)
    weights = None if selection.weights is None else selection.weights[mask]
    return bc_program(aligned_rows(batch.observations, mask), aligned_rows(batch.actions, mask),
                      act_low, act_high, config.bc, weights)


# bail select --------------------------------------------------------------------------------------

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


# The algorithms -----------------------------------------------------------------------------------

RETURNS = ("selection.augment", "selection.gamma", "selection.horizon")  # what step 1 reads
TABLES = (("selection", SelectionConfig), ("bc", BCConfig))


def _selecting(name: str, label: str, reads: tuple[str, ...], envelope: bool) -> Algorithm:
    def select_for(config, batch: Batch, progress: bool = False) -> Selection:
        kept = math.ceil(config.selection.fraction * len(batch))  # what eq. (4) and §5.1 keep
        if RULE_OF[name] in ("border", "highest", "recent") and kept < config.bc.batch_size:
            raise ConfigError(f"{name} would keep {kept} of the batch's {len(batch)} pairs, fewer than a minibatch "
                              f"of {config.bc.batch_size} (bc.batch_size): a smaller minibatch, or more data")
        return select_pairs(batch, name, config.selection, seed=config.seed, progress=progress)
    return register(Algorithm(name, label, TABLES, imitation_program, Policy, reads=(*reads, "bc"),
                              select=select_for, envelope=envelope, select_reads=(*reads, "bc.batch_size")))


_selecting("bail", "BAIL", ("selection.fraction", *RETURNS, "selection.envelope"), envelope=True)
_selecting("bail-td", "BAIL-TD", (*RETURNS, "selection.td_x", "selection.envelope"), envelope=True)
_selecting("bail-weighted", "BAIL, weighted imitation",
           ("selection.fraction", *RETURNS, "selection.weight_beta", "selection.weight_fraction",
            "selection.weight_pool", "selection.envelope"), envelope=True)
_selecting("highest", "Highest returns", ("selection.fraction", *RETURNS), envelope=False)
_selecting("recent", "Recent data", ("selection.fraction",), envelope=False)
