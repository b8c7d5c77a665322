"""``bail select``: the pairs a selection rule keeps, written as a dataset (issue 13, item 4).

The selected rows go out in the batch's order with the D4RL keys, so any imitation-learning
library can train on them, plus per-row arrays ``returns`` (G of eq. 1), ``values`` (min(V, C),
the clipped envelope the selection used; rules with an envelope only), ``weights`` (bail-weighted's
sampling probabilities, summing to 1 over the rows) and ``index`` (the row in the source batch),
and the selection's settings as the attribute ``selection``. Behavioural cloning on the file
(``bail train --algo bc``) trains on exactly the pairs ``bail train --algo bail`` imitates, in the
same order, so with the same seed it gives the same policy. The rows are not episodes: their
``terminals`` and ``timeouts`` are the source rows' flags.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

import bail
from bail.algos.bail import SELECTION_OF, SelectionConfig, select_pairs
from bail.data import Batch
from bail.data.batch import KEYS
from bail.errors import ConfigError
from bail.selection import effective_fraction

SELECT_ALGOS = ("bail", "bail-td", "highest", "recent", "bail-weighted")


def selected_batch(batch: Batch, algo: str, cfg: SelectionConfig = SelectionConfig(), seed: int = 0,
                   progress: bool = False, source: str | None = None
                   ) -> tuple[Batch, dict[str, np.ndarray]]:
    """The selected rows of ``batch`` as a Batch (attrs: ``env_id``, ``source``, the source's
    ``source_attrs`` and the settings ``selection``) and the extra arrays to store with them."""
    if algo not in SELECT_ALGOS:
        raise ConfigError(f"unknown selection algorithm {algo!r}; choose from {', '.join(SELECT_ALGOS)}")
    sel = select_pairs(batch, algo, cfg, seed=seed, progress=progress)
    index = np.flatnonzero(sel.mask)
    extra = {"returns": sel.returns[index], "index": index.astype(np.int64)}
    settings = {"algo": algo, "rule": SELECTION_OF[algo], "seed": seed, "selected": len(index),
                "source_size": len(batch), "config": asdict(cfg), "bail_version": bail.__version__}
    if sel.envelope is not None:
        assert sel.values is not None  # a selection with an envelope has its values
        extra["values"] = sel.envelope.clipped(sel.values)[index]
        settings["clip"] = sel.envelope.clip
    if sel.weights is not None:
        extra["weights"] = sel.weights[index]
        settings.update(weight_beta=sel.beta, effective_fraction=effective_fraction(sel.weights))
    attrs = {"env_id": batch.env_id, "source": source, "source_attrs": batch.attrs, "selection": settings}
    rows = Batch(**{key: getattr(batch, key)[index] for key in KEYS},
                 attrs={k: v for k, v in attrs.items() if v is not None})
    return rows, extra
