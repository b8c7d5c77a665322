"""The ``bail`` command (DESIGN 6). Thin: parse arguments into configs, call the library.

Every project error (BailError) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import os

# NumPy's small-matrix products in roll-outs are fastest single-threaded (DESIGN 3); this only
# takes effect if set before NumPy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

from bail.errors import BailError, CheckpointError, ConfigError  # noqa: E402


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line and exit 2, like every other user error
        self.exit(2, f"bail: error: {message}\n")


def _int_at_least(minimum: int, what: str):
    """An argparse type: an integer ≥ ``minimum``, else a one-line error naming ``what``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return value
    return parse


_positive = _int_at_least(1, "positive")
_non_negative = _int_at_least(0, "non-negative")


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}") from None
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return value


def _default_out(dataset: str | None, algo: str, seed: int) -> Path:
    stem = "shipped" if dataset is None else Path(dataset.replace("minari:", "")).stem
    base = Path("runs") / f"{stem}-{algo}-s{seed}"
    out, i = base, 1
    while (out / "config.json").exists():
        out, i = Path(f"{base}-{i}"), i + 1
    return out


def cmd_train(args) -> None:
    from bail.algos.bail import SelectionConfig
    from bail.envelope import EnvelopeConfig
    from bail.train import TrainConfig, train

    selection = SelectionConfig(fraction=args.fraction, augment=args.augment, weight_beta=args.weight_beta,
                                weight_fraction=args.weight_fraction,
                                envelope=replace(EnvelopeConfig(), clip=not args.no_clip, ensemble=args.ensemble,
                                                 ensemble_rule=args.ensemble_rule))
    config = TrainConfig(dataset=args.dataset, algo=args.algo, env_id=args.env, updates=args.updates,
                         eval_every=args.eval_every, eval_episodes=args.episodes, seed=args.seed,
                         clip_actions=args.clip_actions, selection=selection)
    if args.resume and not args.out:
        raise ConfigError("--resume needs --out, the run directory to continue")
    out = Path(args.out) if args.out else _default_out(args.dataset, args.algo, args.seed)
    result = train(None if args.resume else config, out, progress=not args.quiet, resume=args.resume)
    print(f"run directory: {result.out}")
    print(f"selected {result.selected} of the batch's state-action pairs for imitation")
    last = result.metrics[-1]
    episodes = result.config.eval_episodes
    if last["return_mean"] == "":
        print("no environment known for this batch: evaluation skipped (pass --env to evaluate)")
    else:
        norm = "" if last["normalized_mean"] == "" else f", normalised {float(last['normalized_mean']):.1f} (approx.)"
        print(f"final evaluation after {last['update']} updates: return "
              f"{float(last['return_mean']):.1f} ± {float(last['return_std']):.1f} "
              f"over {episodes} episodes{norm}")


def cmd_select(args) -> None:
    from bail.algos.bail import SelectionConfig
    from bail.data import save_batch
    from bail.data.minari_io import export_minari
    from bail.envelope import EnvelopeConfig
    from bail.selected import selected_batch
    from bail.train import prepare_batch, shipped_batch_path

    source = args.dataset or str(shipped_batch_path())
    batch, env_id, _, _ = prepare_batch(args.dataset, args.env)
    if env_id is not None:
        batch.attrs["env_id"] = env_id
    cfg = SelectionConfig(fraction=args.fraction, augment=args.augment, weight_beta=args.weight_beta,
                          weight_fraction=args.weight_fraction,
                          envelope=replace(EnvelopeConfig(), clip=not args.no_clip, ensemble=args.ensemble,
                                           ensemble_rule=args.ensemble_rule))
    rows, extra = selected_batch(batch, args.algo, cfg, seed=args.seed, progress=not args.quiet, source=source)
    if args.minari:
        export_minari(rows, args.minari, env_id=args.env, step_infos=extra)
        where, load = f"local Minari dataset {args.minari}", f"minari:{args.minari}"
    else:
        save_batch(rows, args.out, extra=extra)
        where, load = args.out, args.out
    print(f"selected {len(rows)} of the batch's {len(batch)} state-action pairs ({args.algo}); wrote {where} "
          f"with {', '.join(extra)}")
    print(f"imitate them with: bail train --dataset {load} --algo bc --seed {args.seed}")


