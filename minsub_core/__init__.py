"""minsub_core: the pure-numpy math of MinSub IOC (ALGORITHM.md sections 1, 4 to 7).

No I/O, no state: every function is a pure function of its arguments. Bad shapes, NaN or
negative alpha raise ``ValueError`` naming the argument. Shapes: learner ``(K,)``, demos
``(N, K)``, alpha/w ``(K,)``.
"""

from minsub_core.alpha import eg_alpha, exact_alpha
from minsub_core.augmentation import demonstrator_to_remove
from minsub_core.features import episode_features
from minsub_core.learner import best_learner_key, choose_learner, is_better
from minsub_core.metrics import (
    dominance,
    dominance_per_feature,
    interquartile_mean,
    strict_dominance,
)
from minsub_core.scaling import feature_scales
from minsub_core.subdominance import cap_limit, hinge_values, subdominance, support_vectors
from minsub_core.update import IterationUpdate, MinSubParams, minsub_update
from minsub_core.weights import learning_rate, update_weights

__all__ = [
    "IterationUpdate",
    "MinSubParams",
    "best_learner_key",
    "cap_limit",
    "choose_learner",
    "demonstrator_to_remove",
    "dominance",
    "dominance_per_feature",
    "eg_alpha",
    "episode_features",
    "exact_alpha",
    "feature_scales",
    "hinge_values",
    "interquartile_mean",
    "is_better",
    "learning_rate",
    "minsub_update",
    "strict_dominance",
    "subdominance",
    "support_vectors",
    "update_weights",
]
