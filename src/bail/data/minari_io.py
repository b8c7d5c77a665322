"""Local Minari datasets (docs/design.md §5): read by id into flat arrays, write a Batch as episodes.

Only local storage is used (``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``); nothing is
ever downloaded. ``minari`` and ``gymnasium`` are imported lazily, on first use.
"""

from __future__ import annotations

import json
import shutil
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from bail.data.batch import Batch
from bail.data.validate import validate_batch
from bail.envs import reference_scores
from bail.errors import DatasetError, EnvError
from bail.files import json_default, one_line

MINARI_PREFIX = "minari:"  # a dataset argument naming a local Minari dataset

ATTRS_KEY = "bail_attrs"  # Minari metadata entry holding the batch's attrs as JSON
MINARI_KEYS = ("dataset_id", "author", "author_email", "algorithm_name", "code_permalink", "description")


def read_minari(dataset_id: str) -> dict[str, Any]:
    """The flat D4RL-keyed arrays of a local Minari dataset, plus ``"attrs"``.

    Per episode with observations ``o[0..T]``: observations = ``o[:-1]``, next_observations =
    ``o[1:]``, terminals = terminations, timeouts = truncations. ``attrs`` are those written by
    ``export_minari`` (if any) with ``env_id`` set from the dataset's env spec when it has one.
    """
    import minari
    from gymnasium.spaces import Box

    where = MINARI_PREFIX + dataset_id
    try:
        dataset = minari.load_dataset(dataset_id, download=False)
    except FileNotFoundError:
        root = minari.storage.get_dataset_path()
        raise DatasetError(f"{where}: no such dataset in local Minari storage {root} "
                           "(set MINARI_DATASETS_PATH; datasets are never downloaded)") from None
    except Exception as e:  # corrupt metadata or storage: minari raises many kinds
        raise DatasetError(f"{where}: not a readable Minari dataset ({one_line(e)})") from e
    for name, space in (("observation", dataset.observation_space),
                        ("action", dataset.action_space)):
        if not (isinstance(space, Box) and len(space.shape) == 1):
            raise DatasetError(f"{where}: {name} space {space} is not a flat Box (unsupported)")

    parts: dict[str, list[np.ndarray]] = {k: [] for k in
                                          ("observations", "next_observations", "actions",
                                           "rewards", "terminals", "timeouts")}
    try:
        for episode in dataset.iterate_episodes():
            obs = np.asarray(episode.observations)
            if len(obs) != len(episode) + 1:
                raise DatasetError(f"{where}: episode {episode.id} has {len(obs)} observations "
                                   f"for {len(episode)} steps (expected steps + 1)")
            parts["observations"].append(obs[:-1])
            parts["next_observations"].append(obs[1:])
            parts["actions"].append(np.asarray(episode.actions))
            parts["rewards"].append(np.asarray(episode.rewards))
            parts["terminals"].append(np.asarray(episode.terminations))
            parts["timeouts"].append(np.asarray(episode.truncations))
        metadata = dataset.storage.metadata
    except DatasetError:
        raise
    except Exception as e:
        raise DatasetError(f"{where}: not a readable Minari dataset ({one_line(e)})") from e
    if not parts["rewards"]:
        raise DatasetError(f"{where}: empty batch (the dataset has no episodes)")

    raw: dict[str, Any] = {k: np.concatenate(v) for k, v in parts.items()}
    try:
        attrs = json.loads(metadata.get(ATTRS_KEY) or "{}")
    except (TypeError, ValueError):
        attrs = None
    raw["attrs"] = attrs if isinstance(attrs, dict) else {}
    if ATTRS_KEY not in metadata:  # a dataset made without bail: what Minari says of it, for bail info
        raw["attrs"]["minari"] = {k: _text(metadata[k]) for k in MINARI_KEYS if metadata.get(k)}
    if dataset.env_spec is not None:
        raw["attrs"]["env_id"] = dataset.env_spec.id
    return raw


def _text(value: Any) -> str:
    """A Minari metadata value as text: a set or list of authors joined by commas."""
    if isinstance(value, (set, frozenset, list, tuple)):
        return ", ".join(sorted(map(str, value)))
    return str(value)


