"""Block movement since the reference epoch, after aligning each survey to it.

GPR surveys of different days carry datum and positioning errors of
decimetres: the whole cloud of block centroids is shifted and turned a little
between epochs. The topology is invariant to that; a displacement is not. So
each epoch is first registered on the reference by a rigid transform (rotation
and translation, no scale) fitted robustly on far-field blocks ("anchors"),
and only then are the region's displacements measured and scaled to their
noise. Everything here is a pure function on arrays (float64 inside, whatever
comes in); nothing reads a file or a store.

How ingest uses it
------------------
For a site seen first, on its reference epoch::

    anchor_ids = choose_anchors(ref_positions, block_ids, center, region_ids)
    ref_anchors = positions_of(ref_positions, block_ids, anchor_ids)  # store with the site

For each epoch (the reference included: it gives zero movement)::

    cur_anchors = positions_of(positions, block_ids, anchor_ids)
    cur_region = positions_of(positions, block_ids, region_ids)
    s = pair_sigma(reference_sigma, epoch_sigma)
    reg = register(ref_anchors, cur_anchors, s)
    move = movement_statistics(ref_region, cur_region, reg, center, s)
    features.update(move.values)  # every key always present, NaN when unusable

``move.reason`` is "" when the statistics are usable and otherwise one line
saying why not (no uncertainty, too few anchors, degenerate anchors, anchors
that agree on no one motion, too few region blocks); ``move.values`` then holds
NaN for every statistic and a non-zero ``move_unusable`` code, so a rule that
reads the stored features alone says UNKNOWN (``describe_unusable`` gives the
reason text back from the stored values, with the standard library only) and
can never raise a WARNING from a number that was not measured.

The statistics and their noise
------------------------------
``s = sqrt(2) * sigma`` is the standard deviation, per coordinate, of the
difference of two independent measurements of one block, each of uncertainty
``sigma``. The registration is itself fitted on noisy anchors; its error at a
region block (a shared shift and a small rotation, the covariance of the least
squares fit on the anchors it kept) is added to each block's variance, so the
scaled statistics have the null distributions stated below whatever the
number of anchors.

``move_max`` (m)
    The largest displacement of a region block since the reference. What a
    person reads as "the most a block has moved".
``move_max_z``
    The largest ``|d_i| / (s * sqrt(f_i))`` over the region blocks, where
    ``f_i = 1 + tr(C_i) / dims`` and ``C_i`` is the registration's error
    covariance at block ``i`` in units of ``s**2`` (``f_i`` is ``1 + 1/n``
    for ``n`` anchors around the region). Under noise alone
    ``|d_i|**2 / (s**2 f_i)`` is chi-square with ``dims`` degrees of freedom
    (exactly in 2-D: ``P(z > t) = exp(-t**2 / 2)``), and the largest of ``k``
    blocks exceeds :func:`max_z_threshold` ``(k, dims, p)`` with probability
    ``p`` (independent blocks; the shared registration error makes the blocks
    very slightly dependent, which can only lower that probability). It sees one
    block that moves alone: a loosening key block.
``move_convergence`` (m)
    The mean over the region blocks of the displacement component towards
    the opening centre (positive: the ring closes in). Coherent movement of
    the whole ring, pooled so its noise falls as ``1/sqrt(k)``: a uniform
    convergence is seen long before any single block leaves its own noise.
``move_convergence_z``
    ``move_convergence`` over its standard deviation under noise,
    ``s * sqrt(1/k + g)`` (``g`` the registration's share, near 0 for a ring
    around the anchors' centroid, because a shift moves one side of the ring in
    and the other out, and a rotation moves blocks tangentially). Under noise
    alone it is N(0, 1).
``move_blocks``
    ``k``, the region blocks detected in both epochs.
``reg_shift_x``, ``reg_shift_y`` (``reg_shift_z`` in 3-D) (m), ``reg_rotation_deg``
    What the registration did at the opening centre (``Registration.shift_at``):
    the correction it applied there, so the epoch's survey frame was off by
    minus this, and the angle it turned the epoch by (3-D: the rotation's
    magnitude). What a person reads as "this survey's frame was out by X m".
``reg_anchors``, ``reg_rms_z``
    The anchors the fit kept, and the rms of their residuals per coordinate
    (degrees of freedom of the fit taken out) over ``s``: about 1 when the
    stated uncertainty is right; well above 1 means the uncertainty is
    understated (the thresholds then alarm too often).

Thresholds
----------
The thresholds are derived from those null distributions, not tuned on any
campaign: a per-epoch false-alarm probability :data:`FALSE_ALARM_P` of
1/15000 for ``move_max_z`` (:data:`MOVE_MAX_Z_2D`, :data:`MOVE_MAX_Z_3D` for the
42-block region; :func:`max_z_threshold` for other sizes), and 4 standard
deviations for ``move_convergence_z`` (:data:`CONVERGENCE_Z`, a one-sided
probability of 3.2e-5).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy import special

# The codes, their reasons and describe_unusable live in the core (stdlib only),
# where the movement rule reads them from the stored features.
from gprwarn.core.state import (
    DEGENERATE,
    FEW_ANCHORS,
    FEW_BLOCKS,
    NO_CONSENSUS,
    NO_SIGMA,
    USABLE,
)

FloatArray = npt.NDArray[np.float64]

#: The per-epoch probability that measurement noise alone alarms a movement
#: statistic: with 696 quiet epochs (the evaluation's), about 4.6 % of such a
#: campaign would see one false alarm per statistic.
FALSE_ALARM_P: Final = 1.0 / 15000.0
#: The study's region size.
REGION_BLOCKS: Final = 42
#: Fewest anchors a registration is fitted on: 3 (2-D) or 6 (3-D) parameters,
#: and enough left over to tell a moved anchor from a quiet one.
MIN_ANCHORS: Final = 6
#: Fewest region blocks detected in both epochs for movement statistics.
MIN_REGION_BLOCKS: Final = 3
#: A quiet anchor is dropped from the fit with this probability (its residual
#: norm over ``s`` exceeds the chi quantile): rarely, so the fit keeps its
#: precision, while an anchor that moved by more than about 4 ``s`` is dropped
#: and one that moved by less can bias the fit by at most ``cut * s / n``.
ANCHOR_CUT_P: Final = 1e-3
#: The share of usable anchors that must agree on one rigid motion. With fewer,
#: which blocks did not move is a guess, and the registration is refused.
MIN_CONSENSUS: Final = 0.5
#: The registration is refused when the anchors determine the rotation no
#: better than this standard error (degrees): collinear (3-D) or clustered
#: anchors. Beyond it the registration's own error at a region block 10 m from
#: the anchors' centroid (0.09 m) is several times a block's noise: the
#: statistics would stay honest (that error is in their variance) but blind.
MAX_ROTATION_SE_DEG: Final = 0.5
#: Random minimal subsets tried as starting points of the robust fit (fixed
#: seed): with 30 % of anchors moved, all 32 contain a moved one with
#: probability 1e-9 in 2-D and 1e-6 in 3-D.
SUBSETS: Final = 32


def max_z_threshold(k: int, dims: int, p: float = FALSE_ALARM_P) -> float:
    """The value the largest of ``k`` noise-only block z-scores exceeds with probability ``p``.

    Each block's z (its displacement's norm over its standard deviation per
    coordinate) follows the chi distribution with ``dims`` degrees of freedom;
    for ``k`` independent blocks ``P(max > t) = 1 - (1 - P(z > t))**k = p``.
    In 2-D ``P(z > t) = exp(-t**2 / 2)``, so ``t`` is about
    ``sqrt(2 ln(k / p))``.

    Parameters
    ----------
    k
        Blocks (at least 1).
    dims
        Coordinates per block (1, 2 or 3).
    p
        The false-alarm probability per epoch, in (0, 1).

    Returns
    -------
    float

    Raises
    ------
    ValueError
        On ``k < 1``, ``dims < 1`` or ``p`` outside (0, 1).
    """
    if int(k) != k or k < 1 or int(dims) != dims or dims < 1 or not 0.0 < p < 1.0:
        raise ValueError(f"need k >= 1, dims >= 1 and 0 < p < 1, got {k!r}, {dims!r}, {p!r}")
    per_block = -math.expm1(math.log1p(-p) / k)  # 1 - (1 - p)**(1/k), exact for tiny p
    # P(chi_d > t) = Q(d/2, t**2/2), the regularised upper incomplete gamma function.
    return math.sqrt(2.0 * float(special.gammainccinv(dims / 2.0, per_block)))


#: ``move_max_z`` bound for the 42-block region in 2-D (5.17) and 3-D (5.45).
MOVE_MAX_Z_2D: Final = max_z_threshold(REGION_BLOCKS, 2)
MOVE_MAX_Z_3D: Final = max_z_threshold(REGION_BLOCKS, 3)
#: The anchor residual cut of :data:`ANCHOR_CUT_P` (3.72 in 2-D, 4.03 in 3-D).
_ANCHOR_CUT: Final = {dims: max_z_threshold(1, dims, ANCHOR_CUT_P) for dims in (2, 3)}


def pair_sigma(reference_sigma: float | None, current_sigma: float | None) -> float | None:
    """The ``sigma`` to pass for two epochs measured with different uncertainties.

    The difference of two measurements has variance ``s_ref**2 + s_cur**2``
    per coordinate; this returns the ``sigma`` for which ``sqrt(2) * sigma``
    is its standard deviation, or None when either is unknown.
    """
    if reference_sigma is None or current_sigma is None:
        return None
    if not (math.isfinite(reference_sigma) and math.isfinite(current_sigma)):
        return None
    return math.sqrt((reference_sigma**2 + current_sigma**2) / 2.0)


def positions_of(
    positions: npt.ArrayLike, block_ids: npt.ArrayLike, wanted: npt.ArrayLike
) -> FloatArray:
    """The rows of ``positions`` for the blocks ``wanted``, in that order, NaN where absent.

    Parameters
    ----------
    positions : array_like, shape (blocks, dims)
    block_ids : array_like of int, shape (blocks,)
        Unique ids of the rows of ``positions``.
    wanted : array_like of int, shape (m,)

    Returns
    -------
    ndarray of float64, shape (m, dims)
    """
    pos = _points(positions, "positions")
    ids = np.asarray(block_ids, dtype=np.int64).reshape(-1)
    want = np.asarray(wanted, dtype=np.int64).reshape(-1)
    if len(ids) != len(pos):
        raise ValueError(f"{len(ids)} block ids for {len(pos)} positions")
    out = np.full((len(want), pos.shape[1]), np.nan)
    if len(ids) == 0:
        return out
    order = np.argsort(ids, kind="stable")
    where = np.clip(np.searchsorted(ids[order], want), 0, len(ids) - 1)
    found = ids[order][where] == want
    out[found] = pos[order][where[found]]
    return out


def choose_anchors(
    positions: npt.ArrayLike,
    block_ids: npt.ArrayLike,
    center: npt.ArrayLike | None,
    region_ids: npt.ArrayLike,
    *,
    max_anchors: int = 64,
) -> npt.NDArray[np.int64]:
    """Block ids of the reference epoch's far-field blocks to register later epochs on.

    The detected blocks outside the region, farthest from the opening centre
    first (the rock far from the opening does not move when the roof sags),
    at most ``max_anchors``; ties go to the smaller block id. Where the file
    has few blocks outside the region, fewer are returned (possibly none):
    :func:`register` decides whether they are enough, and says so.

    Parameters
    ----------
    positions : array_like, shape (blocks, dims)
        The reference epoch; NaN rows are undetected blocks.
    block_ids : array_like of int, shape (blocks,)
    center : array_like, shape (dims,), or None
        The opening's centre; None: the detected blocks' centroid.
    region_ids : array_like of int
        The region's block ids, never chosen.
    max_anchors
        At most this many.

    Returns
    -------
    ndarray of int64, shape (<= max_anchors,)
    """
    pos = _points(positions, "positions")
    ids = np.asarray(block_ids, dtype=np.int64).reshape(-1)
    if len(ids) != len(pos):
        raise ValueError(f"{len(ids)} block ids for {len(pos)} positions")
    if int(max_anchors) != max_anchors or max_anchors < 0:
        raise ValueError(f"max_anchors must be a non-negative integer, got {max_anchors!r}")
    keep = np.isfinite(pos).all(axis=1) & ~np.isin(ids, np.asarray(region_ids, dtype=np.int64))
    if center is None:
        detected = np.isfinite(pos).all(axis=1)
        centre = pos[detected].mean(axis=0) if detected.any() else np.zeros(pos.shape[1])
    else:
        centre = _center(center, pos.shape[1])
    pos, ids = pos[keep], ids[keep]
    distance = np.linalg.norm(pos - centre, axis=1)
    order = np.lexsort((ids, -distance))[: int(max_anchors)]
    return ids[order].astype(np.int64)


@dataclass(frozen=True, eq=False)
class Registration:
    """A rigid transform from an epoch's frame onto the reference's, or why there is none.

    ``apply(current) ~ reference``: ``points @ rotation.T + translation``.
    When ``ok`` is False, ``rotation`` and ``translation`` are NaN (so a
    caller that ignores ``ok`` gets NaN, not unregistered numbers), ``code``
    is one of the ``move_unusable`` codes and ``reason`` says why.

    Attributes
    ----------
    rotation : ndarray, shape (dims, dims)
        Proper rotation (determinant +1).
    translation : ndarray, shape (dims,)
    ok : bool
    reason : str
        "" when ok.
    code : int
        0 when ok, else a ``move_unusable`` code.
    n_anchors : int
        Anchors the fit kept (after dropping those that moved).
    n_offered : int
        Anchors detected in both epochs.
    rms : float
        Residual rms per coordinate of the kept anchors (m), the fit's
        degrees of freedom taken out.
    rms_z : float
        ``rms / s``, ``s = sqrt(2) * sigma``: about 1 under the stated noise.
    sigma : float
        The per-epoch uncertainty the fit was scaled by (m).
    inliers : ndarray of bool, shape (anchors,)
        The anchors (rows of the input) the fit kept.
    origin : ndarray, shape (dims,)
        The kept anchors' centroid in the reference frame.
    rotation_cov : ndarray, shape (1, 1) in 2-D, (3, 3) in 3-D
        The covariance of the fitted rotation (radians squared) in units of
        ``s**2``; the translation's at ``origin`` is ``I / n_anchors``.
    """

    rotation: FloatArray
    translation: FloatArray
    ok: bool
    reason: str
    code: int
    n_anchors: int
    n_offered: int
    rms: float
    rms_z: float
    sigma: float
    inliers: npt.NDArray[np.bool_] = field(repr=False)
    origin: FloatArray = field(repr=False)
    rotation_cov: FloatArray = field(repr=False)

    @property
    def dims(self) -> int:
        """Coordinates per point."""
        return int(self.translation.shape[0])

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """``points`` (shape (..., dims), the epoch's frame) in the reference's frame."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.rotation.T + self.translation

    def shift_at(self, point: npt.ArrayLike) -> FloatArray:
        """The displacement the transform gives at ``point``: how far the frame moved there."""
        p = np.asarray(point, dtype=np.float64)
        return self.apply(p) - p

    @property
    def angle_deg(self) -> float:
        """The rotation: signed angle in 2-D (counter-clockwise positive), magnitude in 3-D."""
        r = self.rotation
        if self.dims == 2:
            return math.degrees(math.atan2(r[1, 0], r[0, 0]))
        # sin from the antisymmetric part, cos from the trace: accurate at every angle.
        skew = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        return math.degrees(math.atan2(0.5 * float(np.linalg.norm(skew)), 0.5 * (np.trace(r) - 1)))

    def error_cov(self, points: npt.ArrayLike) -> FloatArray:
        """The covariance of the transform's error at ``points`` (reference frame), in ``s**2``.

        Shape (m, dims, dims) for ``points`` of shape (m, dims): a shared
        translation error ``I / n_anchors`` plus the rotation error's lever
        about ``origin``. NaN when not ok.
        """
        q = np.asarray(points, dtype=np.float64).reshape(-1, self.dims) - self.origin
        lever = _lever(q)  # (m, dims, r): d(displacement)/d(rotation)
        cov = lever @ self.rotation_cov @ np.swapaxes(lever, 1, 2)
        return cov + np.eye(self.dims) / self.n_anchors


def register(
    reference: npt.ArrayLike,
    current: npt.ArrayLike,
    sigma: float | None,
    *,
    min_anchors: int = MIN_ANCHORS,
) -> Registration:
    """Fit the rigid transform that maps ``current`` anchors onto ``reference`` ones, robustly.

    Rows are matched by block; rows with a NaN in either epoch are ignored.
    Residuals are scaled by ``s = sqrt(2) * sigma``. The fit starts from the
    best (by truncated squared residuals) of the least-squares fit on all
    anchors and :data:`SUBSETS` fits on random minimal subsets (fixed seed,
    so reproducible), then alternates: keep the anchors whose residual norm
    over ``s`` is within the chi quantile of :data:`ANCHOR_CUT_P`, refit by
    least squares on them (closed form in 2-D, SVD with the reflection fix in
    3-D, both on centred coordinates), until the kept set no longer changes.
    Anchors that truly moved are thereby dropped, so a sagging block among the
    anchors does not drag the frame with it.

    Refused (``ok`` False, with the count in the reason) when ``sigma`` is
    None, not finite or not positive; when fewer than ``min_anchors`` usable
    anchors are offered or kept; when fewer than :data:`MIN_CONSENSUS` of the
    offered anchors are kept; or when the kept anchors do not determine the
    rotation to :data:`MAX_ROTATION_SE_DEG` (coincident anchors; collinear
    ones in 3-D; in 2-D anchors on one line still fix the rotation, and are
    accepted).

    Parameters
    ----------
    reference, current : array_like, shape (anchors, dims)
        The anchors in the reference epoch and in the epoch to register,
        dims 2 or 3, any float dtype (computed in float64).
    sigma
        Position uncertainty per coordinate of one epoch (m); see
        :func:`pair_sigma` when the two epochs differ.
    min_anchors
        Fewest kept anchors accepted (at least ``dims + 1``).

    Returns
    -------
    Registration
    """
    ref = _points(reference, "reference")
    cur = _points(current, "current")
    if ref.shape != cur.shape:
        raise ValueError(f"reference {ref.shape} and current {cur.shape} differ in shape")
    dims = ref.shape[1]
    if dims not in (2, 3):
        raise ValueError(f"positions must have 2 or 3 coordinates, got {dims}")
    if int(min_anchors) != min_anchors or min_anchors < dims + 1:
        raise ValueError(f"min_anchors must be an integer >= {dims + 1}, got {min_anchors!r}")
    usable = np.isfinite(ref).all(axis=1) & np.isfinite(cur).all(axis=1)
    n = int(usable.sum())

    def refuse(code: int, reason: str, kept: int, inliers: npt.NDArray[np.bool_]) -> Registration:
        nan = np.full(dims, np.nan)
        return Registration(
            rotation=np.full((dims, dims), np.nan),
            translation=nan,
            ok=False,
            reason=reason,
            code=code,
            n_anchors=kept,
            n_offered=n,
            rms=math.nan,
            rms_z=math.nan,
            sigma=math.nan if sigma is None else float(sigma),
            inliers=inliers,
            origin=nan,
            rotation_cov=np.full((_rot_dims(dims),) * 2, np.nan),
        )

    none = np.zeros(len(ref), dtype=bool)
    if sigma is None or not math.isfinite(sigma) or sigma <= 0:
        return refuse(NO_SIGMA, f"no usable position uncertainty (sigma {sigma!r})", 0, none)
    if n < min_anchors:
        why = f"only {n} usable anchors (detected in both epochs), {min_anchors} needed"
        return refuse(FEW_ANCHORS, why, n, none)

    s = math.sqrt(2.0) * float(sigma)
    cut = _ANCHOR_CUT[dims]
    x, y = cur[usable], ref[usable]
    # Centre each cloud on its own centroid: at 1e6 m survey coordinates the fit
    # would otherwise lose the millimetres in rounding.
    ox, oy = x.mean(axis=0), y.mean(axis=0)
    x, y = x - ox, y - oy

    rot, shift = _best_start(x, y, s, cut, dims)
    kept = np.zeros(n, dtype=bool)
    for _ in range(100):  # concentration steps; they stop within a few
        new = np.linalg.norm(y - (x @ rot.T + shift), axis=1) / s <= cut
        if np.array_equal(new, kept):
            break
        kept = new
        if kept.sum() < dims + 1:
            break  # refused below: nothing to fit on
        rot, shift = _fit(x[kept], y[kept])
    n_kept = int(kept.sum())
    inliers = none.copy()
    inliers[np.flatnonzero(usable)[kept]] = True
    if n_kept < min_anchors:
        why = f"only {n_kept} of {n} anchors fit one rigid motion, {min_anchors} needed"
        return refuse(FEW_ANCHORS, why, n_kept, inliers)
    if n_kept < MIN_CONSENSUS * n:
        why = f"only {n_kept} of {n} anchors agree on one rigid motion (half needed)"
        return refuse(NO_CONSENSUS, why, n_kept, inliers)

    yk = y[kept]
    origin_local = yk.mean(axis=0)
    q = yk - origin_local
    info = _rotation_information(q)
    eig = np.linalg.eigvalsh(info) if dims == 3 else np.array([info[0, 0]])
    total = float((q**2).sum())
    weakest = float(eig.min())
    if weakest <= 1e-12 * total or s / math.sqrt(weakest) > math.radians(MAX_ROTATION_SE_DEG):
        se = math.inf if weakest <= 0 else math.degrees(s / math.sqrt(weakest))
        why = (
            f"the {n_kept} anchors are collinear or clustered: rotation standard error "
            f"{se:.3g} deg, at most {MAX_ROTATION_SE_DEG} accepted"
        )
        return refuse(DEGENERATE, why, n_kept, inliers)

    residual = yk - (x[kept] @ rot.T + shift)
    dof = n_kept * dims - (3 if dims == 2 else 6)
    rms = math.sqrt(float((residual**2).sum()) / dof)
    return Registration(
        rotation=rot,
        translation=oy + shift - rot @ ox,
        ok=True,
        reason="",
        code=USABLE,
        n_anchors=n_kept,
        n_offered=n,
        rms=rms,
        rms_z=rms / s,
        sigma=float(sigma),
        inliers=inliers,
        origin=oy + origin_local,
        rotation_cov=np.asarray(np.linalg.inv(info), dtype=np.float64),
    )


@dataclass(frozen=True)
class Movement:
    """One epoch's movement statistics, or why there are none.

    Attributes
    ----------
    values : dict of str to float
        Every key of :func:`movement_keys` (NaN where not measured) and
        ``move_unusable`` (0 when usable, else the code).
    reason : str
        "" when usable, else one line for a finding.
    """

    values: dict[str, float]
    reason: str = ""

    @property
    def usable(self) -> bool:
        """Whether the statistics were measured."""
        return not self.reason


def movement_keys(dims: int) -> tuple[str, ...]:
    """The keys :func:`movement_statistics` returns for ``dims`` coordinates."""
    shifts = ("reg_shift_x", "reg_shift_y", "reg_shift_z")[:dims]
    return (
        "move_max",
        "move_max_z",
        "move_convergence",
        "move_convergence_z",
        "move_blocks",
        *shifts,
        "reg_rotation_deg",
        "reg_anchors",
        "reg_rms_z",
        "move_unusable",
    )


def movement_statistics(
    reference_region: npt.ArrayLike,
    current_region: npt.ArrayLike,
    registration: Registration,
    center: npt.ArrayLike,
    sigma: float | None,
) -> Movement:
    """The region's movement since the reference, after registering the epoch.

    Parameters
    ----------
    reference_region, current_region : array_like, shape (region, dims)
        The region's positions in region order, NaN rows for undetected
        blocks; ``current_region`` in the epoch's own frame.
    registration
        :func:`register` of this epoch's anchors on the reference's.
    center
        The opening's centre (reference frame), shape (dims,).
    sigma
        Position uncertainty per coordinate of one epoch (m).

    Returns
    -------
    Movement
        The module docstring defines each value. Unusable (NaN statistics,
        a reason and code) without a usable ``sigma``, without a usable
        registration, or with fewer than :data:`MIN_REGION_BLOCKS` region
        blocks detected in both epochs; the registration's values are kept
        when it is usable.
    """
    ref = _points(reference_region, "reference_region")
    cur = _points(current_region, "current_region")
    if ref.shape != cur.shape:
        raise ValueError(f"reference {ref.shape} and current {cur.shape} regions differ in shape")
    dims = ref.shape[1]
    if dims != registration.dims:
        raise ValueError(f"{dims}-D region for a {registration.dims}-D registration")
    centre = _center(center, dims)
    values = dict.fromkeys(movement_keys(dims), math.nan)
    values["reg_anchors"] = float(registration.n_anchors)
    both = np.isfinite(ref).all(axis=1) & np.isfinite(cur).all(axis=1)
    k = int(both.sum())
    values["move_blocks"] = float(k)

    def unusable(code: int, reason: str) -> Movement:
        values["move_unusable"] = float(code)
        return Movement(values, reason)

    if sigma is None or not math.isfinite(sigma) or sigma <= 0:
        return unusable(NO_SIGMA, f"no usable position uncertainty (sigma {sigma!r})")
    if not registration.ok:
        return unusable(registration.code, f"not registered: {registration.reason}")
    shift = registration.shift_at(centre)
    for axis, value in zip("xyz"[:dims], shift, strict=True):
        values[f"reg_shift_{axis}"] = float(value)
    values["reg_rotation_deg"] = registration.angle_deg
    values["reg_rms_z"] = registration.rms_z
    if k < MIN_REGION_BLOCKS:
        why = f"only {k} region blocks detected in both epochs, {MIN_REGION_BLOCKS} needed"
        return unusable(FEW_BLOCKS, why)

    s = math.sqrt(2.0) * float(sigma)
    r = ref[both]
    d = registration.apply(cur[both]) - r
    norm = np.linalg.norm(d, axis=1)
    cov = registration.error_cov(r)
    inflation = 1.0 + np.trace(cov, axis1=1, axis2=2) / dims
    values["move_max"] = float(norm.max())
    values["move_max_z"] = float((norm / (s * np.sqrt(inflation))).max())

    inward = centre - r
    length = np.linalg.norm(inward, axis=1)
    # A block at the centre itself has no inward direction; it does not count.
    has = length > 0
    u = inward[has] / length[has, None]
    kc = len(u)
    toward = (d[has] * u).sum(axis=1)
    values["move_convergence"] = float(toward.mean())
    # The registration's share of the mean's variance: mean_i u_i . (dt + lever_i w).
    gt = u.mean(axis=0)
    gr = (u[:, None, :] @ _lever(r[has] - registration.origin)).sum(axis=(0, 1)) / kc
    shared = float(gt @ gt) / registration.n_anchors + float(gr @ registration.rotation_cov @ gr)
    values["move_convergence_z"] = values["move_convergence"] / (s * math.sqrt(1 / kc + shared))
    values["move_unusable"] = float(USABLE)
    return Movement(values)


def _points(points: npt.ArrayLike, name: str) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"{name} must have shape (points, dims), got {p.shape}")
    return p


