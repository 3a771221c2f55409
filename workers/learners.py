"""The learners a job can train: one `Learner` each, the one list a new algorithm joins.

A learner is a stable-baselines3-compatible class (SB3's PPO, TD3 and SAC, sb3-contrib's TQC)
used as it is: built from plain hyperparameters (`workers.hyperparams`, whose `DEFAULTS` give its
settings per environment), trained by `learn`, saved and loaded by SB3's own zip format
(`workers.model_bytes`), its deterministic action read off its policy (`workers.batched`, which
checks itself against `predict`). What else differs between learners is data, below. To add one:
an entry in `LEARNERS`, its defaults in `workers.hyperparams`, its name in
`orchestrator.config.Algo` (`tests/workers/test_learners.py` checks that the lists agree and that
every learner trains, warm-starts and evaluates on the small test environment).
"""

from __future__ import annotations

from dataclasses import dataclass

from sb3_contrib import TQC
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm


@dataclass(frozen=True)
class Learner:
    """One algorithm as the workers use it."""

    name: str
    """The config's and the artifact's name for it (`algo`), and rl-baselines3-zoo's (its
    hyperparameter file `hyperparams/<name>.yml`, an export's folder `<name>/`)."""
    cls: type[BaseAlgorithm]
    """The class: constructed with the resolved hyperparameters, `.load` for artifacts."""
    off_policy: bool
    """Learns from a replay buffer. A warm start copies the parent's networks and starts with an
    empty buffer (`workers.training`); action noise (`noise_type`) is for these."""
    policy_module: str | None
    """The module prefix of its policy classes, by which an SB3 zip's data names the algorithm
    (`workers.demonstrators`); None where the policy classes are shared (PPO's are SB3's common
    actor-critic ones: its zips are told by their `clip_range`)."""


LEARNERS: tuple[Learner, ...] = (
    Learner("ppo", PPO, off_policy=False, policy_module=None),
    Learner("td3", TD3, off_policy=True, policy_module="stable_baselines3.td3"),
    Learner("sac", SAC, off_policy=True, policy_module="stable_baselines3.sac"),
    Learner("tqc", TQC, off_policy=True, policy_module="sb3_contrib.tqc"),
)

BY_NAME: dict[str, Learner] = {learner.name: learner for learner in LEARNERS}
"""Name -> learner."""
ALGORITHMS: dict[str, type[BaseAlgorithm]] = {learner.name: learner.cls for learner in LEARNERS}
"""Name -> class, for every learner."""
OFF_POLICY: tuple[str, ...] = tuple(learner.name for learner in LEARNERS if learner.off_policy)
"""The off-policy learners' names, in `LEARNERS`' order."""
