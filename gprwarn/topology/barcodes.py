"""Exact Vietoris-Rips barcodes (H0, H1) of a block cloud, without the dense distance matrix.

The scale is the edge length (ripser's convention): an edge joins two blocks at
the distance between them, a triangle enters at its longest edge.

H0 (exact, float64)
    The H0 deaths of a Rips filtration are the edge lengths of a Euclidean
    minimum spanning tree (EMST). Every EMST edge ``uv`` has an empty open lune
    (no block ``w`` with ``max(|uw|, |vw|) < |uv|``, or swapping ``uv`` for the
    shorter of ``uw``/``vw`` would give a lighter tree), so it is an edge of the
    relative neighbourhood graph (RNG). An RNG edge's closed diametral disk holds
    no other block (a block on or inside that disk is strictly closer than
    ``|uv|`` to both ends), so it is a strict Gabriel edge and lies in *every*
    Delaunay triangulation, degenerate inputs included. The EMST is therefore
    the minimum spanning tree of the Delaunay edges.

Duplicate blocks
    Two blocks at the same position are still two blocks: each duplicate adds
    one zero-length H0 bar ``(0, 0)``, so the H0 count is the number of blocks.
    (ripser drops zero-length pairs instead.) Duplicates do not change H1: a
    duplicate is dominated by its twin at every scale, and removing a dominated
    vertex is a homotopy equivalence of every flag complex.

H1 (exact up to ripser's float32 rounding)
    Threshold argument. Let ``uv`` be an edge of length ``r`` whose open lune
    holds a block ``w``. Then ``uw`` and ``vw`` are strictly shorter than ``r``
    and the triangle ``uvw`` enters at ``r``, so in the complex at scale ``r``
    every cycle through ``uv`` is homologous to one through ``uw + wv``: the
    edges of length ``r`` add no homology class that survives beyond ``r``.
    Hence every H1 bar of positive length is born at an RNG edge. Counting
    dimensions, the edges of length ``r`` add at most ``#RNG_r - #merges_r``
    new classes, and the merges at ``r`` are exactly the EMST edges of length
    ``r`` (all RNG edges), so no bar is born above ``t_birth``, the longest RNG
    edge outside the EMST. (An EMST edge only joins components: a far cluster
    or an outlier block does not push the threshold out to its distance.)
    ripser on the sparse matrix of all edges up to a threshold
    ``t >= t_birth`` computes the same filtration as
    the full one up to ``t``: every bar that dies at or below ``t`` is exact,
    and a bar still alive at ``t`` is reported with an infinite death. Since no
    bar is born later, ``t`` is raised until no H1 bar is alive at it (in the
    full filtration every H1 class dies: the complete complex is a simplex).

    The first threshold is guessed so that one ripser run usually suffices:
    the Delaunay triangles with an edge longer than ``t_birth`` form regions; a
    region closed off by edges of at most ``t_birth`` is a hole whose boundary
    cycle is filled once the scale admits a triangulated disk on the cycle's
    blocks (the min-max triangulation of the boundary polygon). The guess only
    sets the cost; the stopping rule above sets the answer.

Numerics
    The cloud is centred before any distance is taken and all distances are
    float64, so a site frame offset by 1e6 m gives the same diagrams as the same
    cloud near the origin. ripser rounds distances to float32: H1 births and
    deaths carry a relative error of at most about 6e-8 (1.2e-6 m at 20 m).
    Clouds of lower affine rank (collinear in 2-D, coplanar in 3-D) are
    projected onto their principal axes, where Delaunay is defined; a cloud on a
    line has no H1 (the flag complex of an interval graph is contractible per
    component).

Small clouds
    Up to ``DENSE_MAX`` distinct blocks (a region of interest is 42) the dense
    distance matrix of the full filtration is cheaper than the Delaunay and
    kd-tree machinery, and exact with no threshold at all; H0 then comes from
    the minimum spanning tree of that matrix, still in float64.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import Delaunay, QhullError, cKDTree
from scipy.spatial.distance import pdist, squareform

#: Relative size of the smallest singular value below which a cloud counts as flat.
_RANK_TOLERANCE = 1e-10
#: Up to this many distinct blocks the dense matrix of the full filtration costs less
#: than building the sparse one (measured crossover: 60-80 blocks); both are exact.
DENSE_MAX = 60
#: Default edge budget of the sparse matrix (about 2 GB inside ripser).
MAX_EDGES = 10_000_000
#: Factor by which the threshold grows when H1 classes are still alive at it.
_GROWTH = 1.25

__all__ = ["barcodes", "rips_threshold"]


def barcodes(
    points: npt.ArrayLike, maxdim: int = 1, *, max_edges: int = MAX_EDGES
) -> list[npt.NDArray[np.float64]]:
    """Exact Vietoris-Rips persistence diagrams H0..H_maxdim of a point cloud.

    Parameters
    ----------
    points : array_like, shape (n, d)
        Block centroids, finite, in any metric frame (d >= 1).
    maxdim : {0, 1}
        Highest homology dimension. Survey scenes are 2-D: nothing of
        dimension 2 is ever built.
    max_edges : int
        Budget for the sparse matrix handed to ripser (about 200 bytes an
        edge). Exceeding it is an error rather than a swap storm.

    Returns
    -------
    list of ndarray
        ``maxdim + 1`` arrays of shape ``(k, 2)``, float64, rows
        ``(birth, death)`` with ``np.inf`` for classes that never die. H0 has
        one row per block: ``n - 1`` finite bars (zero-length ones for
        duplicate blocks) and one infinite bar. H1 bars are sorted by birth.

    Raises
    ------
    ValueError
        If ``points`` is not a finite 2-D array, ``maxdim`` is not 0 or 1, or
        the exact H1 needs more than ``max_edges`` edges. That happens when
        groups of blocks lie far apart (say two stray blocks next to each other
        hundreds of metres out): the edges bridging them can give birth to H1
        classes, so the cut must reach their length.

    Notes
    -----
    The module docstring gives the argument that makes the sparse threshold
    exact. H0 values are exact float64 edge lengths; H1 values are ripser's
    float32-rounded edge lengths, returned as float64.
    """
    cloud = _as_cloud(points)
    if maxdim not in (0, 1):
        raise ValueError(f"maxdim must be 0 or 1 (gprwarn computes H0 and H1), got {maxdim!r}")
    n = len(cloud)
    empty = np.empty((0, 2), dtype=np.float64)
    if n == 0:
        return [empty.copy() for _ in range(maxdim + 1)]

    unique = np.unique(cloud, axis=0)
    n_duplicates = n - len(unique)
    if len(unique) <= DENSE_MAX:
        mst_lengths, h1 = _small(unique, maxdim)
    else:
        graph = _graph(unique)
        mst_lengths = graph.mst_lengths
        # A flat cloud (the Delaunay graph of a line) or fewer than 4 blocks: no H1 class.
        has_h1 = maxdim and len(unique) >= 4 and graph.points.shape[1] > 1
        h1 = _h1(graph, max_edges) if has_h1 else empty

    h0 = np.zeros((n, 2), dtype=np.float64)
    h0[: n - 1, 1] = np.concatenate([np.zeros(n_duplicates), np.sort(mst_lengths)])
    h0[n - 1, 1] = np.inf
    return [h0] if maxdim == 0 else [h0, h1]


def _small(
    unique: npt.NDArray[np.float64], maxdim: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """EMST lengths and H1 of a small cloud from its dense distance matrix (full filtration)."""
    dist = squareform(pdist(unique))
    mst_lengths = minimum_spanning_tree(dist).data  # distinct blocks: no zero off the diagonal
    if maxdim == 0 or len(unique) < 4:
        return mst_lengths, np.empty((0, 2), dtype=np.float64)
    from ripser import ripser

    h1 = np.asarray(ripser(dist, distance_matrix=True, maxdim=1)["dgms"][1], dtype=np.float64)
    return mst_lengths, h1[np.lexsort((h1[:, 1], h1[:, 0]))]


def rips_threshold(points: npt.ArrayLike) -> float:
    """The longest RNG edge outside the EMST: no Rips H1 bar of positive length is born above it.

    Parameters
    ----------
    points : array_like, shape (n, d)

    Returns
    -------
    float
        0.0 when every RNG edge is an EMST edge (then the cloud has no H1 bar).
    """
    cloud = _as_cloud(points)
    return _graph(np.unique(cloud, axis=0)).t_birth


# ---------------------------------------------------------------- internals


def _as_cloud(points: npt.ArrayLike) -> npt.NDArray[np.float64]:
    cloud = np.asarray(points, dtype=np.float64)
    if cloud.ndim != 2:
        raise ValueError(f"points must have shape (n, d), got shape {cloud.shape}")
    if cloud.shape[0] and cloud.shape[1] < 1:
        raise ValueError(f"points must have at least one coordinate, got shape {cloud.shape}")
    if not np.all(np.isfinite(cloud)):
        bad = int(np.nonzero(~np.isfinite(cloud).all(axis=1))[0][0])
        raise ValueError(
            f"points must be finite; row {bad} is {cloud[bad].tolist()} "
            "(drop undetected blocks first, e.g. with region_cloud)"
        )
    if len(cloud):
        # Centre first: distances of far-off-origin coordinates lose digits otherwise.
        cloud = cloud - cloud.mean(axis=0)
    return cloud


class _Graph:
    """Delaunay edges, the EMST and the RNG threshold of a cloud of distinct blocks."""

    def __init__(self) -> None:
        self.points: npt.NDArray[np.float64] = np.empty((0, 1))
        self.delaunay: Delaunay | None = None
        self.mst_lengths: npt.NDArray[np.float64] = np.empty(0)
        self.t_birth = 0.0
        self.tree: cKDTree | None = None


def _graph(unique: npt.NDArray[np.float64]) -> _Graph:
    graph = _Graph()
    m = len(unique)
    graph.points = unique
    if m < 2:
        return graph
    flat = _principal_coordinates(unique)
    if flat.shape[1] == 1:
        gaps = np.diff(np.sort(flat[:, 0]))
        graph.points = flat
        graph.mst_lengths = gaps
        return graph  # on a line every RNG edge is an EMST edge: t_birth stays 0
    try:
        tri = Delaunay(flat)
    except QhullError:
        # Rank looked full but Qhull still found the input degenerate: use all pairs.
        return _graph_all_pairs(graph, unique)
    graph.points = flat
    graph.delaunay = tri
    i, j = _delaunay_edges(tri)
    lengths = np.linalg.norm(flat[i] - flat[j], axis=1)
    graph.mst_lengths, outside = _mst(i, j, lengths, m)
    graph.tree = cKDTree(flat)
    graph.t_birth = _longest_rng_edge(flat, graph.tree, i[outside], j[outside], lengths[outside])
    return graph


def _graph_all_pairs(graph: _Graph, unique: npt.NDArray[np.float64]) -> _Graph:
    m = len(unique)
    i, j = np.triu_indices(m, k=1)
    lengths = pdist(unique)
    graph.mst_lengths, outside = _mst(i, j, lengths, m)
    graph.tree = cKDTree(unique)
    graph.t_birth = _longest_rng_edge(unique, graph.tree, i[outside], j[outside], lengths[outside])
    return graph


def _mst(
    i: npt.NDArray[np.intp], j: npt.NDArray[np.intp], lengths: npt.NDArray[np.float64], m: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """EMST edge lengths of a candidate edge list, and which candidates are not in the tree."""
    tree = minimum_spanning_tree(coo_matrix((lengths, (i, j)), shape=(m, m))).tocoo()
    key = np.minimum(i, j).astype(np.int64) * m + np.maximum(i, j)
    tree_key = np.minimum(tree.row, tree.col).astype(np.int64) * m + np.maximum(tree.row, tree.col)
    return tree.data, ~np.isin(key, tree_key)


def _principal_coordinates(unique: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The cloud in coordinates of its affine span (distances unchanged for a flat cloud)."""
    centred = unique - unique.mean(axis=0)
    if len(unique) <= unique.shape[1]:
        rank = len(unique) - 1
    else:
        _, singular, _ = np.linalg.svd(centred, full_matrices=False)
        rank = int(np.sum(singular > _RANK_TOLERANCE * singular[0]))
    if rank >= unique.shape[1]:
        return centred
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return centred @ vt[: max(rank, 1)].T