def describe_for_minari(batch: Batch) -> str:
    """The dataset description ``export_minari`` stores: where the batch came from."""
    a = batch.attrs
    what = f"{len(batch)} transitions"
    if a.get("agent"):
        noise = f", exploration σ = {a['noise']}" if a.get("noise") is not None else ""
        seed = f", seed {a['seed']}" if a.get("seed") is not None else ""
        what = (f"The replay buffer of a {str(a['agent']).upper()} agent trained online on "
                f"{a.get('env_id') or 'an unknown environment'} for {a.get('steps', len(batch))} "
                f"steps ({what}{noise}{seed}), recorded by bail")
    else:
        what = f"A batch of {what}" + (f" on {a['env_id']}" if a.get("env_id") else "")
    parts = [what + "."]
    if a.get("final_policy_mean") is not None:
        std = f" ± {float(a['final_policy_std']):.1f}" if a.get("final_policy_std") is not None else ""
        parts.append(f"Final behaviour policy return {float(a['final_policy_mean']):.1f}{std}.")
    if a.get("command"):
        parts.append(f"Command: {a['command']}.")
    parts.append("Exported by bail from a Batch.")
    return " ".join(parts)


def _float32_box(space: Any) -> Any:
    """``space`` (a Box) declared with float32, the dtype the batch stores (MuJoCo envs declare float64)."""
    from gymnasium.spaces import Box

    if space.dtype == np.float32:
        return space
    return Box(space.low.astype(np.float32), space.high.astype(np.float32), space.shape, np.float32)


def check_new_minari(dataset_id: str, overwrite: bool = False) -> Path:
    """The local storage path of a new Minari dataset ``dataset_id``; DatasetError, before any
    work, for a malformed id, or for an existing one unless ``overwrite``."""
    import minari
    from minari.dataset.minari_dataset import parse_dataset_id

    where = MINARI_PREFIX + dataset_id
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # TypeError: a valid name without "-v<version>"
        raise DatasetError(f"{where}: malformed Minari id (expected "
                           "[namespace/]name-v<version>, e.g. bail/hopper-medium-v0)") from None
    path = Path(minari.storage.get_dataset_path(dataset_id))
    if path.exists() and not overwrite:
        raise DatasetError(f"{where}: already exists in local Minari storage ({path}); "
                           "pass --overwrite to replace it")
    return path


def export_minari(batch: Batch, dataset_id: str, env_id: str | None = None, overwrite: bool = False,
                  author: str | None = None, step_infos: dict[str, np.ndarray] | None = None) -> None:
    """Write ``batch`` as a new local Minari dataset ``dataset_id``; returns nothing.

    ``step_infos`` (arrays with one row per transition) go into each episode's ``infos``, which
    Minari aligns with the observations: entry t is step t's, and the entry of the episode's
    final observation is padding (NaN for floats, −1 for integers).

    The flat arrays are split into episodes at ``batch.episode_ends()``; an episode's
    observations are those of its steps plus its final next_observation. An end that carries
    no flag (a discontinuity, or the batch's last index) is stored as a truncation, because a
    Minari episode ends in a termination or a truncation: loading back gives the same arrays and
    episode ends, with ``timeouts`` set at those formerly unflagged ends.

    ``env_id`` (default: ``batch.env_id``) names a registered Gymnasium env: its spaces are
    used, the data must fit them, and its spec is stored. An unknown explicit ``env_id``
    raises ``EnvError``; without a usable env, Box spaces are built from the data. The
    observation space is declared float32, the dtype of the stored observations.

    The dataset's author is ``author``, else the batch's ``author`` attribute, else
    ``bail <version>``; its description says how the batch was collected (``describe_for_minari``).
    An existing id raises ``DatasetError`` unless ``overwrite``, which replaces it (the old
    dataset is restored if the write fails); a failed write removes the partial dataset.
    """
    where = MINARI_PREFIX + dataset_id
    path = check_new_minari(dataset_id, overwrite)

    env = _make_env(env_id, batch.env_id)
    try:
        batch, obs_space, act_space = _fitted_to_env(batch, env, where)
        attrs = dict(batch.attrs, **({"env_id": env.spec.id} if env is not None else {}))
        try:
            attrs_json = json.dumps(attrs, default=json_default)
        except TypeError as e:
            raise DatasetError(f"{where}: metadata is not JSON-serialisable ({e})") from e
        buffers = _episode_buffers(batch, step_infos)
        if author is None:
            author = str(attrs.get("author") or f"bail {attrs.get('version') or bail_version()}")
        with _replacing(path, where):
            _create_dataset(dataset_id, buffers, env, obs_space, act_space, attrs, attrs_json, author,
                            describe_for_minari(batch))
    finally:
        if env is not None:
            env.close()


