"""A run's evaluations, as its training loop calls them (:data:`bail.loop.OnEval`): each evaluates
the policy, and every other policy the program exports, appends a row to metrics.csv and
timings.csv, saves the training state and moves the progress bar; a resumed run continues from
the rows and state it saved."""

from __future__ import annotations

import time
from pathlib import Path

from tqdm import tqdm

import bail
from bail.algos.registry import TrainConfig
from bail.errors import CheckpointError, ConfigError
from bail.evaluate import evaluate
from bail.files import plural
from bail.loggers import TensorBoardLogger, WandbLogger
from bail.loop import Program, TrainState
from bail.rundir import EVAL_FIELDS, RunDir
from bail.seeds import evaluation_seed


class Evaluations:
    """The run's evaluations: called by the loop at each one (:data:`bail.loop.OnEval`), it
    evaluates the policy (and each other policy the program exports), appends a row to
    metrics.csv and timings.csv, saves the training state and moves the progress bar."""

    def __init__(self, run: RunDir, config: TrainConfig, env_id: str | None, selected: int, program: Program,
                 progress: bool):
        self.run, self.config, self.env_id, self.selected, self.progress = run, config, env_id, selected, progress
        self.fields = (*EVAL_FIELDS, *(f"{name}_{f}" for name in program.others for f in EVAL_FIELDS[1:]),
                       *program.losses, "selected")
        self.metrics: list[dict] = []
        self.timings: list[dict] = []
        self.loggers: list[TensorBoardLogger | WandbLogger] = []
        self.meta = {"env_id": env_id or "", "algo": config.algo, "bail_version": bail.__version__}
        self.done = 0

    def resume(self, digest: str, spent: float, stored: TrainConfig | None) -> TrainState | None:
        """The state saved by the run being resumed (None for a new run, or one that saved none),
        with its metrics and timings rows; the clock continues from ``spent`` seconds (from the
        saved timings where there are some): time lost to an interruption is not counted."""
        self.digest, state = digest, None
        if stored is not None and self.run.state_file.exists():
            state = self.run.saved_state(digest)
            self.done = state.update
            self.metrics, self.timings = self.run.metrics(state.update), self.run.timings(state.update)
            if len(self.metrics) != -(-state.update // self.config.eval_every):
                raise CheckpointError(f"{self.run.metrics_file}: rows do not match the saved state")
            if self.timings:
                try:
                    spent = float(self.timings[-1]["wall_time_s"])
                except (KeyError, ValueError, TypeError):
                    raise CheckpointError(f"{self.run.path / 'timings.csv'}: unreadable") from None
            if self.config.updates > state.update and state.update % self.config.eval_every:
                raise ConfigError(f"{self.run.path}: cannot extend a run that stopped after {state.update} updates, "
                                  f"off its evaluation schedule (every {self.config.eval_every}): a longer run "
                                  "would not have evaluated there")
        self.clock_zero = time.perf_counter() - spent
        return state

    def open(self, tensorboard: str | Path | None, wandb: str | None, stored: dict) -> None:
        """Start the loggers and the progress bar, saying what the run does next."""
        config, out = self.config, self.run.path
        if tensorboard is not None:
            self.loggers.append(TensorBoardLogger(Path(tensorboard) / out.name))  # one per run
        if wandb is not None:
            self.loggers.append(WandbLogger(wandb, out, stored))
        self.bar = bar = tqdm(total=config.updates, initial=self.done, desc=f"{config.algo} updates",
                              disable=not self.progress)
        if self.progress and self.done >= config.updates:
            bar.write(f"{out}: the run is finished ({config.updates} updates): nothing to train")
        elif self.progress:  # the bar moves once per evaluation: say so, and that the first one also compiles
            if self.done:
                bar.write(f"resuming at update {self.done} of {config.updates}")
            bar.write(f"training {config.algo} on {self.selected} pairs for {config.updates} updates, "
                      + (f"evaluating every {config.eval_every} on {plural(config.eval_episodes, 'episode')}"
                         if self.env_id else "without evaluation (no environment known)"))
            stretch = min(config.eval_every - self.done % config.eval_every, config.updates - self.done)
            bar.set_postfix_str(f"compiling, then {stretch} updates to the next evaluation")

    def __call__(self, update: int, policy, losses: dict[str, float], snapshot: TrainState, **others) -> None:
        row = {"update": str(update), "selected": str(self.selected), **{k: repr(v) for k, v in losses.items()}}
        if self.env_id is not None:
            for prefix, evaluated in (("", policy), *((f"{name}_", p) for name, p in others.items())):
                res = evaluate(evaluated, self.env_id, episodes=self.config.eval_episodes,
                               seed=evaluation_seed(self.config.seed))
                row.update({prefix + "return_mean": _fmt(res.mean), prefix + "return_std": _fmt(res.std),
                            prefix + "normalized_mean": _fmt(res.normalized_mean),
                            prefix + "normalized_std": _fmt(res.normalized_std)})
            self.bar.set_postfix(ret=f"{float(row['return_mean']):.0f}", **{k: f"{v:.3g}" for k, v in losses.items()})
        else:
            self.bar.set_postfix({k: f"{v:.3g}" for k, v in losses.items()})
        self.metrics.append({k: row.get(k, "") for k in self.fields})
        for logger in self.loggers:
            logger.log(self.metrics[-1], update)
        self.timings.append({"update": update, "wall_time_s": f"{time.perf_counter() - self.clock_zero:.2f}"})
        self.run.write_metrics(self.metrics, self.fields)
        self.run.write_timings(self.timings)
        self.run.save_state(snapshot, self.digest)
        if update == self.config.updates:  # the final policy's siblings, before it: its file means finished
            for name, other in others.items():
                other.save(self.run.policy_file(name), {**self.meta, "export": name})
        self.bar.update(update - self.bar.n)

    def close(self) -> None:
        """Close the progress bar and the loggers."""
        self.bar.close()
        for logger in self.loggers:
            logger.close()


def _fmt(x: float | None) -> str:
    return "" if x is None else repr(float(x))
