"""The experiment config: one validated model, a docstring per field, TOML in, JSON on the run row.

Load order (later wins): the preset, the TOML file, the command-line flags. Validation needs no
database and no Ray, so bad input is refused before anything is written.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from importlib import resources
from typing import Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, model_validator

from minsub_core import MinSubParams
from orchestrator.evidence import SelectionRule
from orchestrator.preset_names import PRESETS
from orchestrator.seeding import eval_seeds, report_seeds
from orchestrator.tracker_names import TrackerName


class ConfigError(ValueError):
    """A config that cannot be run; the message says which field and why."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class NoviceConfig(_Strict):
    """One novice of the initial pool (the proposal's Algorithm 2)."""

    name: str
    """A label for people (shown by `pool` and in the database's pool events)."""
    weights: dict[str, float] = Field(default_factory=dict)
    """Reward weights by component; components not named get 1 (the environment's own reward)."""
    timesteps: int | None = Field(default=None, gt=0)
    """Training budget of this novice; default `pool.timesteps`."""


Algo = Literal["ppo", "td3", "sac", "tqc"]
"""A learner (`workers.learners.LEARNERS`: SB3's PPO, TD3 and SAC, sb3-contrib's TQC)."""
DemonstratorKind = Literal["sb3", "actions", "minari", "features"]
POLICY_KINDS = frozenset({"novice", "sb3"})
"""Member kinds that can act (evaluated on the run's seeds, possible warm-start parents)."""


class DemonstratorConfig(_Strict):
    """A member of R brought in by the user, not trained by the run (docs/DEMONSTRATIONS.md)."""

    name: str
    """A label for people, unique among the pool's novices and demonstrators."""
    kind: DemonstratorKind
    """`sb3`: a stable-baselines3 model zip (or an rl-baselines3-zoo experiment folder),
    evaluated by the run on its own seeds; `actions`: recorded play (reset seed and actions per
    episode, JSON), replayed in the env; `minari`: a local Minari dataset, replayed the same way;
    `features`: a CSV of per-episode costs, used as given."""
    path: str
    """The file (or folder) to read; relative paths are relative to the working directory. For
    `minari`, a dataset id as `minari.load_dataset` takes it (under `MINARI_DATASETS_PATH`) or a
    dataset folder."""
    algo: Algo | None = None
    """`sb3`: the algorithm of the zip; default: read from the zip's data."""
    vecnormalize: str | None = None
    """`sb3`: a pickled `VecNormalize` saved with the model (`vecnormalize.pkl`); a zoo folder's
    own is found without it."""

    @model_validator(mode="after")
    def _sb3_only(self) -> DemonstratorConfig:
        if self.kind != "sb3" and (self.algo is not None or self.vecnormalize is not None):
            raise ValueError(f"demonstrator {self.name!r}: algo and vecnormalize are for sb3 only")
        return self


class PoolConfig(_Strict):
    """How the reference pool R (and the first working set D) is made."""

    timesteps: int = Field(default=120_000, gt=0)
    """Default training budget of each novice."""
    algo: Algo | None = None
    """The novices' learner; default: the run's `algo`. PPO novices beside an off-policy learner
    (the `td3` preset) cost minutes where TD3's would cost hours, and R only needs their
    features; with another learner than the run's, `initial_learner` must be `scratch`."""
    hyperparams: dict[str, Any] | None = None
    """Overrides of the novices' learner's defaults; default: the run's `hyperparams` when the
    novices' learner is the run's, none otherwise."""
    novices: list[NoviceConfig] = Field(default_factory=list)
    """Novices trained under deliberately skewed weights, so that none is good on every feature."""
    demonstrators: list[DemonstratorConfig] = Field(default_factory=list)
    """Members brought in by the user (`[[pool.demonstrators]]`); R is the novices, then these,
    in config order (member rank = that position)."""
    size: int | None = Field(default=None, ge=1)
    """Largest size of the working set D under augmentation; default: the initial pool's size."""

    @model_validator(mode="after")
    def _members(self) -> PoolConfig:
        names = self.member_names()
        if not names:
            raise ValueError(
                "pool.novices and pool.demonstrators are both empty: the pool needs at least "
                "one novice or demonstrator"
            )
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"duplicate pool member name {duplicates[0]!r}")
        return self

    def member_names(self) -> list[str]:
        """The names of R's members, by member rank."""
        return [n.name for n in self.novices] + [d.name for d in self.demonstrators]

    def member_kinds(self) -> list[str]:
        """The kinds of R's members, by member rank: `novice`, or the demonstrator's kind."""
        return ["novice"] * len(self.novices) + [d.kind for d in self.demonstrators]

    def policy_ranks(self) -> frozenset[int]:
        """The ranks of R's members that can act (novices and `sb3` demonstrators)."""
        return frozenset(i for i, k in enumerate(self.member_kinds()) if k in POLICY_KINDS)


