"""Gradual data augmentation, the leaving rule of ALGORITHM.md section 6."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _validation as v


def demonstrator_to_remove(demos: ArrayLike, owners: ArrayLike, w: ArrayLike) -> int:
    """The owner (demonstrator) that leaves D: the largest weighted cost ``w . mean_f``.

    A demonstrator may own several vectors (``trajectories`` mode): its vectors are averaged
    first, and it leaves with all of them (the caller removes them). Ties (exactly equal
    weighted cost) go to the lowest owner id.

    Args:
        demos: ``(N, K)``. owners: ``(N,)`` integer owner ids. w: ``w_{t+1}``, ``(K,)``.

    Returns:
        the owner id (an element of ``owners``).
    """
    d = v.matrix(demos, "demos")
    n, k = d.shape
    own = v.int_vector(owners, "owners", length=n)
    w_ = v.vector(w, "w", length=k)
    ids, inv = np.unique(own, return_inverse=True)  # ids ascending
    m = ids.shape[0]
    sums = np.stack([np.bincount(inv, weights=d[:, c], minlength=m) for c in range(k)], axis=1)
    means = sums / np.bincount(inv, minlength=m)[:, None]
    cost = means @ w_
    return int(ids[int(np.argmax(cost))])  # argmax: first maximum, i.e. lowest id