def cmd_envelope(args) -> None:
    from bail.algos.bail import SelectionConfig, batch_returns
    from bail.envelope import envelope_stats, fit_envelope
    from bail.plots import plot_envelope
    from bail.train import prepare_batch

    batch, env_id, _, _ = prepare_batch(args.dataset, args.env)
    G = batch_returns(batch, SelectionConfig(augment=args.augment))
    env = fit_envelope(batch.observations, G, seed=args.seed, progress=not args.quiet, clip=not args.no_clip,
                       ensemble=args.ensemble, ensemble_rule=args.ensemble_rule)
    V = env.fitted_values
    plot_envelope(V, G, env.clip, args.out, title=f"Upper envelope, {env_id or 'batch'} ({len(batch)} transitions)")
    members = getattr(env, "members", [env])
    if len(members) > 1:
        chosen = "" if env.chosen is None else f" (the best: member {env.chosen})"
        print(f"ensemble of {len(members)} envelopes combined by {env.rule}{chosen}")
    for k, m in enumerate(members):
        last = m.history[-1] if m.history else {"epoch": 0, "updates": 0}
        who = f"member {k}: " if len(members) > 1 else ""
        print(f"{who}fitted on {len(batch)} transitions: best at update {m.best_update} (epoch {m.best_epoch}) "
              f"of {last['updates']} ({last['epoch']} epochs), validation loss {m.val_loss:.4g}")
    stats = envelope_stats(V, G, env.clip)
    print(f"tightness: mean V − G {stats['mean_gap']:.3f}; fraction at or below the envelope (G ≤ V) "
          f"{stats['fraction_at_or_below']:.4f}")
    print(f"fraction of points above the envelope (G > V): {stats['fraction_above']:.4f}; "
          f"points with min(V, C) ≤ 0: {stats['nonpositive_values']}")
    print("clipping value C: " + ("off" if env.clip is None else f"{env.clip:.3f}"))
    print(f"plot: {args.out}")


def cmd_evaluate(args) -> None:
    import json

    from bail.envs import env_spaces
    from bail.evaluate import evaluate
    from bail.nets import load_tensors
    from bail.train import load_policy

    path = Path(args.policy)
    ckpt = path / "policy.safetensors" if path.is_dir() else path
    policy = load_policy(ckpt)
    env_id = args.env or load_tensors(ckpt)[1].get("env_id") or None
    if env_id is None and (ckpt.parent / "config.json").is_file():
        try:
            env_id = json.loads((ckpt.parent / "config.json").read_text()).get("resolved_env_id")
        except (OSError, ValueError):
            raise CheckpointError(f"{ckpt.parent / 'config.json'}: unreadable run config") from None
    if not env_id:
        raise ConfigError(f"{ckpt}: no environment stored with the policy; pass --env")
    obs_dim, _, _ = env_spaces(env_id)
    if policy.obs_dim != obs_dim:
        raise CheckpointError(f"{ckpt}: policy takes {policy.obs_dim}-dim observations "
                              f"but {env_id} has {obs_dim}")
    res = evaluate(policy, env_id, episodes=args.episodes, seed=args.seed)
    norm = "" if res.normalized_mean is None else (
        f"; normalised {res.normalized_mean:.1f} ± {res.normalized_std:.1f} (approx. on v5)")
    print(f"{env_id}: return {res.mean:.1f} ± {res.std:.1f} over {args.episodes} episodes{norm}")


def cmd_collect(args) -> None:
    from bail.collect import CollectConfig, checkpoint_path, collect_to_file

    out = Path(args.out)
    if out.exists() and not args.resume:
        raise ConfigError(f"{out}: already exists; choose another --out")
    checkpoint = checkpoint_path(out)
    if args.resume and not checkpoint.exists():
        print(f"no checkpoint {checkpoint}: starting from the beginning", file=sys.stderr)
    config = CollectConfig(env_id=args.env, agent=args.agent, noise=args.noise, steps=args.steps,
                           seed=args.seed, start_steps=args.start_steps)
    batch = collect_to_file(config, out, progress=not args.quiet, checkpoint_every=args.checkpoint_every,
                            resume=args.resume,
                            command=" ".join(["bail", *(a for a in args.argv if a != "--resume")]))
    print(f"wrote {len(batch)} transitions to {out}; final policy "
          f"{batch.attrs['final_policy_mean']:.1f} ± {batch.attrs['final_policy_std']:.1f}")


