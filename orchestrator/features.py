"""From stored episode rows to the normalised feature vectors of ALGORITHM.md sections 1 and 3."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from db import repository as repo
from db.models import Model, Run
from db.repository import EpisodeKey, EpisodeTable
from db.states import EpisodePurpose
from minsub_core import episode_features
from orchestrator.config import ExperimentConfig
from workers.envs import adapter_for

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FeatureSpace:
    """How a run turns raw episode costs into features: F, the rate components, padding, scales."""

    components: tuple[str, ...]
    features: tuple[str, ...]
    rate_components: frozenset[str]
    pad: bool
    scales: tuple[float, ...] | None = None
    """s_k; None until the pool is evaluated (scaling is computed from `raw` costs)."""

    def raw(self, episodes: EpisodeTable) -> FloatArray:
        """Length-fair costs of F, unscaled, `(E, K)`.

        Only F's components are read (padding is per component), so an episode whose costs
        name only F's (a `features` demonstrator's cost table) reads like any other; one missing
        a feature of F reads it as NaN, which `episode_features` refuses."""
        return episode_features(
            episodes.cost_columns(self.features),
            episodes.lengths,
            episodes.failed,
            episodes.horizons,
            np.array([f in self.rate_components for f in self.features]),
            pad=self.pad,
        )

    def normalised(self, episodes: EpisodeTable) -> FloatArray:
        """f = c / s for every episode, `(E, K)`."""
        if self.scales is None:
            raise RuntimeError("feature scales are not known before the pool is evaluated")
        return self.raw(episodes) / np.asarray(self.scales)

    def as_dict(self, vector: FloatArray) -> dict[str, float]:
        return {name: float(x) for name, x in zip(self.features, vector, strict=True)}


class FeatureStore:
    """The normalised features of a run's models, read from stored episodes and cached (a stored
    episode never changes; a selection round adds episodes, and `forget` drops the model's
    entry): what every decision of an update reads."""

    def __init__(self, space: FeatureSpace, env_id: str, mode: str) -> None:
        self.space = space
        self.env_id = env_id
        self.mode = mode
        """`models` or `trajectories` (ExperimentConfig.demonstrations)"""
        self._cache: dict[int, FloatArray] = {}

    @classmethod
    def of_run(cls, run: Run, config: ExperimentConfig) -> FeatureStore:
        """The store of a stored run: its env's components, its F and (once known) its scales."""
        adapter = adapter_for(run.env_id)
        space = FeatureSpace(
            components=adapter.components,
            features=tuple(run.features),
            rate_components=adapter.rate_components,
            pad=config.pad,
            scales=tuple(run.scales) if run.scales else None,
        )
        return cls(space, config.env_id, config.demonstrations)

    def set_scales(self, scales: Sequence[float]) -> None:
        """The scales s_k, known once the pool is evaluated (nothing is normalised before)."""
        self.space = dataclasses.replace(self.space, scales=tuple(scales))

    def raw(self, session: Session, model_ids: Sequence[int]) -> dict[int, FloatArray]:
        """Per model, the unscaled `(M, K)` features (what the scales are computed from)."""
        tables = repo.episodes_of(session, model_ids, self.env_id).by_model()
        return {m: self.space.raw(tables[m]) for m in model_ids}

    def forget(self, model_id: int) -> None:
        """Model `model_id` has more selection episodes stored: read them again when asked."""
        self._cache.pop(model_id, None)

    def normalised(self, session: Session, model_ids: Sequence[int]) -> dict[int, FloatArray]:
        """Per model, the normalised `(M, K)` features of its episodes on the run's env."""
        missing = [m for m in model_ids if m not in self._cache]
        if missing:
            tables = repo.episodes_of(session, missing, self.env_id).by_model()
            for model_id, episodes in tables.items():
                self._cache[model_id] = self.space.normalised(episodes)
        return {m: self._cache[m] for m in model_ids}

    def report(
        self, session: Session, model_ids: Sequence[int]
    ) -> dict[int, tuple[FloatArray, EpisodeTable]]:
        """Per model with report episodes, their normalised features `(n, K)` and the episodes,
        by report seed index (never read by a decision: ALGORITHM.md section 7.1)."""
        tables = repo.episodes_of(
            session, model_ids, self.env_id, purpose=EpisodePurpose.REPORT
        ).by_model()
        return {m: (self.space.normalised(table), table) for m, table in tables.items()}

    def describe(
        self,
        session: Session,
        model: Model,
        written: Mapping[EpisodeKey, EpisodeTable] | None = None,
    ) -> None:
        """Store the model's mean features and mean env return (for the views and `pool`), from
        its selection episodes on the run's env: those `written` (a new model's, from
        `repository.add_model_episodes`) when there, else read back."""
        episodes = self.selection_episodes(session, model.id, written)
        _, model.features, model.return_mean = self.description(episodes)

    def selection_episodes(
        self,
        session: Session,
        model_id: int,
        written: Mapping[EpisodeKey, EpisodeTable] | None = None,
    ) -> EpisodeTable:
        """The model's selection episodes on the run's env: those `written` (a new model's,
        from `repository.add_model_episodes`) when there, else read back."""
        key = (model_id, self.env_id, EpisodePurpose.SELECTION)
        episodes = written.get(key) if written is not None else None
        if episodes is None:
            episodes = repo.episodes_of(session, [model_id], self.env_id)
        return episodes

    def description(self, episodes: EpisodeTable) -> tuple[FloatArray, dict[str, float], float]:
        """A model's normalised `(M, K)` features, their mean by feature name and its mean env
        return, from its selection episodes on the run's env (what `describe` stores; the
        first is what `normalised` reads back, see `remember`)."""
        normalised = self.space.normalised(episodes)
        mean = self.space.as_dict(normalised.mean(axis=0))
        return normalised, mean, float(episodes.returns.mean())

    def remember(self, normalised: Mapping[int, FloatArray]) -> None:
        """The normalised features of models whose episodes are committed (`description`'s),
        for `normalised` to hand out without reading them back. Only once committed: on SQLite
        a rolled-back model's id goes to the next model inserted."""
        self._cache.update(normalised)