def _fitted_to_env(batch: Batch, env: Any, where: str) -> tuple[Batch, Any, Any]:
    """``(validated batch, observation space, action space)``: the env's flat Box spaces (observations
    declared float32), which the data must fit, or without an env unbounded Boxes of the data's
    widths. Raises EnvError for an env whose spaces are not flat Boxes."""
    import gymnasium as gym

    if env is None:
        batch = validate_batch(batch, source=where)
        obs_space = gym.spaces.Box(-np.inf, np.inf, batch.observations.shape[1:], np.float32)
        act_space = gym.spaces.Box(-np.inf, np.inf, batch.actions.shape[1:], np.float32)
        return batch, obs_space, act_space
    obs_space, act_space = env.observation_space, env.action_space
    if not all(isinstance(s, gym.spaces.Box) and len(s.shape) == 1 for s in (obs_space, act_space)):
        raise EnvError(f"{env.spec.id}: only flat Box observation and action spaces can be exported")
    obs_space = _float32_box(obs_space)
    batch = validate_batch(batch, source=where, obs_dim=obs_space.shape[0],
                           act_low=act_space.low, act_high=act_space.high)
    return batch, obs_space, act_space


def _episode_buffers(batch: Batch, step_infos: dict[str, np.ndarray] | None) -> list[Any]:
    """Minari ``EpisodeBuffer`` s of the batch's episodes (split at ``batch.episode_ends()``), each
    with its final next_observation appended and an unflagged end stored as a truncation."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    ends = np.flatnonzero(batch.episode_ends())
    starts = np.concatenate([[0], ends[:-1] + 1])
    buffers = []
    for k, (s, end) in enumerate(zip(starts, ends)):
        steps = slice(s, end + 1)
        truncations = batch.timeouts[steps].copy()
        truncations[-1] |= not batch.terminals[end]
        buffers.append(EpisodeBuffer(
            id=k,
            observations=np.concatenate([batch.observations[steps],
                                         batch.next_observations[end:end + 1]]),
            actions=batch.actions[steps], rewards=batch.rewards[steps],
            terminations=batch.terminals[steps].copy(), truncations=truncations,
            infos={key: _padded(np.asarray(arr)[steps]) for key, arr in (step_infos or {}).items()} or None))
    return buffers


def _create_dataset(dataset_id: str, buffers: list[Any], env: Any, obs_space: Any, act_space: Any,
                    attrs: dict[str, Any], attrs_json: str, author: str, description: str) -> None:
    """Write the episode buffers as Minari dataset ``dataset_id``, with the env's reference scores
    if it has any, and the batch's attrs (``attrs_json``) under ``ATTRS_KEY``."""
    import minari

    with warnings.catch_warnings():  # minari nags about every optional metadata field
        warnings.filterwarnings("ignore", message=r".*(is set to None|env_spec is None)")
        ref = reference_scores(env.spec.id if env is not None else None)
        dataset = minari.create_dataset_from_buffers(
            dataset_id, buffers, env=env, observation_space=obs_space,
            ref_min_score=None if ref is None else ref[0], ref_max_score=None if ref is None else ref[1],
            action_space=act_space, algorithm_name=str(attrs.get("agent", "bail")),
            author=author, description=description,
            data_format="hdf5", jpeg_encoding=False)
        dataset.storage.update_metadata({ATTRS_KEY: attrs_json})


@contextmanager
def _replacing(path: Path, where: str) -> Iterator[None]:
    """Around the writing of a dataset at ``path``: an old dataset there is set aside, and deleted
    once the write succeeds; a failed write removes the partial dataset and puts the old one back.
    OSError and ValueError from the write become DatasetError."""
    old = None
    if path.exists():
        old = path.with_name(f"{path.name}.replaced")
        shutil.rmtree(old, ignore_errors=True)
        path.rename(old)
    try:
        yield
    except BaseException as e:
        shutil.rmtree(path, ignore_errors=True)
        if old is not None:
            old.rename(path)
        if isinstance(e, (OSError, ValueError)):
            raise DatasetError(f"{where}: cannot write ({one_line(e)})") from e
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _padded(a: np.ndarray) -> np.ndarray:
    """``a`` with one padding row at the end (NaN for floats, −1 otherwise)."""
    return np.concatenate([a, np.full((1, *a.shape[1:]), np.nan if a.dtype.kind == "f" else -1, a.dtype)])


def bail_version() -> str:
    """bail's version, the default author of an exported dataset."""
    from bail import __version__

    return __version__


def _make_env(explicit: str | None, from_attrs: str | None) -> Any:
    """The Gymnasium env to export with, or None.

    An explicit id must be registered and constructible (else ``EnvError``); an id taken from
    the batch's attrs is only a hint, dropped with a warning if it cannot be used (e.g. logs
    from a real system).
    """
    import gymnasium as gym

    env_id = explicit or from_attrs
    if env_id is None:
        return None
    try:
        if env_id not in gym.registry:
            raise EnvError(f"unknown environment id {env_id!r} (not registered with Gymnasium)")
        try:
            return gym.make(env_id)
        except Exception as e:
            raise EnvError(f"{env_id}: cannot create the environment ({one_line(e)})") from e
    except EnvError as e:
        if explicit is not None:
            raise
        warnings.warn(f"exporting without an environment spec: {e}", stacklevel=3)
        return None
