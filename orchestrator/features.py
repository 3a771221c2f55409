"""From stored episode rows to the normalised feature vectors of ALGORITHM.md sections 1 and 3."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from db.repository import EpisodeTable, Member
from minsub_core import episode_features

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
        """Length-fair costs of F, unscaled, `(E, K)`."""
        costs = np.array([[row[c] for c in self.components] for row in episodes.costs], dtype=float)
        padded = episode_features(
            costs.reshape(len(episodes), len(self.components)),
            episodes.lengths,
            episodes.failed,
            episodes.horizons,
            np.array([c in self.rate_components for c in self.components]),
            pad=self.pad,
        )
        columns = [self.components.index(f) for f in self.features]
        return padded[:, columns]

    def normalised(self, episodes: EpisodeTable) -> FloatArray:
        """f = c / s for every episode, `(E, K)`."""
        if self.scales is None:
            raise RuntimeError("feature scales are not known before the pool is evaluated")
        return self.raw(episodes) / np.asarray(self.scales)

    def as_dict(self, vector: FloatArray) -> dict[str, float]:
        return {name: float(x) for name, x in zip(self.features, vector, strict=True)}


def demonstration_matrix(
    per_model: dict[int, FloatArray], members: Sequence[Member], *, mode: str
) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.int64]]:
    """D (or R) in member order (ALGORITHM.md section 3).

    `models`: one row per model, the mean of its episodes; `trajectories`: one row per episode.
    Returns the matrix `(N, K)`, each row's owner as its member rank `(N,)` (what the member is,
    never a row id: it breaks ties) and each row's seed index `(N,)` (-1 in models mode).
    """
    blocks, owners, seed_index = [], [], []
    for member in sorted(members, key=lambda m: m.member_rank):
        episodes = per_model[member.model_id]
        if mode == "models":
            blocks.append(episodes.mean(axis=0, keepdims=True))
            owners.append(np.array([member.member_rank]))
            seed_index.append(np.array([-1]))
        else:
            blocks.append(episodes)
            owners.append(np.full(len(episodes), member.member_rank))
            seed_index.append(np.arange(len(episodes)))
    return (
        np.concatenate(blocks),
        np.concatenate(owners).astype(np.int64),
        np.concatenate(seed_index).astype(np.int64),
    )
