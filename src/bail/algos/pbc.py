"""%BC: behavioural cloning on the transitions of the best episodes, the "Percentile Behavior
Cloning" baseline of Chen et al. 2021 (*Decision Transformer*) and CORL's ``any_percent_bc`` (10 %BC).

The episode-level sibling of §5.1's ``highest`` (the top 25 % of *pairs* by their return G): the
batch is cut into episodes at their ends (terminals, timeouts and inferred boundaries, as
everywhere in bail), each episode is scored by its undiscounted return, and the top ⌈x·E⌉ of the
E episodes (at least one; ties keep the earlier episode) give their every transition to BAIL's
imitation step (Table 3's BC, ``[bc]``), so that %BC and BAIL differ only in the pairs they
imitate. CORL's %BC keeps ⌊x·E⌋ episodes and trains its own 256-256 network: ours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bail.algos.bail import imitation_program
from bail.algos.registry import Algorithm, register
from bail.config import check_minibatch, check_ranges
from bail.data import Batch
from bail.imitation import BCConfig
from bail.nets import Policy
from bail.selection.pipeline import Selection


@dataclass(frozen=True)
class PBCConfig:
    """%BC's selection (``[pbc]``).

    Attributes:
        fraction: x, the fraction of the episodes kept, best first; CORL's 10 %BC (0.1)
    """

    fraction: float = 0.1

    def __post_init__(self) -> None:
        check_ranges(self, "pbc.", unit=("fraction",))


def best_episodes(batch: Batch, fraction: float) -> np.ndarray:
    """The mask of the transitions of the top ⌈fraction·E⌉ episodes by undiscounted return."""
    episode, returns = batch.episode_returns()
    keep = np.argsort(-returns, kind="stable")[:max(1, math.ceil(fraction * len(returns)))]
    return np.isin(episode, keep)


def _select(config, batch: Batch, progress: bool = False) -> Selection:
    mask = best_episodes(batch, config.pbc.fraction)
    check_minibatch(int(mask.sum()), config.bc.batch_size, "bc.batch_size",
                    f"pbc keeps {int(mask.sum())} of the batch's {len(batch)} pairs",
                    "a larger pbc.fraction, a smaller minibatch, or more data")
    return Selection(mask, "episodes")


register(Algorithm("pbc", "%BC", (("pbc", PBCConfig), ("bc", BCConfig)), imitation_program, Policy,
                   select=_select, select_reads=("pbc", "bc.batch_size"), small=(("bc.hidden", ("32", "32")),)))
