"""``bail info``: what a batch holds and how it was made (the ``minari show`` of a bail batch), or
what a run directory ran with."""

from __future__ import annotations

from typing import Any

import numpy as np

from bail.data.batch import Batch

# What `bail select` stores of the selection it wrote (bail.selection.pipeline.selected_batch), in print order.
SELECTION_KEYS = ("algo", "rule", "seed", "selected", "source_size", "clip")
# Batch attributes that describe the collection (bail.collect.collect writes them), in print order.
COLLECTION_KEYS = ("agent", "noise", "steps", "seed", "start_steps", "eval_every", "eval_episodes",
                   "final_fraction", "command", "version", "host")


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
    selection = batch.attrs.get("selection")
    selection = selection if isinstance(selection, dict) else None
    # the pairs `bail select` kept: how they were made is their source batch's
    attrs = batch.attrs.get("source_attrs", {}) if selection is not None else batch.attrs
    attrs = attrs if isinstance(attrs, dict) else {}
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
        "selection": None if selection is None else {
            "source": batch.attrs.get("source"), **{k: selection.get(k) for k in SELECTION_KEYS}},
        "minari": batch.attrs.get("minari") or None,
    }


def describe_run(config: dict[str, Any], metrics: list[dict[str, str]], source: str) -> dict[str, Any]:
    """A JSON-ready description of a run directory from its ``config.json`` and ``metrics.csv``
    rows: algorithm, dataset, env, seeds, how far it got and the versions it ran with (None where
    a run made by an older bail did not record them)."""
    last = metrics[-1] if metrics else {}
    return {"run": source, "algo": config.get("algo"), "dataset": config.get("resolved_dataset"),
            "env_id": config.get("resolved_env_id"), "seed": config.get("seed"),
            "evaluation_seed": config.get("evaluation_seed"), "updates": config.get("updates"),
            "evaluated_updates": int(last["update"]) if last else 0,
            "last_return": float(last["return_mean"]) if last.get("return_mean") else None,
            "versions": config.get("versions")}


def format_run(d: dict[str, Any]) -> str:
    """``describe_run``'s dict as the lines ``bail info RUN`` prints."""
    ret = "" if d["last_return"] is None else f", return {d['last_return']:.1f}"
    lines = [f"run:              {d['run']}", f"algorithm:        {d['algo']}",
             f"dataset:          {d['dataset']}", f"environment:      {d['env_id'] or 'none'}",
             f"seed:             {d['seed']} (evaluation episodes from seed {d['evaluation_seed']})",
             f"progress:         {d['evaluated_updates']} of {d['updates']} updates evaluated{ret}"]
    if d["versions"] is None:
        lines.append("versions:         not recorded (a run of an older bail)")
    else:
        lines += ["versions:"] + [f"  {k:<10}  {' '.join(map(str, v)) if isinstance(v, list) else v}"
                                  for k, v in d["versions"].items()]
    return "\n".join(lines)


def _setting(key: str, value: Any) -> str:
    """A collection setting as ``bail info`` prints it: the host (bail.host) on one line, any
    other value as it is."""
    if key == "host" and isinstance(value, dict):
        isa = value.get("isa")
        return (f"{value.get('cpu') or 'unknown CPU'} ({value.get('machine')}, {value.get('cores')} cores; "
                f"{' '.join(map(str, isa)) if isinstance(isa, list) else 'vector extensions unknown'})")
    return str(value)


def format_description(d: dict[str, Any]) -> str:
    """``describe_batch``'s dict as the lines ``bail info`` prints."""
    def stats(s: dict | None, fmt: str = ".1f") -> str:
        if s is None:
            return "-"
        return (f"{s['mean']:{fmt}} ± {s['std']:{fmt}} (min {s['min']:{fmt}}, max {s['max']:{fmt}})")

    ep, sel = d["episodes"], d.get("selection")
    lines = [
        f"batch:            {d['source']}",
        f"environment:      {d['env_id'] or 'unknown (none stored with the batch)'}",
        f"transitions:      {d['transitions']} (observations {d['observation_dim']}-dim, "
        f"actions {d['action_dim']}-dim)",
    ]
    if sel is not None:
        clip = "" if sel["clip"] is None else f", C = {float(sel['clip']):.1f}"
        lines += [f"selection:        {sel['selected']} of the {sel['source_size']} pairs of "
                  f"{sel['source'] or 'a batch'}, by bail select --algo {sel['algo']} (rule {sel['rule']}, "
                  f"seed {sel['seed']}{clip})",
                  "episodes:         none: the rows are selected pairs, with their source rows' flags"]
    else:
        lines += [f"episodes:         {ep['total']}: {ep['terminated']} terminated, {ep['truncated']} truncated, "
                  f"{ep['unflagged']} ending without a flag",
                  f"episode return:   {stats(d['episode_return'])}",
                  f"episode length:   {stats(d['episode_length'], '.0f')}"]
    lines.append(f"reward:           {stats(d['reward'], '.3f')}")
    if d["action_range"] is not None:
        lines.append(f"action range:     [{d['action_range'][0]:.3f}, {d['action_range'][1]:.3f}]")
    if d["collection"]:
        lines.append("collection:" + (" (of the source batch)" if sel is not None else ""))
        width = max(map(len, d["collection"]))
        lines += [f"  {k:<{width}}  {_setting(k, v)}" for k, v in d["collection"].items()]
    else:
        lines.append("collection:       unknown (no collection settings stored with the batch)")
    fp = d["final_policy"]
    if fp is not None:
        count = fp["evaluations"]
        std = "" if fp["std"] is None or count == 1 else f" ± {float(fp['std']):.1f}"
        n = "" if count is None else f" ({count} evaluation{'s' if count != 1 else ''} during collection)"
        lines.append(f"final policy:     {float(fp['mean']):.1f}{std}{n}")
    if d.get("minari"):  # a Minari dataset made without bail: what its metadata says
        lines.append("minari:")
        width = max(map(len, d["minari"]))
        lines += [f"  {k:<{width}}  {' '.join(str(v).split())}" for k, v in d["minari"].items()]
    return "\n".join(lines)
