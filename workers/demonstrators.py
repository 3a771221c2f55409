"""Demonstrators brought in by the user (docs/DEMONSTRATIONS.md): reading and checking them.

Plain functions of files and an env id; no database, no Ray. The coordinator calls them at config
time and when it creates a run (`orchestrator.demonstrators`).

- `import_sb3(path, env_id, ...)`: a stable-baselines3 model zip, with its pickled
  `VecNormalize`, or an rl-baselines3-zoo experiment folder, as this system's model artifact
  (`workers.model_bytes.dump_model`), after checking its spaces against the env.
- `read_actions(path, env_id)`: recorded play (JSON), every episode replayed from its reset seed.
- `read_minari(path, env_id)`: a local Minari dataset, replayed the same way.
- `read_features(path, env_id, features)`: a CSV of per-episode costs, taken as given.
- `replay(env_id, seed, actions, ...)`: one recorded episode replayed: exact components.

Every problem with the input raises `DemonstratorError` (a `ValueError`), its message naming the
file and, where there is one, the episode.

Security: `import_sb3` unpickles (stable-baselines3 keeps parts of a model, and `VecNormalize`
all of itself, as pickles, and unpickling runs whatever code the bytes name). It reads only the
files the user named, and checks the spaces from the zip's JSON before unpickling anything; load
only files you trust. The other readers parse JSON, CSV and Minari's HDF5 or Arrow files only.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import numbers
import pickle
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecNormalize

from workers.envs import adapter_for, horizon, make
from workers.export import zoo_env_name
from workers.learners import ALGORITHMS, LEARNERS
from workers.model_bytes import NormStats, dump_model, model_hash
from workers.rollout import EpisodeRecord, rollout
from workers.specs import TrainSpec, training_versions

__all__ = [
    "RETURN_TOLERANCE",
    "DemonstratorError",
    "ImportedPolicy",
    "fits_learner",
    "import_sb3",
    "read_actions",
    "read_features",
    "read_minari",
    "replay",
    "sha256_of",
]

RETURN_TOLERANCE = 1e-6
"""A replayed episode's return may differ from the recorded one by this much (absolute, plus
1e-9 relative): float sums in another order, nothing more."""
OUTCOMES = ("success", "failure", "time_limit")


class DemonstratorError(ValueError):
    """A demonstrator that cannot be used; the message says which file (and episode) and why."""


def sha256_of(path: Path) -> str:
    """sha256 of a file's bytes; of a folder: of every file's relative path and sha256, sorted."""
    if path.is_file():
        return hashlib.sha256(path.read_bytes()).hexdigest()
    digest = hashlib.sha256()
    for item in sorted(p for p in path.rglob("*") if p.is_file()):
        digest.update(item.relative_to(path).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(item.read_bytes()).digest())
    return digest.hexdigest()


# stable-baselines3 models ------------------------------------------------------------------------


@dataclass(frozen=True)
class ImportedPolicy:
    """An SB3 model as this system's artifact, and where it came from."""

    data: bytes = field(repr=False)
    model_hash: str
    algo: str
    timesteps: int
    source: Path
    """the zip that was read"""
    source_hash: str
    """sha256 of that zip"""
    vecnormalize: Path | None


def _zoo_layout(folder: Path, env_id: str) -> tuple[Path, Path | None]:
    """The model zip and the VecNormalize pickle (if any) of a zoo experiment folder
    (`<algo>/<env>_<n>/`, holding `<env>.zip` and `<env>/vecnormalize.pkl`, `config.yml`)."""
    name = zoo_env_name(env_id)
    model = folder / f"{name}.zip"
    if not model.is_file():
        raise DemonstratorError(
            f"{folder}: not an rl-baselines3-zoo experiment folder for {env_id} (no {name}.zip)"
        )
    norm = folder / name / "vecnormalize.pkl"
    return model, norm if norm.is_file() else None