def _delaunay_edges(tri: Delaunay) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    indptr, indices = tri.vertex_neighbor_vertices
    i = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    keep = i < indices
    return i[keep], indices[keep]


def _longest_rng_edge(
    points: npt.NDArray[np.float64],
    tree: cKDTree,
    i: npt.NDArray[np.intp],
    j: npt.NDArray[np.intp],
    lengths: npt.NDArray[np.float64],
) -> float:
    """Scan the edges from the longest down; the first with an empty open lune wins (0.0: none)."""
    order = np.argsort(lengths)[::-1]
    chunk = 256
    for first in range(0, len(order), chunk):
        edges = order[first : first + chunk]
        u, v, r = i[edges], j[edges], lengths[edges]
        # The lune lies inside the disk of radius r*sqrt(3)/2 about the edge's midpoint.
        near = tree.query_ball_point((points[u] + points[v]) / 2, r * 0.8660254037844387)
        counts = np.fromiter((len(c) for c in near), dtype=np.intp, count=len(near))
        owner = np.repeat(np.arange(len(edges)), counts)
        w = np.fromiter((x for c in near for x in c), dtype=np.intp, count=int(counts.sum()))
        du = np.linalg.norm(points[w] - points[u[owner]], axis=1)
        dv = np.linalg.norm(points[w] - points[v[owner]], axis=1)
        blocked = np.zeros(len(edges), dtype=bool)
        blocked[owner[(du < r[owner]) & (dv < r[owner])]] = True
        if not blocked.all():
            return float(r[~blocked].max())
    return 0.0