def _center(center: npt.ArrayLike, dims: int) -> FloatArray:
    c = np.asarray(center, dtype=np.float64)
    if c.shape != (dims,) or not np.isfinite(c).all():
        raise ValueError(f"center must be {dims} finite coordinates, got {center!r}")
    return c


@functools.lru_cache(maxsize=64)
def _subsets(n: int, dims: int) -> npt.NDArray[np.intp]:
    """:data:`SUBSETS` random minimal subsets of ``range(n)`` (distinct within each), fixed."""
    rng = np.random.default_rng(0)
    picks = np.argsort(rng.random((SUBSETS, n)), axis=1)[:, :dims]
    picks.flags.writeable = False
    return picks


def _rot_dims(dims: int) -> int:
    return 1 if dims == 2 else 3


def _lever(q: FloatArray) -> FloatArray:
    """d(R q)/d(rotation) at the identity: shape (m, dims, 1 or 3)."""
    if q.shape[1] == 2:
        return np.stack([-q[:, 1], q[:, 0]], axis=1)[:, :, None]
    # w x q = -[q]x w
    zero = np.zeros(len(q))
    return -np.stack(
        [
            np.stack([zero, -q[:, 2], q[:, 1]], axis=1),
            np.stack([q[:, 2], zero, -q[:, 0]], axis=1),
            np.stack([-q[:, 1], q[:, 0], zero], axis=1),
        ],
        axis=1,
    )