def _sb3_data(path: Path) -> dict[str, Any]:
    """The zip's `data` entry: JSON, read without unpickling anything."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError) as exc:
        raise DemonstratorError(f"{path}: not a stable-baselines3 model zip ({exc})") from None
    if not isinstance(data, dict):
        raise DemonstratorError(f"{path}: not a stable-baselines3 model zip (bad `data`)")
    return data


def _sb3_algo(data: dict[str, Any]) -> str | None:
    """The algorithm of a zip's data, when it tells (its policy class's module, or PPO's
    `clip_range`), else None."""
    policy = data.get("policy_class")
    module = str(policy.get("__module__", "")) if isinstance(policy, dict) else ""
    for learner in LEARNERS:
        if learner.policy_module is not None and module.startswith(learner.policy_module):
            return learner.name
    if "clip_range" in data:
        return "ppo"
    return None


def _stored_shape(data: dict[str, Any], key: str) -> tuple[int, ...] | None:
    entry = data.get(key)
    shape = entry.get("_shape") if isinstance(entry, dict) else None
    return tuple(int(n) for n in shape) if isinstance(shape, list) else None


def _env_spaces(env_id: str) -> tuple[gym.Space[Any], gym.Space[Any]]:
    env = make(env_id)
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def _check_spaces(
    where: Path,
    env_id: str,
    shapes: tuple[tuple[int, ...] | None, tuple[int, ...] | None],
    spaces: tuple[gym.Space[Any], gym.Space[Any]],
) -> None:
    for what, got, space in zip(("observations", "actions"), shapes, spaces, strict=True):
        if got is not None and tuple(got) != space.shape:
            raise DemonstratorError(
                f"{where}: the model's {what} have shape {tuple(got)}, {env_id}'s have "
                f"{space.shape}: a model for another env?"
            )


def _read_vecnormalize(path: Path, obs_shape: tuple[int, ...] | None) -> VecNormalize:
    """A pickled VecNormalize (as SB3 and the zoo save it; unpickling runs code: see the module
    docstring), checked against the env's observation shape."""
    if not path.is_file():
        raise DemonstratorError(f"vecnormalize: no such file {str(path)!r}")
    try:
        with path.open("rb") as f:
            venv = pickle.load(f)
    except Exception as exc:  # a pickle can raise anything
        raise DemonstratorError(f"{path}: cannot unpickle it ({exc})") from None
    if not isinstance(venv, VecNormalize):
        raise DemonstratorError(f"{path}: holds a {type(venv).__name__!r}, not a VecNormalize")
    try:
        stats = NormStats.from_vecnormalize(venv)
    except (TypeError, AttributeError) as exc:
        raise DemonstratorError(f"{path}: {exc}") from None
    if obs_shape is not None and stats.obs_mean.shape != obs_shape:
        raise DemonstratorError(
            f"{path}: normalises observations of shape {stats.obs_mean.shape}, the env's have "
            f"{obs_shape}"
        )
    return venv


def import_sb3(
    path: Path, env_id: str, *, algo: str | None = None, vecnormalize: Path | None = None
) -> ImportedPolicy:
    """An SB3 model zip (of any learner of `workers.learners`), or a zoo experiment folder, as
    this system's artifact.

    The algorithm is `algo`, else read from the zip's data, else the zoo folder's parent
    (`<algo>/<env>_<n>/`). The observation and action shapes are checked against `env_id`
    from the zip's JSON before anything is unpickled, then again on the loaded model."""
    source, zoo_algo = path, None
    if path.is_dir():
        source, found = _zoo_layout(path, env_id)
        vecnormalize = vecnormalize or found
        zoo_algo = path.parent.name if path.parent.name in ALGORITHMS else None
    elif not path.is_file():
        raise DemonstratorError(f"no such file {str(path)!r}")
    data = _sb3_data(source)
    detected = _sb3_algo(data)
    if algo is not None and detected is not None and algo != detected:
        raise DemonstratorError(f"{source}: holds a {detected} model, not {algo}")
    algo = algo or detected or zoo_algo
    if algo is None:
        raise DemonstratorError(
            f"{source}: cannot tell its algorithm from the zip; set `algo` "
            f"({', '.join(ALGORITHMS)})"
        )
    spaces = _env_spaces(env_id)
    _check_spaces(
        source,
        env_id,
        (_stored_shape(data, "observation_space"), _stored_shape(data, "action_space")),
        spaces,
    )
    try:
        model = ALGORITHMS[algo].load(source, device="cpu")
    except Exception as exc:  # unpickling and SB3's checks raise many kinds
        raise DemonstratorError(
            f"{source}: stable-baselines3 cannot load it as {algo}: {exc}"
        ) from None
    _check_spaces(source, env_id, (model.observation_space.shape, model.action_space.shape), spaces)
    norm = None if vecnormalize is None else _read_vecnormalize(vecnormalize, spaces[0].shape)
    source_hash = sha256_of(source)
    meta = {
        "algo": algo,
        "env_id": env_id,
        "timesteps": int(model.num_timesteps),
        "seed": None,
        "weights": {},
        "hyperparams": {},
        "parent_hash": None,
        "imported": {
            "kind": "sb3",
            "sha256": source_hash,
            "vecnormalize_sha256": None if vecnormalize is None else sha256_of(vecnormalize),
        },
        "versions": training_versions(),
    }
    artifact = dump_model(model, norm, meta=meta)
    return ImportedPolicy(
        data=artifact,
        model_hash=model_hash(artifact),
        algo=algo,
        timesteps=int(model.num_timesteps),
        source=source,
        source_hash=source_hash,
        vecnormalize=vecnormalize,
    )


