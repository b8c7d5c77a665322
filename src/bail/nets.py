"""Small pure-JAX MLPs, their NumPy forward pass for roll-outs, and pickle-free (de)serialisation.

A network is a list of layers, each ``{"w": (in, out), "b": (out,)}``; hidden layers use ReLU and
the last layer is linear. Parameters are saved with safetensors, which stores raw arrays only and
cannot execute code when loaded.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from bail.errors import CheckpointError
from bail.files import atomic_write
from bail.memory import aligned_empty, to_device

Params = list[dict[str, jax.Array]]
T = TypeVar("T")


def init_mlp(key: jax.Array, sizes: list[int], out_scale: float | None = None) -> Params:
    """Layers for ``sizes = [in, h1, ..., out]`` with PyTorch's default uniform(±1/√fan_in) init.

    ``out_scale`` replaces the last layer's range with uniform(±out_scale): the small-initialised
    output layer of the DDPG paper and of BAIL's envelope network.
    """
    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        bound = 1.0 / np.sqrt(n_in)
        if out_scale is not None and i == len(sizes) - 2:
            bound = out_scale
        kw, kb = jax.random.split(k)
        layers.append({
            "w": jax.random.uniform(kw, (n_in, n_out), jnp.float32, -bound, bound),
            "b": jax.random.uniform(kb, (n_out,), jnp.float32, -bound, bound),
        })
    return layers


def mlp(params: Params, x: jax.Array) -> jax.Array:
    """Forward pass: ReLU after every layer but the last, which is linear."""
    for layer in params[:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]


def squash(u, low, high, xp=jnp):
    """``centre + half-range · tanh(u)``: u mapped into the action bounds [low, high] (the tanh output
    of the BAIL authors' policy, and of every actor, decoder and policy here). ``xp`` is the array
    module."""
    return (high + low) / 2 + (high - low) / 2 * xp.tanh(u)


def soft_update(target: T, online: T, tau: float) -> T:
    """Polyak averaging: returns ``(1 − τ)·target + τ·online``, leaf by leaf of any parameter pytree."""
    return jax.tree.map(lambda t, o: (1 - tau) * t + tau * o, target, online)


def mlp_numpy(params: list[dict[str, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """The same forward pass in NumPy: ~12 µs for a 400×300 net against ~180 µs of JAX dispatch."""
    for layer in params[:-1]:
        x = np.maximum(x @ layer["w"] + layer["b"], 0.0)
    return x @ params[-1]["w"] + params[-1]["b"]


def obs_stats(observations: np.ndarray, standardise: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension (mean, std + 1e-3) for state standardisation, or (0, 1) when it is off."""
    if standardise:
        return observations.mean(0), observations.std(0) + 1e-3
    dim = observations.shape[1]
    return np.zeros(dim, np.float32), np.ones(dim, np.float32)


def device_states(observations: np.ndarray, standardise: bool) -> tuple[jax.Array, np.ndarray, np.ndarray]:
    """The observations as a float32 device array, standardised when asked, and the (mean, std)
    of ``obs_stats`` that were applied.

    Unstandardised aligned observations are not copied on CPU (``bail.memory.to_device``), and
    standardised ones are written once, into an aligned buffer that the device array then uses.
    """
    obs = np.asarray(observations, np.float32)
    mean, std = obs_stats(obs, standardise)
    if not standardise:
        return to_device(obs, np.float32), mean, std
    x = aligned_empty(obs.shape, np.float32)
    np.subtract(obs, mean, out=x)
    np.divide(x, std, out=x)
    return to_device(x, np.float32), mean, std


def to_numpy(params: Params) -> list[dict[str, np.ndarray]]:
    """A host copy of the parameters as float32 NumPy arrays."""
    return [{k: np.asarray(v, dtype=np.float32) for k, v in layer.items()} for layer in params]


@dataclass
class Policy:
    """A deterministic tanh policy on exported weights, used for every roll-out.

    Returns actions ``centre + half_range · tanh(mlp((obs − mean) / std))``, i.e. tanh scaled to
    the action bounds (the BAIL authors' code), for a batch of observations.
    """

    layers: list[dict[str, np.ndarray]]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    act_low: np.ndarray
    act_high: np.ndarray

    @property
    def obs_dim(self) -> int:
        """Observation dimension the policy takes."""
        return int(self.obs_mean.shape[0])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = (np.asarray(obs, np.float32) - self.obs_mean) / self.obs_std
        return squash(mlp_numpy(self.layers, x), self.act_low, self.act_high, np)

    def save(self, path: str | Path, metadata: dict[str, str] | None = None) -> None:
        """Write the weights, observation normaliser and action bounds as safetensors (no pickle)."""
        tensors = flatten_params({"policy": self.layers})
        tensors.update(obs_mean=self.obs_mean, obs_std=self.obs_std,
                       act_low=self.act_low, act_high=self.act_high)
        save_tensors(path, tensors, metadata or {})

    @classmethod
    def load(cls, path: str | Path) -> Policy:
        """The policy saved by :meth:`save`; raises CheckpointError for a damaged or foreign file."""
        tensors, _ = load_tensors(path)
        try:
            nets = unflatten_params({k: v for k, v in tensors.items() if "/" in k})
            policy = cls(nets["policy"], tensors["obs_mean"], tensors["obs_std"],
                         tensors["act_low"], tensors["act_high"])
        except KeyError as e:
            raise CheckpointError(f"{path}: checkpoint is missing tensor {e}") from None
        sizes = [layer["w"].shape for layer in policy.layers]
        if (any(a[1] != b[0] for a, b in zip(sizes[:-1], sizes[1:]))
                or sizes[0][0] != policy.obs_mean.shape[0] or sizes[-1][1] != policy.act_low.shape[0]):
            raise CheckpointError(f"{path}: checkpoint tensors have inconsistent shapes {sizes}")
        return policy


def flatten_params(nets: dict[str, list[dict[str, np.ndarray]]]) -> dict[str, np.ndarray]:
    """``{"policy": layers}`` → ``{"policy/0/w": array, ...}`` for safetensors."""
    return {f"{name}/{i}/{k}": np.ascontiguousarray(np.asarray(v, np.float32))
            for name, layers in nets.items() for i, layer in enumerate(layers) for k, v in layer.items()}


def unflatten_params(tensors: dict[str, np.ndarray]) -> dict[str, list[dict[str, np.ndarray]]]:
    """Inverse of :func:`flatten_params`; raises CheckpointError on a gap in the layer indices."""
    nets: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    for key, value in tensors.items():
        try:
            name, idx, leaf = key.split("/")
            nets.setdefault(name, {}).setdefault(int(idx), {})[leaf] = value
        except ValueError:
            raise CheckpointError(f"unexpected tensor name {key!r} in checkpoint") from None
    out = {}
    for name, layers in nets.items():
        if sorted(layers) != list(range(len(layers))) or any(set(layer) != {"w", "b"} for layer in layers.values()):
            raise CheckpointError(f"checkpoint network {name!r} has missing layers or tensors")
        out[name] = [layers[i] for i in range(len(layers))]
    return out


def save_tensors(path: str | Path, tensors: dict[str, np.ndarray], metadata: dict[str, str]) -> None:
    """Write a safetensors file atomically (temporary file, fsync, rename); a failed write raises
    WriteError naming the path and leaves the previous file as it was. The same tensors and metadata
    give the same bytes (see ``_sort_metadata``)."""
    def write(tmp: Path) -> None:
        save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, str(tmp),
                  metadata={k: str(v) for k, v in metadata.items()})
        _sort_metadata(tmp)
    atomic_write(path, write)


def _sort_metadata(path: Path) -> None:
    """Rewrite a safetensors header with its ``__metadata__`` keys sorted. safetensors serialises the
    metadata from a Rust HashMap, in an order that changes from one save to the next
    (safetensors/safetensors#584), so two identical saves differed in bytes; the tensors' order
    and offsets are kept as written."""
    with open(path, "r+b") as f:
        header_len = int.from_bytes(f.read(8), "little")
        header = json.loads(f.read(header_len))
        if "__metadata__" not in header:
            return
        header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
        text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()
        text += b" " * (-len(text) % 8)  # safetensors pads the header to 8 bytes
        if len(text) == header_len:  # the usual case: only the order changed, the data stay put
            f.seek(8)
            f.write(text)
            return
        data = f.read()
        f.seek(0)
        f.write(len(text).to_bytes(8, "little") + text + data)
        f.truncate()


def load_tensors(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Read a safetensors file; any unreadable or non-safetensors file raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file does not exist")
    try:
        tensors = load_file(str(path))
        with open(path, "rb") as f:
            header_len = int.from_bytes(f.read(8), "little")
            metadata = json.loads(f.read(header_len)).get("__metadata__", {})
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{path}: not a valid safetensors checkpoint ({e})") from None
    return tensors, metadata