def _hole_guess(graph: _Graph, t: float) -> float:
    """An upper bound on the death of every hole that the Delaunay triangles show at scale ``t``.

    A hole is a region of Delaunay triangles joined across edges longer than
    ``t`` and closed off by edges of at most ``t`` (a region open to the outside
    through a long hull edge is a concavity). Its boundary cycle lies in the
    Rips complex at ``t`` and is filled at the smallest scale that admits a
    triangulated disk on the cycle's blocks: the min-max triangulation of the
    boundary polygon (:func:`_minmax_triangulation`).
    """
    tri = graph.delaunay
    assert tri is not None
    pts = graph.points
    simplices = tri.simplices
    if simplices.shape[1] != 3:
        return 0.0  # the region argument is written for 2-D triangles
    # edge k of a triangle is opposite its vertex k, as in Delaunay.neighbors
    a, b, c = pts[simplices[:, 0]], pts[simplices[:, 1]], pts[simplices[:, 2]]
    edge = np.linalg.norm(np.stack([b - c, c - a, a - b], axis=1), axis=2)
    long_edge = edge > t
    big = np.nonzero(long_edge.any(axis=1))[0]
    if big.size == 0:
        return 0.0
    index = np.full(len(simplices), -1)
    index[big] = np.arange(big.size)
    nb = tri.neighbors[big]
    crossing = long_edge[big] & (nb >= 0)
    rows = np.repeat(np.arange(big.size), 3)[crossing.ravel()]
    cols = index[nb[crossing]]
    adjacency = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(big.size, big.size))
    n_regions, label = connected_components(adjacency, directed=False)
    closed = np.ones(n_regions, dtype=bool)
    closed[label[(long_edge[big] & (nb < 0)).any(axis=1)]] = False
    # Cheap per-region upper bound (bounding-box diagonal of its triangles' blocks),
    # so that only regions that could beat the best bound so far are triangulated.
    corners = pts[simplices[big]]
    low = np.full((n_regions, pts.shape[1]), np.inf)
    high = np.full((n_regions, pts.shape[1]), -np.inf)
    np.minimum.at(low, label, corners.min(axis=1))
    np.maximum.at(high, label, corners.max(axis=1))
    bound = np.linalg.norm(high - low, axis=1)
    order = np.argsort(bound)[::-1]
    members = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[members], np.arange(n_regions + 1))
    best = 0.0
    for region in order:
        if bound[region] <= best:
            break
        if not closed[region]:
            continue
        region_triangles = big[members[starts[region] : starts[region + 1]]]
        best = max(best, _region_bound(graph, region_triangles, index, label, region))
    return best


