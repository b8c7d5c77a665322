"""``bail info``: what a batch holds and how it was made (the ``minari show`` of a bail batch)."""

from __future__ import annotations

from typing import Any

import numpy as np

from bail.data.batch import Batch

# Batch attributes that describe the collection (bail.collect.collect writes them), in print order.
COLLECTION_KEYS = ("agent", "noise", "steps", "seed", "start_steps", "eval_every", "eval_episodes",
                   "final_fraction", "command", "version")


def _stats(x: np.ndarray) -> dict[str, float] | None:
    if not len(x):
        return None
    x = np.asarray(x, np.float64)
    return {"mean": float(x.mean()), "std": float(x.std()), "min": float(x.min()), "max": float(x.max())}


def describe_batch(batch: Batch, source: str) -> dict[str, Any]:
    """A JSON-ready description of ``batch``: size and shapes, its episodes by how they end
    (``terminated``: a true termination; ``truncated``: a time limit or a cut the data flag as a
    timeout; ``unflagged``: a boundary inferred from the observations, or the buffer's last
    index without a flag), the undiscounted episode returns and lengths, the env id, the
    collection settings and the final-policy statistics stored with it (None where unknown).

    Every episode is counted, including the last one when the buffer stops in mid-episode.
    """
    ends = np.flatnonzero(batch.episode_ends())
    starts = np.concatenate([[0], ends[:-1] + 1]) if len(ends) else ends
    terminated = batch.terminals[ends]
    truncated = batch.timeouts[ends] & ~terminated
    returns = np.add.reduceat(batch.rewards.astype(np.float64), starts) if len(ends) else np.zeros(0)
    attrs = batch.attrs
    evals = attrs.get("eval_steps")
    return {
        "source": source,
        "transitions": len(batch),
        "observation_dim": int(batch.observations.shape[1]),
        "action_dim": int(batch.actions.shape[1]),
        "env_id": batch.env_id,
        "episodes": {"total": int(len(ends)), "terminated": int(terminated.sum()),
                     "truncated": int(truncated.sum()), "unflagged": int((~terminated & ~truncated).sum())},
        "episode_return": _stats(returns),
        "episode_length": _stats(ends - starts + 1),
        "reward": _stats(batch.rewards),
        "action_range": [float(batch.actions.min()), float(batch.actions.max())] if len(batch) else None,
        "collection": {k: attrs[k] for k in COLLECTION_KEYS if k in attrs},
        "final_policy": (None if "final_policy_mean" not in attrs else
                         {"mean": attrs["final_policy_mean"], "std": attrs.get("final_policy_std"),
                          "evaluations": len(evals) if isinstance(evals, list) else None}),
    }


def format_description(d: dict[str, Any]) -> str:
    """``describe_batch``'s dict as the lines ``bail info`` prints."""
    def stats(s: dict | None, fmt: str = ".1f") -> str:
        if s is None:
            return "-"
        return (f"{s['mean']:{fmt}} ± {s['std']:{fmt}} (min {s['min']:{fmt}}, max {s['max']:{fmt}})")

    ep = d["episodes"]
    lines = [
        f"batch:            {d['source']}",
        f"environment:      {d['env_id'] or 'unknown (none stored with the batch)'}",
        f"transitions:      {d['transitions']} (observations {d['observation_dim']}-dim, "
        f"actions {d['action_dim']}-dim)",
        f"episodes:         {ep['total']}: {ep['terminated']} terminated, {ep['truncated']} truncated, "
        f"{ep['unflagged']} ending without a flag",
        f"episode return:   {stats(d['episode_return'])}",
        f"episode length:   {stats(d['episode_length'], '.0f')}",
        f"reward:           {stats(d['reward'], '.3f')}",
    ]
    if d["action_range"] is not None:
        lines.append(f"action range:     [{d['action_range'][0]:.3f}, {d['action_range'][1]:.3f}]")
    if d["collection"]:
        lines.append("collection:")
        width = max(map(len, d["collection"]))
        lines += [f"  {k:<{width}}  {v}" for k, v in d["collection"].items()]
    else:
        lines.append("collection:       unknown (no collection settings stored with the batch)")
    fp = d["final_policy"]
    if fp is not None:
        std = "" if fp["std"] is None else f" ± {float(fp['std']):.1f}"
        n = "" if fp["evaluations"] is None else f" ({fp['evaluations']} evaluations during collection)"
        lines.append(f"final policy:     {float(fp['mean']):.1f}{std}{n}")
    return "\n".join(lines)
