"""Plain behavioural cloning on every pair of the batch: the paper's BC baseline (§5, Figure 2).

The imitation step of BAIL (``bail.imitation``; appendix B.2: BC's network, learning rate and
minibatch are Table 3's) without a selection, so that BC and BAIL differ only in the pairs they
imitate.
"""

from __future__ import annotations

import numpy as np

from bail.algos.registry import Algorithm, register
from bail.config import check_minibatch
from bail.data import Batch
from bail.imitation import BCConfig, bc_program
from bail.loop import Program
from bail.nets import Policy


def bc_on_batch(config, batch: Batch, act_low: np.ndarray, act_high: np.ndarray, selection: None) -> Program:
    """Behavioural cloning (``config.bc``) on all of ``batch``'s pairs."""
    check_minibatch(len(batch), config.bc.batch_size, "bc.batch_size", f"{len(batch)} pairs to imitate")
    return bc_program(batch.observations, batch.actions, act_low, act_high, config.bc)


register(Algorithm("bc", "BC", (("bc", BCConfig),), bc_on_batch, Policy, small=(("bc.hidden", ("32", "32")),)))