def _region_bound(
    graph: _Graph,
    region_triangles: npt.NDArray[np.intp],
    index: npt.NDArray[np.intp],
    label: npt.NDArray[np.intp],
    region: int,
) -> float:
    """The largest min-max triangulation value over the boundary cycles of one region."""
    tri = graph.delaunay
    assert tri is not None
    pts = graph.points
    simplices = tri.simplices[region_triangles]
    neighbors = tri.neighbors[region_triangles]
    # Orient every triangle counter-clockwise so boundary edges chain head to tail.
    p = pts[simplices]
    area = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    flip = area < 0
    simplices = simplices.copy()
    neighbors = neighbors.copy()
    simplices[flip, 1], simplices[flip, 2] = simplices[flip, 2], simplices[flip, 1].copy()
    neighbors[flip, 1], neighbors[flip, 2] = neighbors[flip, 2], neighbors[flip, 1].copy()
    inside = np.zeros(neighbors.shape, dtype=bool)
    known = neighbors >= 0
    inside[known] = (index[neighbors[known]] >= 0) & (
        label[np.maximum(index[neighbors[known]], 0)] == region
    )
    tail, head = [], []
    for k in range(3):  # edge opposite vertex k runs from vertex k+1 to vertex k+2
        outer = ~inside[:, k]
        tail.append(simplices[outer, (k + 1) % 3])
        head.append(simplices[outer, (k + 2) % 3])
    tails, heads = np.concatenate(tail), np.concatenate(head)
    boundary = pts[np.unique(np.concatenate([tails, heads]))]
    # The cone bound (the boundary's diameter; for a huge boundary its bounding box).
    if len(boundary) > 2000:
        fallback = float(np.linalg.norm(np.ptp(boundary, axis=0)))
    else:
        fallback = float(pdist(boundary).max())
    if len(np.unique(tails)) != len(tails) or len(tails) > 400:
        return fallback  # a pinched or very long boundary
    successor = dict(zip(tails.tolist(), heads.tolist(), strict=True))
    best = 0.0
    while successor:
        start, cycle = next(iter(successor)), []
        vertex = start
        while vertex in successor:
            cycle.append(vertex)
            vertex = successor.pop(vertex)
        if vertex != start:
            return fallback
        best = max(best, _minmax_triangulation(pts[cycle]))
    return best


