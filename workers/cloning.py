"""Behaviour cloning: a policy fitted to demonstrators' actions (the imitation baseline beside
MinSub, issue 26).

- `demonstrations(models, env_id, seeds)`: each model's deterministic episodes on `seeds`, as
  the observations every step saw and the actions it took;
- `clone(observations, actions, spec)`: a model of `spec`'s learner (PPO at the run's
  hyperparameters, from its seed), its observation statistics those of the demonstrations and
  its deterministic action fitted to theirs by mean squared error, as a model artifact
  (`workers.model_bytes`) that evaluates, renders and exports like a trained one.

The fit is plain supervised learning on SB3's own policy (`policy.get_distribution(...)`'s mean
for PPO's Gaussian actor), as the imitation library's BC does; imitation itself does not install
beside the locked versions (it pins gymnasium ~0.29 and SB3 ~2.2.1), and d3rlpy's BC would bring
a second policy format.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from workers.batched import BatchedPolicy
from workers.model_bytes import LoadedModel, NormStats, dump_model
from workers.specs import TrainSpec
from workers.training import artifact_meta, build_model, evaluate, single_thread


@dataclass(frozen=True)
class CloneSettings:
    """How the policy is fitted."""

    epochs: int = 30
    """passes over the demonstrations"""
    batch_size: int = 256
    """observation-action pairs per gradient step"""
    learning_rate: float = 1e-3
    """Adam's step size"""


class _Recording(BatchedPolicy):
    """The policy, keeping every observation it is asked about and the action it gives."""

    def __init__(self, loaded: LoadedModel) -> None:
        super().__init__(loaded)
        self.observations: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = super().__call__(obs)
        self.observations.append(np.array(obs, dtype=np.float64))
        self.actions.append(np.array(action, dtype=np.float64))
        return action


def demonstrations(
    models: Sequence[LoadedModel], env_id: str, seeds: Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Every model's deterministic episode on each seed of `seeds`, run as
    `workers.training.evaluate` runs them (side by side, one env per episode): the raw
    observations `(N, obs_dim)` each step saw and the actions `(N, action_dim)` taken, N the
    steps of all the episodes."""
    recorded = [_Recording(loaded) for loaded in models]
    for policy in recorded:
        evaluate(policy, env_id, seeds)
    return (
        np.concatenate([o for p in recorded for o in p.observations]),
        np.concatenate([a for p in recorded for a in p.actions]),
    )


def clone(
    observations: np.ndarray,
    actions: np.ndarray,
    spec: TrainSpec,
    settings: CloneSettings = CloneSettings(),
) -> bytes:
    """The model artifact of a `spec.algo` (PPO) policy built as `spec` builds one (env,
    hyperparameters, seed; nothing is trained on the env: the artifact says 0 timesteps), its
    observation normalisation set to the demonstrations' mean and variance and its
    deterministic action fitted to `actions` `(N, action_dim)` on `observations`
    `(N, obs_dim)` by mean squared error, minibatches drawn from `spec.seed`."""
    if spec.algo != "ppo":
        raise ValueError(f"clone: PPO's Gaussian actor only, not {spec.algo!r}")
    with single_thread():
        built = build_model(spec)
        try:
            x = observations
            if built.vecnorm is not None:
                fitted = dataclasses.replace(
                    NormStats.from_vecnormalize(built.vecnorm),
                    obs_mean=observations.mean(axis=0),
                    obs_var=observations.var(axis=0),
                    obs_count=float(len(observations)),
                )
                fitted.apply_to(built.vecnorm)
                x = fitted.normalize_obs(observations)
            _fit(built.model.policy, x, actions, seed=spec.seed, settings=settings)
            meta = artifact_meta(spec, built.hyperparams, 0) | {
                "cloned_from_pairs": len(observations)
            }
            return dump_model(built.model, built.vecnorm, meta=meta)
        finally:
            built.venv.close()


def _fit(
    policy: torch.nn.Module,
    x: np.ndarray,
    y: np.ndarray,
    *,
    seed: int,
    settings: CloneSettings,
) -> None:
    inputs = torch.as_tensor(x, dtype=torch.float32)
    targets = torch.as_tensor(y, dtype=torch.float32)
    optimizer = torch.optim.Adam(policy.parameters(), lr=settings.learning_rate)
    order = np.random.default_rng(seed)
    policy.train()
    for _ in range(settings.epochs):
        for batch in np.array_split(
            order.permutation(len(x)), max(1, len(x) // settings.batch_size)
        ):
            mean = policy.get_distribution(inputs[batch]).distribution.mean  # type: ignore[operator]
            loss = torch.nn.functional.mse_loss(mean, targets[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    policy.eval()
