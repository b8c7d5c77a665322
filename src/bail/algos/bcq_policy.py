"""BCQ's exported policy (Fujimoto, Meger, Precup 2019, §4's action selection): the trained VAE
decoder, perturbation model and first critic as NumPy weights, choosing among decoded and
perturbed candidates, and its safetensors file (``bail.algos.bcq`` trains it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np

from bail.errors import CheckpointError
from bail.nets import flatten_params, load_tensors, mlp_numpy, save_tensors, squash, unflatten_params


@dataclass
class BCQPolicy:
    """BCQ action selection on exported weights, in NumPy (paper §4, Algorithm 1's policy).

    For each observation, ``n_candidates`` actions are decoded from latents z ~ N(0, 1) clipped to
    ±``latent_clip``, perturbed, and the one with the highest Q1 is returned. The latents come from
    the policy's own ``np.random.Generator(seed)``, drawn as one (rows × n_candidates, latent)
    array per call, row-major (the candidates of row i are rows i·n … i·n + n − 1), so the same
    calls on a policy with the same seed give the same actions.
    """

    decoder: list[dict[str, np.ndarray]]
    actor: list[dict[str, np.ndarray]]
    critic: list[dict[str, np.ndarray]]  # Q_θ1 only: selection uses the first critic
    act_low: np.ndarray
    act_high: np.ndarray
    phi: float
    latent_clip: float
    n_candidates: int
    seed: int = 0
    rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)

    @property
    def act_dim(self) -> int:
        """Action dimension, from the stored bounds."""
        return self.act_low.shape[0]

    @property
    def obs_dim(self) -> int:
        """Observation dimension: the perturbation model's input less the action."""
        return self.actor[0]["w"].shape[0] - self.act_dim

    @property
    def latent_dim(self) -> int:
        """The VAE's latent dimension: the decoder's input less the observation."""
        return self.decoder[0]["w"].shape[0] - self.obs_dim

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (rows, act_dim) for observations (rows, obs_dim); a single 1-D observation gives
        one 1-D action. One forward pass of each network over all rows × candidates."""
        obs = np.asarray(obs, np.float32)
        rows = np.atleast_2d(obs)
        n = self.n_candidates
        s = np.repeat(rows, n, axis=0)
        z = np.clip(self.rng.standard_normal((len(s), self.latent_dim), dtype=np.float32),
                    -self.latent_clip, self.latent_clip)
        a = squash(mlp_numpy(self.decoder, np.concatenate([s, z], 1)), self.act_low, self.act_high, np)
        xi = self.phi * (self.act_high - self.act_low) / 2 * np.tanh(mlp_numpy(self.actor, np.concatenate([s, a], 1)))
        a = np.clip(a + xi, self.act_low, self.act_high)
        q = mlp_numpy(self.critic, np.concatenate([s, a], 1)).reshape(len(rows), n)
        best = a.reshape(len(rows), n, -1)[np.arange(len(rows)), q.argmax(1)]
        return best[0] if obs.ndim == 1 else best

    def save(self, path: str | Path, metadata: dict[str, str] | None = None) -> None:
        """Write the weights, bounds and selection settings as safetensors, tagged policy=bcq."""
        tensors = flatten_params({"decoder": self.decoder, "actor": self.actor, "critic": self.critic})
        tensors.update(act_low=np.asarray(self.act_low, np.float32), act_high=np.asarray(self.act_high, np.float32),
                       phi=np.asarray([self.phi], np.float64),
                       latent_clip=np.asarray([self.latent_clip], np.float64),
                       n_candidates=np.asarray([self.n_candidates], np.int64),
                       seed=np.asarray([self.seed], np.int64))
        save_tensors(path, tensors, {**(metadata or {}), "policy": "bcq"})

    @classmethod
    def load(cls, path: str | Path) -> BCQPolicy:
        """Rebuild a saved policy, its generator restarted from the saved seed. Raises
        CheckpointError for a file that is not a BCQ policy, missing tensors or inconsistent shapes."""
        tensors, metadata = load_tensors(path)
        if metadata.get("policy") != "bcq":
            raise CheckpointError(f"{path}: not a BCQ policy checkpoint (policy={metadata.get('policy')!r})")
        try:
            nets = unflatten_params({k: v for k, v in tensors.items() if "/" in k})
            decoder, actor, critic = nets["decoder"], nets["actor"], nets["critic"]
            low, high = tensors["act_low"], tensors["act_high"]
            settings = [tensors[k] for k in ("phi", "latent_clip", "n_candidates", "seed")]
        except KeyError as e:
            raise CheckpointError(f"{path}: checkpoint is missing tensor {e}") from None
        if any(v.shape != (1,) for v in settings):
            raise CheckpointError(f"{path}: checkpoint settings phi, latent_clip, n_candidates, seed must "
                                  f"each hold one value, got shapes {[v.shape for v in settings]}")
        phi, clip, n, seed = (v[0] for v in settings)
        policy = cls(decoder, actor, critic, low, high, float(phi), float(clip), int(n), int(seed))
        if problem := policy._shape_problem():
            raise CheckpointError(f"{path}: checkpoint tensors have inconsistent shapes ({problem})")
        if policy.n_candidates < 1 or not policy.latent_clip > 0:
            raise CheckpointError(f"{path}: checkpoint needs n_candidates >= 1 and latent_clip > 0")
        return policy

    def _shape_problem(self) -> str | None:
        """What is wrong with the networks' and bounds' shapes, or None if they fit together."""
        act_dim = self.act_low.shape[0] if self.act_low.ndim == 1 else -1
        if self.act_low.shape != (act_dim,) or self.act_high.shape != (act_dim,):
            return f"act_low {self.act_low.shape}, act_high {self.act_high.shape}"
        for name, layers in (("decoder", self.decoder), ("actor", self.actor), ("critic", self.critic)):
            sizes = [(layer["w"].shape, layer["b"].shape) for layer in layers]
            if (any(len(w) != 2 or b != w[1:] for w, b in sizes)
                    or any(a[0][1] != b[0][0] for a, b in pairwise(sizes))):
                return f"{name} layers {sizes}"
        outs = (self.decoder[-1]["w"].shape[1], self.actor[-1]["w"].shape[1], self.critic[-1]["w"].shape[1])
        if outs != (act_dim, act_dim, 1):
            return f"decoder, actor, critic outputs {outs} for {act_dim}-dim actions"
        if self.critic[0]["w"].shape[0] != self.actor[0]["w"].shape[0] or self.obs_dim < 1 or self.latent_dim < 1:
            return (f"decoder, actor, critic inputs {self.decoder[0]['w'].shape[0]}, "
                    f"{self.actor[0]['w'].shape[0]}, {self.critic[0]['w'].shape[0]}")
        return None
