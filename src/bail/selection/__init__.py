"""The selection of the pairs to imitate: the rules (eq. 4, eq. 5, §5.1's naive ones, the weights
of weighted imitation) and the pipeline that computes them from a batch (Algorithm 1 lines 2-7)."""

from bail.selection.pipeline import (
    Selection,
    SelectionConfig,
    batch_returns,
    select_pairs,
    selected_batch,
    upper_envelope,
)
from bail.selection.rules import (
    RULES,
    beta_for_fraction,
    border_score,
    effective_fraction,
    imitation_weights,
    normalised_weights,
    select,
)

__all__ = ["RULES", "Selection", "SelectionConfig", "batch_returns", "beta_for_fraction", "border_score",
           "effective_fraction", "imitation_weights", "normalised_weights", "select", "select_pairs",
           "selected_batch", "upper_envelope"]