def fits_learner(artifact: bytes, *, env_id: str, algo: str, hyperparams: dict[str, Any]) -> None:
    """Raise `DemonstratorError` unless the run's learner (`algo`, `hyperparams`) can warm-start
    from `artifact`: the same algorithm, parameters of the same shapes, the same normalisation."""
    from workers.training import build_model

    try:
        spec = TrainSpec(
            env_id=env_id, weights={}, seed=0, timesteps=1, algo=algo,
            hyperparams=hyperparams, parent=artifact,
        )  # fmt: skip
        build_model(spec).venv.close()
    except ValueError as exc:
        # torch lists every mismatch on its own line: the first one says enough
        reason = " ".join(line.strip() for line in str(exc).splitlines()[:2])
        raise DemonstratorError(f"the run's learner cannot start from it ({reason})") from None


# Recorded play: replay ---------------------------------------------------------------------------


def _action(value: Any, space: gym.Space[Any], label: str, step: int) -> np.ndarray:
    """One recorded action as the env takes it: JSON numbers are float64 (exact for actions
    recorded as float32 or float64), integer spaces keep their dtype."""
    dtype = np.float64 if np.issubdtype(space.dtype, np.floating) else space.dtype
    try:
        action = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise DemonstratorError(f"{label}: action {step} is not numeric: {value!r}") from None
    if action.shape != space.shape:
        raise DemonstratorError(
            f"{label}: action {step} has shape {action.shape}, the env's actions have {space.shape}"
        )
    if not np.all(np.isfinite(action)):
        raise DemonstratorError(f"{label}: action {step} is not finite: {value!r}")
    return action


def replay(
    env_id: str,
    seed: int,
    actions: Sequence[Any],
    *,
    label: str,
    recorded_return: float | None = None,
    recorded_terminated: bool | None = None,
) -> EpisodeRecord:
    """Replay recorded actions from `reset(seed=seed)`: the episode with exact components.

    Refused (naming `label`) when an action has the wrong shape, or when the replay diverges
    from the record: the env ends the episode before the last action, or not on it, or the
    return differs from `recorded_return` beyond `RETURN_TOLERANCE`, or it ends by termination
    where the record was truncated (or the other way round)."""
    env = make(env_id)
    try:
        steps = [_action(a, env.action_space, label, i) for i, a in enumerate(actions)]
        if not steps:
            raise DemonstratorError(f"{label}: no actions")
        queue = iter(steps)
        done = rollout(lambda _obs: next(queue), env, env_id, seed, max_steps=len(steps))
    finally:
        env.close()
    record = done.record
    diverges = f"{label}: the replay diverges from the record:"
    if record.length < len(steps):
        raise DemonstratorError(
            f"{diverges} the env ended the episode after {record.length} of its "
            f"{len(steps)} actions"
        )
    if not done.ended:
        raise DemonstratorError(f"{diverges} the episode goes on after its {len(steps)} actions")
    if recorded_return is not None and not math.isclose(
        record.env_return, recorded_return, rel_tol=1e-9, abs_tol=RETURN_TOLERANCE
    ):
        raise DemonstratorError(
            f"{diverges} return {record.env_return!r}, recorded {recorded_return!r}"
        )
    terminated = record.outcome != "time_limit"
    if recorded_terminated is not None and terminated != recorded_terminated:
        ended, recorded = ("terminated", "truncated") if terminated else ("truncated", "terminated")
        raise DemonstratorError(f"{diverges} the replay is {ended}, the record {recorded}")
    return record


