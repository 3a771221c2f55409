"""What a job is: `TrainSpec` (one training) inside `JobSpec` (a training and its evaluation).

A `JobSpec` is the one job type end to end: the coordinator builds it, the database stores
`to_json()` (`jobs.spec`), the coordinator rebuilds it with `from_json` at dispatch, and the
worker runs it. Its identity is `JobSpec.key(parent_hash)`: the sha256 of what the job yields,
so that equal keys, in any run of a database, are one training (`reuse_trainings`).

Identity (one definition, `_identity`, over canonical JSON): the spec with the *effective*
hyperparameters (defaults resolved, so that a changed default never matches and a spelled-out
default always does), the parent named by its artifact hash (not this database's row id), and
the versions of the libraries that train (an upgrade trains again) and the numeric pin, and the
evaluation protocol
(`EVALUATION_PROTOCOL`: a change of how episodes run evaluates again). Where a training saves
(`checkpoint_dir`, `checkpoint_every`) and logs (`tensorboard_dir`) is not what it is, and is
left out. A training's own identity (`TrainSpec.identity`, the same definition without the
evaluation) names its checkpoints.

Importing this module, or unpickling a spec, loads no torch or stable-baselines3 (they are imported
where a spec is validated or keyed), so that a Ray task that does not train stays light
(`workers.outcome`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from workers import numerics
from workers.envs import adapter_for

_MAX_SEED = 2**31 - 1
_TRAINING_LIBRARIES = ("minsub-orch", "torch", "stable-baselines3", "gymnasium", "numpy")


EVALUATION_PROTOCOL = 2
"""How `workers.training.evaluate` runs episodes, part of every job's key: 2 is one env per
episode. Keys of earlier versions (one env for all of a job's seeds, whose episodes depended on
the episodes before them) lack it, so their episodes are never reused."""


@functools.cache
def library_versions() -> dict[str, str]:
    """The versions of the libraries this process runs (read once: every job's key uses them).

    Ray is recorded on the run but is not part of any identity: it dispatches, it does not
    train."""
    from importlib.metadata import PackageNotFoundError, version

    found = {}
    for name in (*_TRAINING_LIBRARIES, "ray"):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "not installed"
    return found


def training_versions() -> dict[str, str]:
    """What decides what a training computes: the versions of `library_versions` less Ray, and
    the numeric pin (`workers.numerics.pin_text`: a pinned training and a native one are other
    trainings, and a job trained before the pin is never reused by a pinned run)."""
    found = {k: v for k, v in library_versions().items() if k in _TRAINING_LIBRARIES}
    return found | {"numerics": numerics.pin_text()}


def _identity(what: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def _is_int(x: object) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


@dataclass(frozen=True)
class TrainSpec:
    """One training. Validated on construction: `ValueError` naming the field."""

    env_id: str
    weights: Mapping[str, float]  # component -> weight; unlisted components get 1.0 (u_k)
    seed: int
    timesteps: int  # > 0
    algo: str = "ppo"  # "ppo" | "td3" | "sac"
    hyperparams: Mapping[str, Any] = field(default_factory=dict)  # overrides over the defaults
    parent: bytes | None = field(default=None, repr=False)  # a model artifact to warm-start from
    checkpoint_dir: str | None = None  # periodic checkpoints; resume from the latest if present
    checkpoint_every: int = 0  # timesteps; 0 = off; `train` needs `checkpoint_dir` when on
    # (a stored job's spec names the period; where an attempt checkpoints is decided at dispatch)
    tensorboard_dir: str | None = None  # SB3's TensorBoard logs go here (not identity)

    def __post_init__(self) -> None:
        from workers import hyperparams as hp_mod

        if not isinstance(self.algo, str) or self.algo not in hp_mod.ALGORITHMS:
            known = sorted(hp_mod.ALGORITHMS)
            raise ValueError(f"algo: unknown algorithm {self.algo!r}; known: {known}")
        if not isinstance(self.env_id, str):
            raise ValueError(f"env_id: must be a string, got {self.env_id!r}")
        try:
            components = adapter_for(self.env_id).components
        except ValueError as exc:
            raise ValueError(f"env_id: {exc}") from None
        object.__setattr__(self, "weights", _check_weights(self.weights, components))
        if not _is_int(self.seed) or not 0 <= int(self.seed) <= _MAX_SEED:
            raise ValueError(f"seed: must be an integer in [0, {_MAX_SEED}], got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        if not _is_int(self.timesteps) or int(self.timesteps) <= 0:
            raise ValueError(f"timesteps: must be an integer > 0, got {self.timesteps!r}")
        object.__setattr__(self, "timesteps", int(self.timesteps))
        if not isinstance(self.hyperparams, Mapping):
            raise ValueError(f"hyperparams: must be a mapping, got {type(self.hyperparams)}")
        overrides = hp_mod.check_overrides(self.algo, self.env_id, self.hyperparams)
        object.__setattr__(self, "hyperparams", overrides)
        if not _is_int(self.checkpoint_every) or self.checkpoint_every < 0:
            raise ValueError(
                f"checkpoint_every: must be an integer >= 0, got {self.checkpoint_every!r}"
            )
        if self.parent is not None:
            _check_parent(self.parent, self.algo)

    def resolved_hyperparams(self) -> dict[str, Any]:
        """The effective hyperparameters: defaults for (algo, env_id), then `hyperparams`."""
        from workers import hyperparams as hp_mod

        return hp_mod.resolve(self.algo, self.env_id, self.hyperparams)

    def _what(self, parent_hash: str | None) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "algo": self.algo,
            "weights": dict(self.weights),
            "seed": self.seed,
            "timesteps": self.timesteps,
            "hyperparams": self.resolved_hyperparams(),
            "parent_hash": parent_hash,
            "versions": training_versions(),
        }

    def identity(self) -> str:
        """sha256 of what this training computes (module docstring); names its checkpoints."""
        from workers.model_bytes import model_hash

        return _identity(self._what(None if self.parent is None else model_hash(self.parent)))


def _check_weights(weights: object, components: Sequence[str]) -> dict[str, float]:
    if not isinstance(weights, Mapping):
        raise ValueError(f"weights: must be a mapping component -> weight, got {type(weights)}")
    out: dict[str, float] = {}
    for key, value in weights.items():
        if key not in components:
            raise ValueError(
                f"weights: unknown component {key!r}; components: {', '.join(components)}"
            )
        if not isinstance(value, numbers.Real) or isinstance(value, bool):
            raise ValueError(f"weights: {key} must be a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ValueError(f"weights: {key} must be finite, got {value!r}")
        out[str(key)] = float(value)
    return out


def _check_parent(parent: object, algo: str) -> None:
    from workers.model_bytes import read_meta

    if not isinstance(parent, bytes):
        raise ValueError(f"parent: must be model bytes, got {type(parent).__name__}")
    try:
        meta = read_meta(parent)
    except (ValueError, KeyError) as exc:
        raise ValueError(f"parent: {exc}") from None
    if meta.get("algo") != algo:
        raise ValueError(f"parent: was trained with {meta.get('algo')!r}, this spec uses {algo!r}")


@dataclass(frozen=True)
class JobSpec:
    """One job: a training (or none), then an evaluation on `eval_seeds` of `env_id` and of
    `eval_env_ids`. Without `train`, the job evaluates its parent model as it is (a held-out
    report, ALGORITHM.md section 7.1): the parent's bytes are then `parent`, not `train.parent`.

    Example (the stored form and back)::

        spec = JobSpec(train=TrainSpec("minsub/CursorPointing-v0", {}, 1, 256), eval_seeds=(7,))
        assert JobSpec.from_json(spec.to_json()) == spec
    """

    train: TrainSpec | None
    eval_seeds: tuple[int, ...]
    eval_env_ids: tuple[str, ...] = ()  # extra evaluation envs beyond env_id
    parent_model_id: int | None = None
    """the stored model the job starts from (a row id of one database: not identity)"""
    env_id: str = ""
    """the evaluation env; default (and, with `train`, necessarily) `train.env_id`"""
    parent: bytes | None = field(default=None, repr=False)
    """without `train`: the bytes of the model to evaluate (they arrive at dispatch)"""

    def __post_init__(self) -> None:
        if self.train is None:
            if self.parent_model_id is None or not self.env_id:
                raise ValueError("train: an evaluation-only job names its model and its env_id")
        elif not isinstance(self.train, TrainSpec):
            raise ValueError(f"train: must be a TrainSpec, got {type(self.train).__name__}")
        elif self.env_id not in ("", self.train.env_id):
            raise ValueError(f"env_id: {self.env_id!r} differs from train.env_id")
        else:
            object.__setattr__(self, "env_id", self.train.env_id)
        seeds = tuple(self.eval_seeds)
        if not seeds or not all(_is_int(s) and 0 <= int(s) <= _MAX_SEED for s in seeds):
            raise ValueError(
                f"eval_seeds: must be non-empty integers >= 0, got {self.eval_seeds!r}"
            )
        object.__setattr__(self, "eval_seeds", tuple(int(s) for s in seeds))
        env_ids = tuple(self.eval_env_ids)
        for env_id in (self.env_id, *env_ids):
            try:
                adapter_for(env_id)
            except ValueError as exc:
                raise ValueError(f"eval_env_ids: {exc}") from None
        if len({self.env_id, *env_ids}) != len(env_ids) + 1:
            raise ValueError(f"eval_env_ids: duplicates, or the training env, in {env_ids}")
        object.__setattr__(self, "eval_env_ids", env_ids)

    def to_json(self) -> dict[str, Any]:
        """The stored form (`jobs.spec`): the overrides as given, the parent by model id."""
        evaluation = {
            "parent_model_id": self.parent_model_id,
            "eval_seeds": list(self.eval_seeds),
            "eval_env_ids": list(self.eval_env_ids),
        }
        if self.train is None:
            return {"env_id": self.env_id, "evaluate_only": True, **evaluation}
        return {
            "env_id": self.train.env_id,
            "algo": self.train.algo,
            "weights": dict(self.train.weights),
            "seed": self.train.seed,
            "timesteps": self.train.timesteps,
            "hyperparams": dict(self.train.hyperparams),
            **evaluation,
            "checkpoint_every": self.train.checkpoint_every,
        }

    @classmethod
    def from_json(
        cls,
        data: Mapping[str, Any],
        *,
        checkpoint_dir: str | None = None,
        tensorboard_dir: str | None = None,
    ) -> JobSpec:
        """A stored spec, with where this attempt checkpoints (used when `checkpoint_every` is
        on) and where its training writes TensorBoard logs (None: none). Neither is part of the
        job's key. The parent's bytes are not stored: see `with_parent`."""
        common = {
            "eval_seeds": tuple(data["eval_seeds"]),
            "eval_env_ids": tuple(data["eval_env_ids"]),
            "parent_model_id": data["parent_model_id"],
            "env_id": data["env_id"],
        }
        if data.get("evaluate_only"):
            return cls(train=None, **common)
        every = int(data["checkpoint_every"])
        train = TrainSpec(
            env_id=data["env_id"],
            weights=data["weights"],
            seed=data["seed"],
            timesteps=data["timesteps"],
            algo=data["algo"],
            hyperparams=data["hyperparams"],
            checkpoint_dir=checkpoint_dir if every else None,
            checkpoint_every=every,
            tensorboard_dir=tensorboard_dir,
        )
        return cls(train=train, **common)

    def with_parent(self, parent: bytes) -> JobSpec:
        """This job with its parent's bytes in place (validated like any spec)."""
        if self.train is None:
            return dataclasses.replace(self, parent=parent)
        return dataclasses.replace(self, train=dataclasses.replace(self.train, parent=parent))

    def key(self, parent_hash: str | None) -> str:
        """The job's identity (module docstring): equal keys are one training and evaluation.

        `parent_hash` is the stored artifact hash of `parent_model_id` (the bytes themselves
        travel only at dispatch)."""
        if self.train is None:
            what: dict[str, Any] = {
                "evaluate": parent_hash,
                "env_id": self.env_id,
                "versions": training_versions(),
            }
        else:
            what = self.train._what(parent_hash)
        what["eval_seeds"] = list(self.eval_seeds)
        what["eval_env_ids"] = list(self.eval_env_ids)
        what["evaluation"] = EVALUATION_PROTOCOL
        return _identity(what)