def cmd_sweep(args) -> None:
    from bail.experiments.grid import read_sweep
    from bail.experiments.runner import raise_on_failures, run_sweep

    sweep = read_sweep(args.config, args.out)
    out = Path(args.out) if args.out else Path("runs") / sweep.name
    summary = run_sweep(sweep, out, backend=args.backend, workers=args.workers, address=args.address,
                        log=lambda line: print(line, flush=True))
    print(f"sweep {sweep.name}: ran {summary.ran} cells, {summary.skipped} were already finished; "
          f"results in {out} (make the table and figures with: bail report {out})")
    raise_on_failures(summary)


def cmd_report(args) -> None:
    from bail.experiments.report import report

    written = report(args.experiment, args.out)
    print(f"wrote {len(written)} files to {written[0].parent}:")
    for path in written:
        print(f"  {path.name}")


def cmd_export(args) -> None:
    from bail.data import export_minari, load_batch

    batch = load_batch(args.dataset)
    export_minari(batch, args.minari, env_id=args.env)
    print(f"wrote {len(batch)} transitions as local Minari dataset {args.minari}; "
          f"load it with --dataset minari:{args.minari}")


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _weight_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weight-beta", type=_positive_float, default=None,
                   help="bail-weighted: β of the weights exp(min(G/V - 1, 0)/β) (default: set by --weight-fraction)")
    p.add_argument("--weight-fraction", type=_fraction, default=None,
                   help="bail-weighted: the weights' target effective fraction of the batch (default: --fraction)")


def _envelope_arguments(p: argparse.ArgumentParser) -> None:
    from bail.envelope import ENSEMBLE_RULES

    p.add_argument("--ensemble", type=_positive, default=1,
                   help="fit N envelopes (initialisations, hold-out splits) and combine them (default 1: the paper's)")
    p.add_argument("--ensemble-rule", choices=list(ENSEMBLE_RULES), default="mean",
                   help="how an ensemble's envelopes combine: pointwise mean or min, or the best validation loss")


