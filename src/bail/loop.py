"""The training loop every offline algorithm shares (docs/design.md §3).

An algorithm is a :class:`Program`: pure ``init`` and ``run`` functions over a state pytree, the
device arrays it trains on, and an ``export`` to a NumPy policy. :func:`run_program` runs it as
jitted ``lax.scan`` stretches between evaluations — no Python per update, no host↔device copies —
and hands the caller a resumable host snapshot after every stretch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bail.errors import CheckpointError
from bail.seeds import training_keys


@dataclass(frozen=True)
class Program:
    """One algorithm's pure functions.

    ``init(key) -> state``; ``run(state, key, *data, n) -> (state, {loss name: mean over the n
    updates})`` as one ``lax.scan`` (``n`` is static); ``export(state)`` is the policy as NumPy
    weights, callable on a batch of observations and with ``save(path, metadata)``. The data are
    ``run``'s arguments, never closed-over constants (XLA would copy those into the program).
    ``others`` are further exports of the same state, by name (an averaged actor), which every
    evaluation evaluates and the run saves beside the policy.
    """

    init: Callable[[jax.Array], Any]
    run: Callable[..., tuple[Any, dict[str, jax.Array]]]
    export: Callable[[Any], Any]
    data: tuple[jax.Array, ...]
    losses: tuple[str, ...]  # the names of run's losses, in metrics.csv order
    others: dict[str, Callable[[Any], Any]] = field(default_factory=dict)


@dataclass
class TrainState:
    """A host copy of everything a run needs to continue: the update count, the PRNG key and
    the leaves of the state pytree. Saved as safetensors by the run directory."""

    update: int
    key: np.ndarray
    leaves: list[np.ndarray]

    def tensors(self) -> dict[str, np.ndarray]:
        """The state as flat named arrays, for a safetensors checkpoint."""
        out = {f"leaf/{i}": np.asarray(v) for i, v in enumerate(self.leaves)}
        out.update(update=np.asarray([self.update], np.int64), key=np.asarray(self.key))
        return out

    @classmethod
    def from_tensors(cls, tensors: dict[str, np.ndarray]) -> TrainState:
        """The state stored by :meth:`tensors`."""
        n = sum(k.startswith("leaf/") for k in tensors)
        return cls(int(tensors["update"][0]), tensors["key"], [tensors[f"leaf/{i}"] for i in range(n)])


OnEval = Callable[..., None]  # (update, policy, losses, state, **others)


def run_program(program: Program, updates: int, eval_every: int, seed: int = 0,
                on_eval: OnEval | None = None, resume: TrainState | None = None):
    """Run ``updates`` updates of ``program`` and return its exported final policy.

    Every ``eval_every`` updates (and after the last) ``on_eval(update, policy, losses, state,
    **others)`` is called with the exported policy, the mean losses of the stretch, the run's state
    and, by name, the program's other exports (none when it has none);
    ``resume`` continues from such a state and gives bit-for-bit the run that was not interrupted.
    """
    run = jax.jit(program.run, static_argnames="n")
    init_key, key = training_keys(seed)
    state = program.init(init_key)
    done = 0
    if resume is not None:
        leaves, treedef = jax.tree.flatten(state)
        # safetensors stores 0-d arrays (Adam's step count) as shape (1,): compare sizes, reshape.
        if [np.size(v) for v in resume.leaves] != [v.size for v in leaves]:
            raise CheckpointError("saved training state does not match this run's networks")
        state = jax.tree.unflatten(treedef, [jnp.asarray(v, t.dtype).reshape(t.shape)
                                             for v, t in zip(resume.leaves, leaves)])
        key, done = jnp.asarray(resume.key), resume.update
    while done < updates:
        n = min(eval_every - done % eval_every, updates - done)
        key, k = jax.random.split(key)
        state, losses = run(state, k, *program.data, n=n)
        done += n
        if on_eval is not None:
            snapshot = TrainState(done, np.asarray(key), [np.asarray(v) for v in jax.tree.leaves(state)])
            others = {name: export(state) for name, export in program.others.items()}
            on_eval(done, program.export(state), {k: float(v) for k, v in losses.items()}, snapshot, **others)
    return program.export(state)
