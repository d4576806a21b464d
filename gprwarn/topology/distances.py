"""Distances between persistence diagrams: bottleneck and 1-Wasserstein.

Both are the definitions of persim (``persim.bottleneck``,
``persim.wasserstein``), so that the two libraries agree number for number
(``tests/test_distances.py`` checks it on random diagrams):

- bottleneck: the smallest ``t`` for which the points of the two diagrams can
  be matched to each other or to the diagonal with every matched pair at most
  ``t`` apart in the max-norm; a point's distance to the diagonal is
  ``(death - birth) / 2``.
- 1-Wasserstein: the least total Euclidean length of such a matching; a
  point's distance to the diagonal is ``(death - birth) / sqrt(2)``.

Why not call persim at ingest: importing it loads matplotlib and
scipy.stats (its plotting and image modules), about a second per ingest
process, for two solvers that scipy has: the assignment
(``scipy.optimize.linear_sum_assignment``) and the bipartite matching
(``scipy.sparse.csgraph.maximum_bipartite_matching``). What is written here
is only the diagram's augmentation by its diagonal, as in persim.

Points with an infinite death (H0's one essential class, born at 0 in every
Rips diagram) are left out of both diagrams, as persim does: in a Rips
filtration they are born together and would add nothing.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_array
from scipy.sparse.csgraph import maximum_bipartite_matching

FloatArray = npt.NDArray[np.float64]

__all__ = ["bottleneck", "diagram_distances", "wasserstein"]


def _finite(diagram: npt.ArrayLike) -> FloatArray:
    points = np.asarray(diagram, dtype=np.float64).reshape(-1, 2)
    return points[np.isfinite(points).all(axis=1)]


def _augmented(
    diagram_a: npt.ArrayLike, diagram_b: npt.ArrayLike, metric: str
) -> FloatArray | None:
    """The ``(m + n) x (m + n)`` cost of matching two diagrams, diagonals included.

    None when both diagrams have no finite point (their distance is 0).

    Rows: the points of ``a``, then the diagonal's copies for ``b``; columns:
    the points of ``b``, then the diagonal's copies for ``a``. A point meets
    the diagonal only through its own copy (``inf`` elsewhere); two diagonal
    copies match at no cost.
    """
    a, b = _finite(diagram_a), _finite(diagram_b)
    m, n = len(a), len(b)
    if not m and not n:
        return None
    diff = np.abs(a[:, None, :] - b[None, :, :])
    if metric == "max":
        between = diff.max(axis=2) if m and n else np.zeros((m, n))
        to_diagonal_a, to_diagonal_b = (a[:, 1] - a[:, 0]) / 2, (b[:, 1] - b[:, 0]) / 2
    else:
        between = np.sqrt((diff**2).sum(axis=2)) if m and n else np.zeros((m, n))
        to_diagonal_a = (a[:, 1] - a[:, 0]) / math.sqrt(2)
        to_diagonal_b = (b[:, 1] - b[:, 0]) / math.sqrt(2)
    cost = np.zeros((m + n, n + m))
    cost[:m, :n] = between
    cost[:m, n:] = np.inf
    cost[:m, n:][np.arange(m), np.arange(m)] = to_diagonal_a
    cost[m:, :n] = np.inf
    cost[m:, :n][np.arange(n), np.arange(n)] = to_diagonal_b
    return cost


def wasserstein(diagram_a: npt.ArrayLike, diagram_b: npt.ArrayLike) -> float:
    """The 1-Wasserstein distance between two diagrams (Euclidean ground metric).

    Parameters
    ----------
    diagram_a, diagram_b : array_like, shape (k, 2)
        Birth and death of each point; points with an infinite death are left out.

    Returns
    -------
    float
        The least total length of a matching; 0 for two empty diagrams.
    """
    cost = _augmented(diagram_a, diagram_b, "euclidean")
    if cost is None:
        return 0.0
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].sum())


def bottleneck(diagram_a: npt.ArrayLike, diagram_b: npt.ArrayLike) -> float:
    """The bottleneck distance between two diagrams (max-norm ground metric).

    The least ``t`` for which a perfect matching uses only pairs at most ``t``
    apart: a bisection over the matrix's distinct finite costs, one maximum
    bipartite matching per step.

    Parameters
    ----------
    diagram_a, diagram_b : array_like, shape (k, 2)
        Birth and death of each point; points with an infinite death are left out.

    Returns
    -------
    float
        0 for two empty diagrams.
    """
    cost = _augmented(diagram_a, diagram_b, "max")
    if cost is None:
        return 0.0
    size = len(cost)
    candidates = np.unique(cost[np.isfinite(cost)])

    def perfect(t: float) -> bool:
        # A zero cost is an edge too: csr_array drops explicit zeros, so shift by one.
        allowed = np.where(cost <= t, cost + 1.0, 0.0)
        matching = maximum_bipartite_matching(csr_array(allowed), perm_type="column")
        return bool((matching >= 0).sum() == size)

    low, high = 0, len(candidates) - 1  # every point to the diagonal is always a matching
    while low < high:
        middle = (low + high) // 2
        if perfect(float(candidates[middle])):
            high = middle
        else:
            low = middle + 1
    return float(candidates[low])


def diagram_distances(
    diagrams: list[FloatArray], reference: list[FloatArray], suffix: str = "reference"
) -> dict[str, float]:
    """Bottleneck and 1-Wasserstein distances of an epoch's H0 and H1 diagrams to another's.

    Parameters
    ----------
    diagrams, reference : list of arrays
        ``[H0, H1]`` of the epoch and of the epoch it is compared with.
    suffix : str
        The last part of each key, naming what was compared with.

    Returns
    -------
    dict
        ``h0_bottleneck_<suffix>``, ``h0_wasserstein_<suffix>``, and the same for H1 (m).
    """
    out = {}
    # The names DISTANCE_NAMES lists for suffix "reference".
    for dim in (0, 1):
        out[f"h{dim}_bottleneck_{suffix}"] = bottleneck(diagrams[dim], reference[dim])
        out[f"h{dim}_wasserstein_{suffix}"] = wasserstein(diagrams[dim], reference[dim])
    return out