_CORE = MinSubParams()
"""The core's defaults, which `MinSubConfig`'s are (one place for each value)."""


class MinSubConfig(_Strict):
    """The constants of ALGORITHM.md section 4 (all in normalised feature units): the core's
    options (`minsub_core.MinSubParams`, whose defaults these take) and the run's starting
    point (`alpha0`, `w0`)."""

    lam: float = Field(default=_CORE.lam, ge=0)
    """lambda, the L2 regulariser of alpha in J."""
    alpha_min: float = Field(default=_CORE.alpha_min, ge=0)
    """Floor of alpha; 0 lets the loop stall (ALGORITHM.md section 4)."""
    alpha_max: float = Field(default=_CORE.alpha_max, gt=0)
    """Ceiling of alpha."""
    alpha0: float = Field(default=1.0, gt=0)
    """alpha of every feature at iteration 0 (clipped into [alpha_min, alpha_max])."""
    alpha_update: Literal["exact", "eg"] = _CORE.alpha_update
    """`exact`: the exact per-feature minimiser; `eg`: the proposal's exponentiated gradient."""
    eta0: float = Field(default=_CORE.eta0, ge=0)
    """Learning rate at iteration 0; eta_t = eta0 / sqrt(1 + t). 0 means no weight learning: w
    stays w0 (the control that separates learned weights from the selection among candidates;
    the `exact` alpha update still runs, `eg` freezes alpha too)."""
    sv_cap: float = Field(default=_CORE.sv_cap, gt=0, le=1)
    """Keep at most ceil(sv_cap * N) support vectors per feature (the proposal used 0.1)."""
    dominance_tol: float = Field(default=_CORE.dominance_tol, ge=0)
    """Tolerance of gamma's weak dominance, in normalised units."""
    w0: dict[str, float] | None = None
    """Initial weights of the features; default 1 each (the environment's own reward)."""

    def to_params(self) -> MinSubParams:
        """The core's options (`minsub_core.MinSubParams`) from these constants."""
        return MinSubParams(**{f.name: getattr(self, f.name) for f in dataclasses.fields(_CORE)})

    def initial_weights(self, features: Sequence[str]) -> dict[str, float]:
        """w_0 over `features`: `w0` when given, else 1 each."""
        return dict(self.w0) if self.w0 else {f: 1.0 for f in features}

    def initial_alpha(self) -> float:
        """alpha_0, clipped into [alpha_min, alpha_max]."""
        return min(max(self.alpha0, self.alpha_min), self.alpha_max)

    @model_validator(mode="after")
    def _alpha_range(self) -> MinSubConfig:
        if self.alpha_min > self.alpha_max:
            raise ValueError(f"alpha_min ({self.alpha_min}) exceeds alpha_max ({self.alpha_max})")
        if self.w0 is not None and any(v <= 0 for v in self.w0.values()):
            raise ValueError("every initial weight in w0 must be > 0")
        return self


class SelectionConfig(_Strict):
    """How many selection episodes a decision may spend (ALGORITHM.md section 7.2). The default,
    `max_episodes` equal to `eval_episodes`, is the fixed rule: every decision on the
    `eval_episodes` of each model's training job, on the means."""

    round_episodes: int = Field(default=5, ge=1)
    """Selection episodes added per round to each model still in contention."""
    max_episodes: int | None = Field(default=None, ge=1)
    """The most selection episodes a model gets (at least `eval_episodes`); unset, it is set to
    `eval_episodes` (the fixed rule) when the config is validated, so that a stored or shown
    config names it. Above it, decisions are sequential: the learner choice runs rounds with
    successive elimination, and best-so-far and the stop rule count gamma only where every
    margin holds at `confidence`."""
    confidence: float = Field(default=0.9, gt=0, lt=1)
    """The probability the sequential rule is built to keep the truly best candidate with, and
    that every margin of a gamma of 1 holds at (docs/DESIGN-NOTES.md measures it)."""


class FinalRetrainConfig(_Strict):
    """Learners trained from scratch under the run's final weights after its last iteration,
    compared with the best-so-far model by the same rule; the winner is the run's result
    (ALGORITHM.md 7.2). Off by default."""

    seeds: int = Field(default=0, ge=0)
    """How many (0: no final retraining), each with its own seed."""
    timesteps: int | None = Field(default=None, gt=0)
    """Training budget of each; default `candidate_timesteps`. Counted in the run's steps."""