def _minmax_triangulation(polygon: npt.NDArray[np.float64]) -> float:
    """Smallest possible longest edge of a triangulated disk bounded by a closed polygon.

    Chords may cross (the disk is abstract, a chain of Rips triangles), so this
    is the classic polygon-triangulation recursion with max in place of sum:
    ``f(i, j) = max(|v_i v_j|, min_m max(f(i, m), f(m, j)))``.
    """
    k = len(polygon)
    if k < 3:
        return 0.0
    dist = np.linalg.norm(polygon[:, None, :] - polygon[None, :, :], axis=2)
    f = np.zeros((k, k))
    for gap in range(2, k):
        i = np.arange(k - gap)
        j = i + gap
        m = i[:, None] + np.arange(1, gap)[None, :]
        inner = np.maximum(f[i[:, None], m], f[m, j[:, None]]).min(axis=1)
        f[i, j] = np.maximum(dist[i, j], inner)
    return float(f[0, k - 1])


def _h1(graph: _Graph, max_edges: int) -> npt.NDArray[np.float64]:
    from ripser import ripser  # heavy import; commands that never compute barcodes skip it

    pts = graph.points
    tree = graph.tree
    assert tree is not None
    m = len(pts)
    # At the bounding box's diagonal every edge is in: the complex is one simplex.
    diameter = float(np.linalg.norm(np.ptp(pts, axis=0)))
    if graph.t_birth == 0.0:
        return np.empty((0, 2), dtype=np.float64)  # no edge can give birth to a class
    guess = 0.0 if graph.delaunay is None else _hole_guess(graph, graph.t_birth)
    t = max(graph.t_birth, guess)
    while True:
        t = min(t, diameter)
        # A hair above t: the kd-tree's rounding must not drop the edge that sets t.
        reach = t * (1 + 1e-9)
        n_edges = (int(tree.count_neighbors(tree, reach)) - m) // 2
        if n_edges > max_edges:
            why = (
                "H1 classes are born that far out: groups of blocks lie far apart "
                "(outliers?); drop the outlying blocks or compute each group on its own"
                if (int(tree.count_neighbors(tree, graph.t_birth)) - m) // 2 > max_edges
                else f"a hole some {t:.3g} m across must be seen to die; compute a "
                "region around it (select_region) rather than the whole cloud"
            )
            raise ValueError(
                f"exact H1 of this cloud of {m} distinct blocks needs every pair within "
                f"{t:.6g} m: {n_edges} edges, over the budget of {max_edges} ({why})"
            )
        pairs = tree.query_pairs(reach, output_type="ndarray")
        lengths = np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1)
        sparse = coo_matrix((lengths, (pairs[:, 0], pairs[:, 1])), shape=(m, m))
        h1 = ripser(sparse, distance_matrix=True, maxdim=1)["dgms"][1]
        alive = np.isinf(h1[:, 1])
        if not alive.any() or t >= diameter:
            break
        t *= _GROWTH
    h1 = np.asarray(h1, dtype=np.float64)
    return h1[np.lexsort((h1[:, 1], h1[:, 0]))]