def _rotation_information(q: FloatArray) -> FloatArray:
    """``sum_j lever_j^T lever_j`` for centred ``q``: the rotation's Fisher information / s**-2."""
    lever = _lever(q).reshape(-1, 1 if q.shape[1] == 2 else 3)
    return lever.T @ lever


def _fit(x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares proper rotation and translation with ``y ~ x @ R.T + t``."""
    cx, cy = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - cx, y - cy
    if x.shape[1] == 2:
        dot = float((xc * yc).sum())
        cross = float((xc[:, 0] * yc[:, 1] - xc[:, 1] * yc[:, 0]).sum())
        angle = math.atan2(cross, dot)
        c, s = math.cos(angle), math.sin(angle)
        rot = np.array([[c, -s], [s, c]])
    else:
        u, _, vt = np.linalg.svd(xc.T @ yc)
        # The reflection fix: a proper rotation even where the best orthogonal map mirrors.
        flip = 1.0 if np.linalg.det(vt.T @ u.T) >= 0 else -1.0
        rot = vt.T @ np.diag([1.0, 1.0, flip]) @ u.T
    return rot, cy - rot @ cx


def _best_start(
    x: FloatArray, y: FloatArray, s: float, cut: float, dims: int
) -> tuple[FloatArray, FloatArray]:
    """The start with the least truncated squared residual: all anchors, or a minimal subset."""
    picks = _subsets(len(x), dims)
    xs, ys = x[picks], y[picks]  # (m, dims, dims): subset, point, coordinate
    cx, cy = xs.mean(axis=1, keepdims=True), ys.mean(axis=1, keepdims=True)
    xc, yc = xs - cx, ys - cy
    if dims == 2:
        dot = (xc * yc).sum(axis=(1, 2))
        cross = (xc[:, :, 0] * yc[:, :, 1] - xc[:, :, 1] * yc[:, :, 0]).sum(axis=1)
        angle = np.arctan2(cross, dot)
        c, sn = np.cos(angle), np.sin(angle)
        rots = np.stack([np.stack([c, -sn], axis=1), np.stack([sn, c], axis=1)], axis=1)
    else:
        u, _, vt = np.linalg.svd(np.swapaxes(xc, 1, 2) @ yc)
        v = np.swapaxes(vt, 1, 2)
        flip = np.where(np.linalg.det(v @ np.swapaxes(u, 1, 2)) >= 0, 1.0, -1.0)
        v[:, :, 2] *= flip[:, None]
        rots = v @ np.swapaxes(u, 1, 2)
    shifts = cy[:, 0, :] - (rots @ cx[:, 0, :, None])[:, :, 0]
    full_rot, full_shift = _fit(x, y)
    rots = np.concatenate([full_rot[None], rots])
    shifts = np.concatenate([full_shift[None], shifts])
    residual = y[None] - (x @ np.swapaxes(rots, 1, 2) + shifts[:, None, :])
    z2 = (residual**2).sum(axis=2) / s**2
    score = np.minimum(z2, cut**2).sum(axis=1)
    best = int(np.argmin(score))
    return rots[best], shifts[best]