def build_parser() -> argparse.ArgumentParser:
    from bail import __version__
    from bail.train import ALGOS

    p = _Parser(prog="bail", description="Best-Action Imitation Learning for batch deep RL.")
    p.add_argument("--version", action="version", version=f"bail {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    t = sub.add_parser("train", help="train a policy from a batch (BAIL and its variants, BC, BCQ)")
    t.add_argument("--dataset", help="batch file (.h5/.npz) or minari:<id>; default: the shipped Hopper batch")
    t.add_argument("--algo", default="bail", choices=list(ALGOS))
    t.add_argument("--env", help="Gymnasium env id; default: the one stored with the dataset")
    t.add_argument("--updates", type=_positive, default=100_000, help="policy updates (default 100000)")
    t.add_argument("--eval-every", type=_positive, default=5_000, help="updates between evaluations")
    t.add_argument("--episodes", type=_positive, default=10, help="evaluation episodes")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--fraction", type=_fraction, default=0.25, help="selected fraction p (default 0.25)")
    t.add_argument("--augment", choices=["concat", "wrap", "none"], default="concat")
    t.add_argument("--no-clip", action="store_true", help="do not clip the envelope (ablation)")
    _envelope_arguments(t)
    _weight_arguments(t)
    t.add_argument("--clip-actions", action="store_true", help="clip out-of-bound actions instead of failing")
    t.add_argument("--out", help="run directory (default runs/<dataset>-<algo>-s<seed>)")
    t.add_argument("--resume", action="store_true",
                   help="continue the interrupted run in --out (its config.json gives every setting)")
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("envelope", help="fit the upper envelope, print fit statistics, plot Figure 1")
    e.add_argument("--dataset", help="batch file or minari:<id>; default: the shipped batch")
    e.add_argument("--env", help="Gymnasium env id to check the data against")
    e.add_argument("--out", default="envelope.png", help="plot file (PNG)")
    e.add_argument("--augment", choices=["concat", "wrap", "none"], default="concat")
    e.add_argument("--no-clip", action="store_true")
    _envelope_arguments(e)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_envelope)

    from bail.selected import SELECT_ALGOS

    s = sub.add_parser("select", help="write the selected best actions as a dataset (D4RL HDF5 or Minari)")
    s.add_argument("--dataset", help="batch file (.h5/.npz) or minari:<id>; default: the shipped Hopper batch")
    s.add_argument("--env", help="Gymnasium env id to check the data against (default: the dataset's)")
    s.add_argument("--algo", default="bail", choices=list(SELECT_ALGOS))
    s.add_argument("--fraction", type=_fraction, default=0.25, help="selected fraction p (default 0.25)")
    s.add_argument("--augment", choices=["concat", "wrap", "none"], default="concat")
    s.add_argument("--no-clip", action="store_true", help="do not clip the envelope (ablation)")
    _envelope_arguments(s)
    _weight_arguments(s)
    s.add_argument("--seed", type=int, default=0, help="the envelope fit's seed (as bail train --seed)")
    where = s.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="output file: .h5/.hdf5 (D4RL layout) or .npz")
    where.add_argument("--minari", help="new local Minari dataset id, e.g. bail/hopper-selected-v0")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_select)

    v = sub.add_parser("evaluate", help="roll out a saved policy")
    v.add_argument("--policy", required=True, help="run directory or policy.safetensors")
    v.add_argument("--env", help="Gymnasium env id; default: the one stored with the policy")
    v.add_argument("--episodes", type=_positive, default=10)
    v.add_argument("--seed", type=int, default=0)
    v.set_defaults(func=cmd_evaluate)

    c = sub.add_parser("collect", help="train a behaviour agent and record its replay buffer")
    c.add_argument("--env", default="Hopper-v5")
    c.add_argument("--agent", default="ddpg", choices=["ddpg", "sac", "td3"])
    c.add_argument("--noise", type=float, default=0.5, help="exploration noise σ")
    c.add_argument("--steps", type=_positive, default=1_000_000)
    c.add_argument("--start-steps", type=_non_negative, default=None,
                   help="uniformly random steps first (default: the agent's, ddpg 1000, sac 10000, td3 25000)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", required=True, help="output file (.h5, .hdf5 or .npz)")
    c.add_argument("--checkpoint-every", type=_positive, default=20_000,
                   help="steps between checkpoints (written to OUT.ckpt, removed at the end)")
    c.add_argument("--resume", action="store_true", help="continue from OUT.ckpt after an interruption")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_collect)

    w = sub.add_parser("sweep", help="run a grid of batches × algorithms × seeds (resumable)")
    w.add_argument("--config", required=True, help="sweep TOML file, e.g. experiments/quick.toml")
    w.add_argument("--out", help="sweep directory (default runs/<name>)")
    w.add_argument("--backend", choices=["local", "ray"], default="local")
    w.add_argument("--workers", type=_positive, default=1,
                   help="local worker processes, each pinned to a core (default 1: this process)")
    w.add_argument("--address", help="Ray cluster address for --backend ray (default: a local Ray instance)")
    w.set_defaults(func=cmd_sweep)

    r = sub.add_parser("report", help="Table 1 and Figures 1-3 from a sweep directory")
    r.add_argument("experiment", help="sweep directory, e.g. runs/quick")
    r.add_argument("--out", help="output directory (default EXPERIMENT/report)")
    r.set_defaults(func=cmd_report)

    x = sub.add_parser("export", help="write a batch as a local Minari dataset")
    x.add_argument("--dataset", required=True, help="batch file (.h5/.npz)")
    x.add_argument("--minari", required=True, help="new dataset id, e.g. bail/hopper-ddpg-v0")
    x.add_argument("--env", help="Gymnasium env id whose spaces to store (default: the batch's)")
    x.set_defaults(func=cmd_export)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # argparse has printed its one line (or the help text)
        return int(e.code or 0)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    warnings.formatwarning = lambda msg, *_args, **_kw: f"bail: warning: {msg}\n"
    try:
        args.func(args)
    except BailError as e:
        print(f"bail: error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bail: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
