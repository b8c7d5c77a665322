"""The envelope fits kept in bail's cache (bail.cache): a fit of the same states, returns,
settings, seed, code and host is loaded instead of fitted again, with the same bits."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import warnings
from dataclasses import asdict
from pathlib import Path

import jax
import numpy as np
import optax

from bail import __version__, cache
from bail.envelope.model import Envelope, EnvelopeConfig
from bail.errors import BailError
from bail.host import host
from bail.nets import flatten_params, unflatten_params

# The fit's source as imported (not as the files on disk may read later): a key of the cache.
FIT_CODE = hashlib.sha256(b"".join(Path(str(importlib.util.find_spec(m).origin)).read_bytes()  # type: ignore[union-attr]
                                   for m in ("bail.envelope.model", "bail.envelope.fit", "bail.nets",
                                             "bail.seeds"))).hexdigest()
# What the fit does not read: C and the combination of members are computed after it.
AFTER_FIT = ("clip", "clip_window", "ensemble_rule")


def fit_inputs(cfg: EnvelopeConfig, seed: int) -> dict:
    """Everything besides the states and returns that a fit's bits depend on: its settings, the
    seed, the code of the fit and the numerical libraries, the devices and the host (bail.host:
    XLA's CPU code differs with the instruction set, its reductions with the thread count)."""
    return {"fit": {k: v for k, v in asdict(cfg).items() if k not in AFTER_FIT}, "seed": seed,
            "code": FIT_CODE, "bail": __version__, "jax": jax.__version__, "numpy": np.__version__,
            "optax": optax.__version__, "devices": [str(d) for d in jax.devices()], **host()}


def keep_fit(key: str, members: list[Envelope], done: int, budget: int) -> None:
    """Store a fit's members in the cache (bail.cache) under ``key``."""
    tensors = {"obs_mean": members[0].obs_mean, "obs_std": members[0].obs_std,
               **flatten_params({f"member{k}": m.layers for k, m in enumerate(members)})}
    cache.store("envelope", key, tensors, {"done": str(done), "budget": str(budget), "members": json.dumps(
        [{"history": m.history, "best_epoch": m.best_epoch, "best_update": m.best_update, "val_loss": m.val_loss}
         for m in members])})


def cached_fit(key: str) -> tuple[list[Envelope], int, int] | None:
    """The members, updates done and budget of a fit stored under ``key``, or None."""
    found = cache.load("envelope", key)
    if found is None:
        return None
    tensors, meta = found
    try:
        nets = unflatten_params({k: v for k, v in tensors.items() if k.startswith("member")})
        fits = json.loads(meta["members"])
        members = [Envelope([{k: np.asarray(v) for k, v in layer.items()} for layer in nets[f"member{k}"]],
                            tensors["obs_mean"], tensors["obs_std"], None, f["history"], int(f["best_epoch"]),
                            int(f["best_update"]), float(f["val_loss"])) for k, f in enumerate(fits)]
        return members, int(meta["done"]), int(meta["budget"])
    except (BailError, KeyError, ValueError, TypeError) as e:
        warnings.warn(f"ignoring a damaged envelope in the cache ({type(e).__name__}: {e}); it is fitted again",
                      stacklevel=2)
        return None