def _is_number(x: object) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


_EPISODE_KEYS = frozenset({"seed", "actions", "return", "length"})


def read_actions(path: Path, env_id: str) -> list[EpisodeRecord]:
    """Recorded play, `{"env_id": ..., "episodes": [{"seed": s, "actions": [[...], ...],
    "return": r}, ...]}` (`return` and `length` optional, checked when given), every episode
    replayed from its reset seed (`replay`)."""
    try:
        document = json.loads(path.read_text())
    except FileNotFoundError:
        raise DemonstratorError(f"no such file {str(path)!r}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise DemonstratorError(f"{path}: not JSON ({exc})") from None
    if not isinstance(document, dict) or not isinstance(document.get("episodes"), list):
        raise DemonstratorError(f'{path}: expected {{"env_id": ..., "episodes": [...]}}')
    if document.get("env_id") != env_id:
        raise DemonstratorError(
            f"{path}: recorded on {document.get('env_id')!r}, the run's env is {env_id!r}"
        )
    if not document["episodes"]:
        raise DemonstratorError(f"{path}: no episodes")
    records = []
    for i, episode in enumerate(document["episodes"]):
        label = f"{path}: episode {i}"
        if not isinstance(episode, dict):
            raise DemonstratorError(f"{label}: expected an object with seed and actions")
        unknown = sorted(set(episode) - _EPISODE_KEYS)
        if unknown:
            raise DemonstratorError(f"{label}: unknown key {unknown[0]!r}")
        seed, actions = episode.get("seed"), episode.get("actions")
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise DemonstratorError(f"{label}: seed must be an integer >= 0, got {seed!r}")
        if not isinstance(actions, list):
            raise DemonstratorError(f"{label}: actions must be a list of actions")
        recorded = episode.get("return")
        if recorded is not None and not _is_number(recorded):
            raise DemonstratorError(f"{label}: return must be a number, got {recorded!r}")
        length = episode.get("length")
        if length is not None and length != len(actions):
            raise DemonstratorError(f"{label}: length {length!r}, but {len(actions)} actions")
        label = f"{label} (seed {seed})"
        records.append(replay(env_id, seed, actions, label=label, recorded_return=recorded))
    return records


def read_minari(dataset: str, env_id: str) -> tuple[list[EpisodeRecord], Path]:
    """A local Minari dataset (an id as `minari.load_dataset` takes it, under
    `MINARI_DATASETS_PATH`, or a dataset folder), every episode replayed from its recorded seed
    and checked against its recorded rewards and ending; returns the episodes and the dataset's
    data folder. A dataset without seeds is refused: it cannot be replayed."""
    try:
        import minari
    except ImportError:
        raise DemonstratorError(
            "kind = 'minari' needs the minari package: pip install 'minsub-orch[demonstrators]'"
        ) from None
    folder = Path(dataset).expanduser()
    try:
        if folder.is_dir():
            data = folder / "data" if (folder / "data").is_dir() else folder
            loaded = minari.MinariDataset(data)
        else:
            loaded = minari.load_dataset(dataset)
            data = Path(loaded.storage.data_path)
    except Exception as exc:  # minari raises FileNotFoundError, ValueError, KeyError, OSError...
        raise DemonstratorError(f"minari dataset {dataset!r}: {exc}") from None
    recorded_on = loaded.env_spec.id if loaded.env_spec is not None else None
    if recorded_on is not None and recorded_on != env_id:
        raise DemonstratorError(
            f"minari dataset {dataset!r}: recorded on {recorded_on!r}, the run's env is {env_id!r}"
        )
    indices = loaded.episode_indices
    metadata = list(loaded.storage.get_episode_metadata(indices))
    if not metadata:
        raise DemonstratorError(f"minari dataset {dataset!r}: no episodes")
    records = []
    for meta, episode in zip(metadata, loaded.iterate_episodes(indices), strict=True):
        label = f"minari dataset {dataset!r}: episode {episode.id}"
        seed = meta.get("seed")
        if seed is None:
            raise DemonstratorError(
                f"{label} has no recorded seed, so it cannot be replayed (record with "
                "DataCollector.reset(seed=...) or its automatic seeds)"
            )
        actions = np.asarray(episode.actions)
        records.append(
            replay(
                env_id,
                int(seed),
                list(actions),
                label=f"{label} (seed {int(seed)})",
                recorded_return=math.fsum(float(r) for r in episode.rewards),
                recorded_terminated=bool(episode.terminations[-1]),
            )
        )
    return records, data


# Cost tables -------------------------------------------------------------------------------------


def _number(text: str | None, label: str, column: str) -> float:
    try:
        value = float(text or "")
    except ValueError:
        raise DemonstratorError(f"{label}: column {column!r}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise DemonstratorError(f"{label}: column {column!r}: not finite: {text!r}")
    return value


def read_features(path: Path, env_id: str, features: Sequence[str]) -> list[EpisodeRecord]:
    """A CSV with one row per episode: `episode` (a label), one column per feature of F with the
    raw episode cost c_k, and optionally other components of the env, `length` and `outcome`
    (for padding) and `return`. Taken as given; a missing `length` is the horizon, a missing
    `outcome` is `time_limit` (so nothing is padded) and a missing `return` is minus the sum of
    the given costs."""
    components = adapter_for(env_id).components
    steps = horizon(env_id)
    try:
        with path.open(newline="") as f:
            table = list(csv.reader(f))
    except FileNotFoundError:
        raise DemonstratorError(f"no such file {str(path)!r}") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DemonstratorError(f"{path}: not a CSV file ({exc})") from None
    if not table:
        raise DemonstratorError(f"{path}: empty")
    header, body = [c.strip() for c in table[0]], table[1:]
    missing = [c for c in ("episode", *features) if c not in header]
    if missing:
        raise DemonstratorError(
            f"{path}: no column {missing[0]!r} (needs `episode` and every feature of F: "
            f"{', '.join(features)})"
        )
    allowed = {"episode", "length", "outcome", "return", *components}
    unknown = [c for c in header if c not in allowed]
    if unknown or len(set(header)) != len(header):
        what = f"unknown column {unknown[0]!r}" if unknown else "a column named twice"
        raise DemonstratorError(
            f"{path}: {what} (columns: episode, the env's components "
            f"{', '.join(components)}, length, outcome, return)"
        )
    if not body:
        raise DemonstratorError(f"{path}: no episodes")
    records, seen = [], set()
    for line, cells in enumerate(body, start=2):
        if len(cells) != len(header):
            raise DemonstratorError(
                f"{path}: line {line}: {len(cells)} cells, {len(header)} columns"
            )
        row = dict(zip(header, (c.strip() for c in cells), strict=True))
        label = f"{path}: line {line} (episode {row['episode']!r})"
        if row["episode"] in seen:
            raise DemonstratorError(f"{label}: episode named twice")
        seen.add(row["episode"])
        records.append(_feature_row(row, label, env_id, components, steps))
    return records


def _feature_row(
    row: dict[str, str], label: str, env_id: str, components: Sequence[str], steps: int
) -> EpisodeRecord:
    """One row of a cost table (`read_features`) as an episode."""
    costs = {c: _number(row[c], label, c) for c in row if c in components}
    length = steps
    if row.get("length"):
        value = _number(row["length"], label, "length")
        if not value.is_integer() or not 1 <= value <= steps:
            raise DemonstratorError(
                f"{label}: length must be an integer in [1, {steps}], got {row['length']!r}"
            )
        length = int(value)
    outcome = row.get("outcome") or "time_limit"
    if outcome not in OUTCOMES:
        raise DemonstratorError(f"{label}: outcome must be one of {', '.join(OUTCOMES)}")
    env_return = (
        _number(row["return"], label, "return")
        if row.get("return")
        else 0.0 - math.fsum(costs.values())
    )
    return EpisodeRecord(
        env_id=env_id,
        seed=-1,
        length=length,
        env_return=env_return,
        costs=costs,
        outcome=outcome,
        horizon=steps,
    )
