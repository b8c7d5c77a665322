"""BAIL, static version (paper Algorithm 1 with appendix B.3's clipping), and the algorithms that
share its steps (docs/design.md §4.2-§4.5): steps 1-4, the returns, the upper envelope, its
clipping value and the selection, are ``bail.selection.pipeline``; step 5, behavioural cloning on
the selected pairs (lines 8-10, Table 3), is :func:`imitation_program`.

The module registers BAIL (``bail``), BAIL-TD (``bail-td``, eq. 5), bail-weighted (§6's third
avenue) and the naive selections of §5.1 (``highest``, ``recent``), which share steps 1, 4 and 5.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bail.algos.registry import Algorithm, Paper, register, set_paper
from bail.config import check_minibatch
from bail.data import Batch
from bail.imitation import BCConfig, bc_program
from bail.loop import Program
from bail.memory import aligned_rows
from bail.nets import Policy
from bail.selection import pipeline
from bail.selection.pipeline import Selection, SelectionConfig

RULE_OF = {"bail": "border", "bail-td": "td", "bail-weighted": "weighted", "highest": "highest", "recent": "recent"}


# Step 5 -------------------------------------------------------------------------------------------

def imitation_program(config: Any, batch: Batch, act_low: np.ndarray, act_high: np.ndarray,
                      selection: Selection) -> Program:
    """Behavioural cloning (Table 3, ``config.bc``) on the selected pairs, drawn by their weights
    where the selection has them (bail-weighted)."""
    mask = selection.mask
    check_minibatch(int(mask.sum()), config.bc.batch_size, "bc.batch_size", f"{int(mask.sum())} pairs to imitate")
    weights = None if selection.weights is None else selection.weights[mask]
    return bc_program(aligned_rows(batch.observations, mask), aligned_rows(batch.actions, mask),
                      act_low, act_high, config.bc, weights)


# The algorithms -----------------------------------------------------------------------------------

RETURNS = ("selection.augment", "selection.gamma", "selection.horizon")  # what step 1 reads
TABLES = (("selection", SelectionConfig), ("bc", BCConfig))
ALIASES = (("fraction", "selection.fraction"), ("augment", "selection.augment"), ("clip", "selection.envelope.clip"),
           ("ensemble", "selection.envelope.ensemble"), ("ensemble-rule", "selection.envelope.ensemble_rule"),
           ("weight-beta", "selection.weight_beta"), ("weight-fraction", "selection.weight_fraction"))
SMALL_ENVELOPE = (("selection.envelope.hidden", ("32", "32")), ("selection.envelope.max_updates", ("60",)),
                  ("selection.envelope.patience_updates", ("40",)), ("selection.envelope.val_every", ("20",)))
SMALL = (*SMALL_ENVELOPE, ("bc.hidden", ("32", "32")))
# An ensemble of N envelopes costs about 0.8 N single-envelope runs (N = 5: 269-301 s against
# 59-84 s at 20 k updates in docs/results/beyond, where the envelope fit dominates).
ENSEMBLE_MEMBER_COST = 0.8


def envelope_cost(cost: float):
    """The cost per update of a run that fits the configured envelope ensemble, for a BC-like
    run's ``cost``."""
    return lambda config: cost * max(1.0, ENSEMBLE_MEMBER_COST * config.selection.envelope.ensemble)


def fit_for(config: Any, batch: Batch, progress: bool = False):
    """Steps 1-3 alone, as a run of ``config`` takes them: the envelope, its unclipped values V
    on the batch and the returns G (``bail envelope``)."""
    G = pipeline.batch_returns(batch, config.selection)
    envelope, V = pipeline.upper_envelope(batch, G, config.selection, seed=config.seed, progress=progress)
    return envelope, V, G


def _selecting(name: str, label: str, reads: tuple[str, ...], envelope: bool) -> Algorithm:
    def select_for(config, batch: Batch, progress: bool = False) -> Selection:
        kept = math.ceil(config.selection.fraction * len(batch))  # what eq. (4) and §5.1 keep
        if RULE_OF[name] in ("border", "highest", "recent"):
            check_minibatch(kept, config.bc.batch_size, "bc.batch_size",
                            f"{name} would keep {kept} of the batch's {len(batch)} pairs")
        return pipeline.select_pairs(batch, RULE_OF[name], config.selection, seed=config.seed, progress=progress)
    return register(Algorithm(name, label, TABLES, imitation_program, Policy, reads=(*reads, "bc"),
                              cost=envelope_cost(1.0) if envelope else 1.0, select=select_for,
                              envelope=fit_for if envelope else None, select_reads=(*reads, "bc.batch_size"),
                              aliases=tuple((a, p) for a, p in ALIASES if any(p.startswith(r) for r in reads)),
                              small=SMALL if envelope else SMALL[-1:]))


_selecting("bail", "BAIL", ("selection.fraction", *RETURNS, "selection.envelope"), envelope=True)
_selecting("bail-td", "BAIL-TD", (*RETURNS, "selection.td_x", "selection.envelope"), envelope=True)
_selecting("bail-weighted", "BAIL, weighted imitation",
           ("selection.fraction", *RETURNS, "selection.weight_beta", "selection.weight_fraction",
            "selection.weight_pool", "selection.envelope"), envelope=True)
_selecting("highest", "Highest returns", ("selection.fraction", *RETURNS), envelope=False)
_selecting("recent", "Recent data", ("selection.fraction",), envelope=False)

set_paper(Paper(
    table1=("bcq", "bc", "bail"), gain=("bail", "bcq"),
    figures=(("fig2_learning_curves.png", "Figure 2", ("bail", "bcq", "bc")),
             ("fig3_selection.png", "Figure 3: all selections keep 25 %", ("bail", "highest", "recent")),
             ("ablation_clipping.png", "Figure 5: clipping ablation", ("bail", "no-clip")),
             ("ablation_augmentation.png", "Figure 6: augmentation ablation", ("bail", "no-augment")),
             ("bail_td_vs_border.png", "Figure 4: BAIL-TD", ("bail", "bail-td")),
             ("learning_curves.png", None, None)),
    legends={"no-clip": "BAIL, no clipping", "no-augment": "BAIL, no augmentation"},
    baseline="bail", envelopes="bail"))