class ExperimentConfig(_Strict):
    """A whole MinSub run (ALGORITHM.md sections 1 to 7)."""

    name: str | None = None
    """A label for people; runs are identified by their id."""
    env_id: str = "BipedalWalker-v3"
    """The gymnasium environment; it needs a reward-components adapter (`workers.envs`)."""
    features: list[str] | None = None
    """The feature set F; default: the adapter's (BipedalWalker: progress, torque, fall)."""
    fixed_weights: dict[str, float] = Field(default_factory=dict)
    """u_k: weights of components outside F (default 1 each)."""
    pad: bool = True
    """Length-fair features: pad rate components of failed episodes to the horizon."""
    algo: Algo = "ppo"
    """The stable-baselines3 learner (of the candidates and the final retraining; the novices'
    is `pool.algo`)."""
    hyperparams: dict[str, Any] = Field(default_factory=dict)
    """Overrides of the learner's default hyperparameters (rl-baselines3-zoo's, see workers)."""
    seed: int = Field(default=0, ge=0)
    """The run seed; every job's seed and the evaluation seeds are derived from it."""
    iterations: int = Field(default=5, ge=1)
    """T: the largest number of MinSub iterations."""
    candidates: int = Field(default=2, ge=1)
    """S: candidate trainings per iteration, each with its own seed."""
    min_candidates: int = Field(default=1, ge=1)
    """An iteration proceeds when at least this many of its candidates are done."""
    candidate_timesteps: int = Field(default=60_000, gt=0)
    """Training budget of each candidate."""
    warm_start: bool = True
    """Candidates continue from the previous iteration's chosen learner."""
    initial_learner: Literal["scratch", "best_pool"] = "scratch"
    """Where iteration 0's candidates start: from scratch, or from the pool model with the lowest
    w0 . f."""
    eval_episodes: int = Field(default=10, ge=1)
    """M: the selection episodes per model, on seeds common to every model of the run; every
    decision reads these and only these (ALGORITHM.md section 7.1)."""
    report_episodes: int = Field(default=20, ge=0)
    """Held-out report episodes of each iteration's chosen learner (0: none), on report seeds
    disjoint from the selection seeds; R is compared on the first `report_episodes` of its own
    report episodes. Reported, never decided on."""
    final_report_episodes: int = Field(default=100, ge=1)
    """Held-out report episodes of the run's result (the best-so-far model) and of every member
    of R, on the same report seeds: the run's reported result (`status RUN --json`'s `result`)."""
    extra_eval_envs: list[str] = Field(default_factory=list)
    """More environments every model is evaluated on (e.g. BipedalWalkerHardcore-v3)."""
    demonstrations: Literal["models", "trajectories"] = "models"
    """One demonstration vector per model (the mean of its episodes) or one per episode."""
    augmentation: bool = True
    """Gradual data augmentation: the chosen learner joins D, the worst demonstrator leaves."""
    combine: Literal["best", "mean"] = "best"
    """`best`: the lowest-J candidate is the learner; `mean`: all candidates' episodes form one."""
    patience: int = Field(default=2, ge=1)
    """Stop early when gamma is 1 for this many iterations in a row."""
    max_attempts: int = Field(default=2, ge=1)
    """A job whose training raises is tried at most this many times."""
    checkpoint_every: int = Field(default=0, ge=0)
    """Mid-training checkpoints every so many timesteps (0: off); a resubmitted job continues from
    its last one, at the price of bit-for-bit resume."""
    reuse_trainings: bool = True
    """A job whose training was already done in this database (same env, algorithm, weights,
    seed, budget, hyperparameters, parent model bytes and evaluation seeds; in any run) takes
    that model and its episodes instead of training again: trainings are deterministic given
    those. The job row names the job it reused. Off: every job trains."""
    trackers: list[TrackerName] = Field(default_factory=list)
    """Where each iteration is logged beside the database (README, "Tracking"): `tensorboard`
    (the MinSub scalars under `<storage>/run-N/tb/minsub`, each training's SB3 logs under
    `<storage>/run-N/tb/job-<id>`), `mlflow` (one MLflow run per run, at `MLFLOW_TRACKING_URI`,
    default `<storage>/mlflow.db`). `--tracker` adds to it. No tracker changes a decision or a
    job's key."""
    selection: SelectionConfig = Field(default_factory=SelectionConfig)
    """When a decision has read enough selection episodes (`[selection]`)."""
    final_retrain: FinalRetrainConfig = Field(default_factory=FinalRetrainConfig)
    """The final retraining (`[final_retrain]`)."""
    minsub: MinSubConfig = Field(default_factory=MinSubConfig)
    """The MinSub constants."""
    pool: PoolConfig = Field(
        default_factory=lambda: PoolConfig(novices=[NoviceConfig(name="default")])
    )
    """The initial pool."""

    @model_validator(mode="before")
    @classmethod
    def _fixed_rule_unless_set(cls, data: Any) -> Any:
        """`selection.max_episodes` unset is `eval_episodes`, written out: TOML has no null, so a
        config shown with it unset would read back with its preset's value."""
        if not isinstance(data, dict):
            return data
        selection = data.get("selection")
        if isinstance(selection, SelectionConfig):
            selection = selection.model_dump()
        selection = dict(selection or {})
        if selection.get("max_episodes") is None:
            default = cls.model_fields["eval_episodes"].default
            selection["max_episodes"] = data.get("eval_episodes", default)
            return {**data, "selection": selection}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> ExperimentConfig:
        if self.min_candidates > self.candidates:
            raise ValueError(
                f"min_candidates ({self.min_candidates}) exceeds candidates ({self.candidates})"
            )
        if self.report_episodes > self.final_report_episodes:
            raise ValueError(
                f"report_episodes ({self.report_episodes}) exceeds final_report_episodes "
                f"({self.final_report_episodes}): the per-iteration report uses the first "
                "report_episodes of the final report seeds"
            )
        cap = self.selection.max_episodes
        if cap is not None and cap < self.eval_episodes:
            raise ValueError(
                f"selection.max_episodes ({cap}) is below eval_episodes ({self.eval_episodes}): "
                "every model has its training job's eval_episodes; raise selection.max_episodes "
                "too (equal to eval_episodes: the fixed rule)"
            )
        novice_algo, _ = self.novice_learner()
        if (
            self.warm_start
            and self.initial_learner == "best_pool"
            and self.pool.novices
            and novice_algo != self.algo
        ):
            raise ValueError(
                f"initial_learner = 'best_pool' continues a novice, but the novices' learner "
                f"(pool.algo = {novice_algo!r}) is not the run's ({self.algo!r}): set "
                "initial_learner = 'scratch', or the same algo for both"
            )
        if cap is not None and cap > self.eval_episodes and self.eval_episodes < 2:
            raise ValueError("sequential selection needs eval_episodes >= 2 (a spread to test)")
        selection = set(eval_seeds(self.seed, self.selection_rule().max_episodes))
        clash = selection.intersection(report_seeds(self.seed, self.final_report_episodes))
        if clash:
            raise ValueError(
                f"report seeds collide with selection seeds ({sorted(clash)[:3]}) for run seed "
                f"{self.seed}: choose another seed or fewer episodes"
            )
        return self

    def selection_rule(self) -> SelectionRule:
        """The rule every decision spends selection episodes by (`orchestrator.evidence`)."""
        return SelectionRule(
            first=self.eval_episodes,
            round_episodes=self.selection.round_episodes,
            max_episodes=self.selection.max_episodes or self.eval_episodes,
            confidence=self.selection.confidence,
        )

    def novice_learner(self) -> tuple[Algo, dict[str, Any]]:
        """The novices' algorithm and hyperparameter overrides (`pool.algo`, `pool.hyperparams`,
        with the run's as their defaults)."""
        algo = self.pool.algo or self.algo
        if self.pool.hyperparams is not None:
            return algo, dict(self.pool.hyperparams)
        return algo, dict(self.hyperparams) if algo == self.algo else {}

    def pool_size(self) -> int:
        """The largest size of D: `pool.size`, default the size of R."""
        return self.pool.size or len(self.pool.member_names())


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """`override` over `base`, tables merged key by key, everything else (lists too) replaced."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def preset_dict(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    text = resources.files("orchestrator").joinpath("presets", f"{name}.toml").read_text()
    return tomllib.loads(text)


def resolved_features(config: ExperimentConfig) -> list[str]:
    from workers.envs import adapter_for

    return list(config.features or adapter_for(config.env_id).default_features)


def config_to_toml(config: ExperimentConfig, *, preset: str) -> str:
    """The effective config as TOML (`config show`), naming the preset it builds on, so that
    `build_config(file=...)` reads back exactly this config."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    return tomli_w.dumps({"preset": preset, **config.model_dump(mode="json", exclude_none=True)})
