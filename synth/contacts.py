"""Bonds, contacts and their force law.

One pair list holds every pair of disks closer than their radii plus a skin:
intact bonds (spring in tension and compression, Mohr-Coulomb strength) and
frictional contacts (broken bonds, and contacts that formed later). The list is
rebuilt with ``cKDTree.query_pairs`` only when some disk has moved more than
half the skin since the last build; per-pair state (shear force, bond state) is
carried over by pair key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree


@dataclass
class ContactLaw:
    """Stiffness and friction of non-bonded contacts.

    Contacts between disks of the same block take the rock's values
    (``*_same``), contacts across blocks the joint's (``*_diff``). The normal
    dashpot is ``c = 2 zeta sqrt(kn m_eff)`` on bonds and contacts alike.

    With ``bond_radius`` > 0 bonds carry a moment (Potyondy and Cundall's
    parallel bond): a rotational spring ``kb = kn R_b^2 / 3``, the bending
    stiffness of a bond of width ``2 R_b`` (``R_b = bond_radius`` times the
    smaller radius) whose normal stiffness ``kn`` is spread evenly over it; the
    default 0 gives bonds without one (the rigid physics). With
    ``rolling_friction`` > 0 contacts resist rolling (Iwashita and Oda's
    elastic-plastic law, Ai et al. 2011's type C without its dashpot): a
    rotational spring ``2.25 kn mu_r^2 R_eff^2`` capped at ``mu_r R_eff F_n``,
    ``mu_r`` being ``rolling_friction`` and ``R_eff = r_i r_j / (r_i + r_j)``.
    """

    kn_same: float
    ks_same: float
    tan_same: float
    kn_diff: float
    ks_diff: float
    tan_diff: float
    damping_ratio: float = 0.0
    bond_radius: float = 0.0
    rolling_friction: float = 0.0


@dataclass
class Bonds:
    """The fixed table of bonds; ``intact`` only ever goes from True to False.

    ``intact`` and ``peak`` are None only as constructor defaults:
    ``__post_init__`` replaces them (all intact, zero peak), so every
    constructed table has both arrays.
    """

    i: npt.NDArray[np.int64]
    j: npt.NDArray[np.int64]
    kn: npt.NDArray[np.float64]
    ks: npt.NDArray[np.float64]
    tension: npt.NDArray[np.float64]  # N, tensile force limit
    cohesion: npt.NDArray[np.float64]  # N, shear force limit at zero normal force
    tan_phi: npt.NDArray[np.float64]
    rest: npt.NDArray[np.float64]  # m, rest length
    intact: npt.NDArray[np.bool_] | None = None
    peak: npt.NDArray[np.float64] | None = None  # highest utilisation seen while tracked

    def __post_init__(self) -> None:
        if self.intact is None:
            self.intact = np.ones(len(self.i), dtype=bool)
        if self.peak is None:
            self.peak = np.zeros(len(self.i))

    def __len__(self) -> int:
        return len(self.i)

    def keys(self, n: int) -> npt.NDArray[np.int64]:
        return self.i * n + self.j

    def subset(self, keep: npt.NDArray[np.bool_]) -> Bonds:
        return Bonds(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})


@dataclass
class Pairs:
    """The current pair list and its per-pair state (arrays of equal length)."""

    i: npt.NDArray[np.int64]
    j: npt.NDArray[np.int64]
    bond: npt.NDArray[np.int64]  # index into Bonds, -1 for a contact that never was a bond
    bonded: npt.NDArray[np.bool_]
    kn: npt.NDArray[np.float64]
    ks: npt.NDArray[np.float64]
    cn: npt.NDArray[np.float64]
    tension: npt.NDArray[np.float64]
    cohesion: npt.NDArray[np.float64]
    tan_phi: npt.NDArray[np.float64]
    rest: npt.NDArray[np.float64]
    fs: npt.NDArray[np.float64]  # shear force, along t = (-n_y, n_x)
    arm_i: npt.NDArray[np.float64]  # r_i / (r_i + r_j): lever arm per unit centre distance
    arm_j: npt.NDArray[np.float64]
    kr: npt.NDArray[np.float64]  # rotational stiffness: the bond's bending or rolling spring
    roll: npt.NDArray[np.float64]  # mu_r R_eff: rolling limit per unit normal force
    mcap: npt.NDArray[np.float64]  # inf for a bond (its moment breaks it), 0 for a contact
    bend: npt.NDArray[np.float64]  # 3 / R_b: a bond's tensile force per unit moment
    ms: npt.NDArray[np.float64]  # moment on j (on i: -ms), incremental like fs
    peak: npt.NDArray[np.float64] | None = None  # highest bond utilisation, when tracked

    def __len__(self) -> int:
        return len(self.i)

    def take(self, idx: npt.NDArray[np.int64]) -> Pairs:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        taken: dict[str, Any] = {k: None if v is None else v[idx] for k, v in values.items()}
        return Pairs(**taken)

    def put_state(self, idx: npt.NDArray[np.int64], sub: Pairs) -> None:
        """Write back the mutable state of a subset taken with :meth:`take`."""
        self.bonded[idx] = sub.bonded
        self.fs[idx] = sub.fs
        self.kn[idx] = sub.kn
        self.ks[idx] = sub.ks
        self.tan_phi[idx] = sub.tan_phi
        self.cohesion[idx] = sub.cohesion
        self.tension[idx] = sub.tension
        self.ms[idx] = sub.ms
        self.kr[idx] = sub.kr
        self.mcap[idx] = sub.mcap
        if self.peak is not None and sub.peak is not None:
            self.peak[idx] = sub.peak


def build_pairs(
    x: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    radius: npt.NDArray[np.float64],
    mass: npt.NDArray[np.float64],
    group: npt.NDArray[np.int64],
    bonds: Bonds,
    law: ContactLaw,
    skin: float,
    old: Pairs | None,
) -> Pairs:
    """The neighbour list at the current positions, carrying state over from ``old``.

    Every intact bond is in the list (a bond stretched beyond the cut-off has
    broken in tension long before); an intact bond missing from the search is
    added explicitly so no bond is ever lost by the search.
    """
    n = len(x)
    assert bonds.intact is not None  # Bonds.__post_init__ fills it
    cutoff = 2.0 * float(radius.max()) + skin
    found = cKDTree(np.column_stack([x, y])).query_pairs(cutoff, output_type="ndarray")
    found = np.sort(found.astype(np.int64), axis=1)
    keys = found[:, 0] * n + found[:, 1]
    bond_keys = bonds.keys(n)[bonds.intact]
    keys = np.union1d(keys, bond_keys)  # sorted, unique
    i, j = keys // n, keys % n

    all_bond_keys = bonds.keys(n)
    order = np.argsort(all_bond_keys)
    pos = np.searchsorted(all_bond_keys, keys, sorter=order)
    pos = np.minimum(pos, len(order) - 1) if len(order) else pos
    if len(order):
        cand = order[pos]
        is_bond = all_bond_keys[cand] == keys
    else:
        cand = np.zeros(len(keys), dtype=np.int64)
        is_bond = np.zeros(len(keys), dtype=bool)
    bond = np.where(is_bond, cand, -1)
    bonded = is_bond & bonds.intact[cand] if len(order) else is_bond

    same = group[i] == group[j]
    kn = np.where(same, law.kn_same, law.kn_diff)
    ks = np.where(same, law.ks_same, law.ks_diff)
    tan_phi = np.where(same, law.tan_same, law.tan_diff)
    tension = np.zeros(len(keys))
    cohesion = np.zeros(len(keys))
    rest = radius[i] + radius[j]
    if bonded.any():
        b = bond[bonded]
        kn[bonded] = bonds.kn[b]
        ks[bonded] = bonds.ks[b]
        tan_phi[bonded] = bonds.tan_phi[b]
        tension[bonded] = bonds.tension[b]
        cohesion[bonded] = bonds.cohesion[b]
        rest[bonded] = bonds.rest[b]
    m_eff = mass[i] * mass[j] / (mass[i] + mass[j])
    cn = 2.0 * law.damping_ratio * np.sqrt(kn * m_eff)

    fs = np.zeros(len(keys))
    ms = np.zeros(len(keys))
    if old is not None and len(old):
        old_keys = old.i * n + old.j
        at = np.searchsorted(old_keys, keys)
        at = np.minimum(at, len(old_keys) - 1)
        hit = old_keys[at] == keys
        fs[hit] = old.fs[at[hit]]
        ms[hit] = old.ms[at[hit]]
    rsum = radius[i] + radius[j]
    r_bond = law.bond_radius * np.minimum(radius[i], radius[j])
    roll = law.rolling_friction * radius[i] * radius[j] / rsum
    kr = np.where(bonded, kn * r_bond**2 / 3.0, 2.25 * kn * roll**2)
    mcap = np.where(bonded, np.inf, 0.0)
    bend = np.divide(3.0, r_bond, out=np.zeros(len(keys)), where=r_bond > 0)
    return Pairs(
        i,
        j,
        bond,
        bonded,
        kn,
        ks,
        cn,
        tension,
        cohesion,
        tan_phi,
        rest,
        fs,
        radius[i] / rsum,
        radius[j] / rsum,
        kr,
        roll,
        mcap,
        bend,
        ms,
    )


_NONE = np.zeros(0, dtype=np.int64)


def pair_forces(
    pairs: Pairs,
    px: npt.NDArray[np.float64],
    py: npt.NDArray[np.float64],
    vx: npt.NDArray[np.float64],
    vy: npt.NDArray[np.float64],
    w: npt.NDArray[np.float64],
    radius: npt.NDArray[np.float64],
    dt: float,
    n: int,
) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray, npt.NDArray[np.int64]]:
    """Forces and torques on every disk from the pairs; updates the pair state.

    Returns ``fx, fy, torque`` (length ``n``) and the indices (into ``pairs``)
    of the bonds that broke in this step. Normal force is positive in
    compression. The shear force is incremental (``dfs = -ks v_t dt``) and,
    for contacts, capped by Coulomb friction; so is the moment
    (``dms = -kr (w_j - w_i) dt``, for contacts capped at ``mu_r R_eff fn``). A
    bond breaks in tension when ``-fn + 3 |ms| / R_b > tension`` (the tensile
    force at the edge of a bond of width ``2 R_b``) and in shear when
    ``|fs| > cohesion + fn tan(phi)``.
    """
    if len(pairs) == 0:
        return np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(0, dtype=np.int64)
    # ndarray methods, not the np.* wrappers: this runs every step on small arrays,
    # where the wrappers' dispatch costs as much as the work. take(mode="wrap"): the
    # indices are valid by construction, so nothing wraps, and it is the fastest mode
    # (mode="raise" with out= copies through a buffer, 1.7x slower). Every pair-length
    # temporary lives in a buffer kept with the pairs: fresh arrays of 10,000 disks'
    # pairs (230 kB) went back to the OS on free and were page-faulted in again on
    # every step, a fifth of the step's time.
    i, j = pairs.i, pairs.j
    work: list[npt.NDArray[Any]] | None = pairs.__dict__.get("_work")
    if work is None or len(work[0]) != len(i):
        floats: list[npt.NDArray[Any]] = [np.empty(len(i)) for _ in range(16)]
        work = floats + [np.empty(len(i), bool) for _ in range(2)]
        pairs._work = work  # type: ignore[attr-defined]
    dx, dy, dist, dvx, dvy, ri, rj, vn, vt, tmp, fn, fx_p, fy_p, wi, wj, mlim = work[:16]
    touching, over = work[16:]
    mul, sub = np.multiply, np.subtract
    px.take(j, mode="wrap", out=dx)
    dx -= px.take(i, mode="wrap", out=tmp)
    py.take(j, mode="wrap", out=dy)
    dy -= py.take(i, mode="wrap", out=tmp)
    mul(dx, dx, out=dist)
    dist += mul(dy, dy, out=tmp)
    np.sqrt(dist, out=dist)
    nx = dx
    nx /= dist
    ny = dy
    ny /= dist
    vx.take(j, mode="wrap", out=dvx)
    dvx -= vx.take(i, mode="wrap", out=tmp)
    vy.take(j, mode="wrap", out=dvy)
    dvy -= vy.take(i, mode="wrap", out=tmp)
    # The moment's terms are skipped where no pair has a moment (the rigid physics,
    # whose step and files they leave as they were).
    moment: bool | None = pairs.__dict__.get("_moment")
    if moment is None:
        moment = bool(pairs.kr.any())
        pairs._moment = moment  # type: ignore[attr-defined]
    # Lever arms to the contact point split the centre distance in the ratio of
    # the radii, so the pair's forces and torques have zero net moment (angular
    # momentum is conserved even for a stretched bond).
    mul(pairs.arm_i, dist, out=ri)
    mul(pairs.arm_j, dist, out=rj)
    mul(dvx, nx, out=vn)
    vn += mul(dvy, ny, out=tmp)
    mul(dvy, nx, out=vt)
    vt -= mul(dvx, ny, out=tmp)
    if moment:
        w.take(i, mode="wrap", out=wi)
        w.take(j, mode="wrap", out=wj)
        vt -= mul(wi, ri, out=tmp)
        vt -= mul(wj, rj, out=tmp)
    else:
        vt -= mul(w.take(i, mode="wrap", out=tmp), ri, out=tmp)
        vt -= mul(w.take(j, mode="wrap", out=tmp), rj, out=tmp)
    bonded = pairs.bonded
    # Loose rubble, and the benchmark's unbonded disks, have no bond to hold or break.
    any_bonded = bool(bonded.any())
    gap = sub(pairs.rest, dist, out=dvx)  # > 0: compressed; dvx is free from here
    np.greater(gap, 0, out=touching)
    if any_bonded:
        touching |= bonded
    mul(pairs.kn, gap, out=fn)
    fn -= mul(pairs.cn, vn, out=tmp)
    fn *= touching
    vt *= pairs.ks
    vt *= dt
    fs = pairs.fs
    fs -= vt
    fs *= touching
    # The moment: a bond's bending spring or a contact's rolling spring, driven by
    # the relative spin (the pair's common spin carries no moment).
    ms = pairs.ms
    if moment:
        wj -= wi
        wj *= pairs.kr
        wj *= dt
        ms -= wj
        ms *= touching
    # Contacts have zero cohesion, so this is also their Coulomb limit.
    shear_limit = np.maximum(fn, 0.0, out=dvy)
    if moment:
        mul(shear_limit, pairs.roll, out=mlim)
        mlim += pairs.mcap  # a bond's moment is not capped: it breaks the bond instead
    shear_limit *= pairs.tan_phi
    shear_limit += pairs.cohesion
    broke = _NONE
    if any_bonded:
        np.greater(np.abs(fs, out=tmp), shear_limit, out=over)
        # The tension at the bond's edge: normal force plus bending (Potyondy-Cundall).
        tension = np.negative(fn, out=wi if moment else tmp)
        if moment:
            tension += mul(np.abs(ms, out=tmp), pairs.bend, out=tmp)
        over |= np.greater(tension, pairs.tension, out=touching)
        over &= bonded
        if over.any():
            broke = np.flatnonzero(over)
    if any_bonded and pairs.peak is not None:
        # Utilisation of each bond's strength (1 = failure), for the blast-damage rule.
        with np.errstate(divide="ignore", invalid="ignore"):
            u_t = np.where(tension > 0, tension / pairs.tension, 0.0)
            u_s = np.abs(fs) / shear_limit
        u = np.where(bonded, np.fmax(u_t, u_s), 0.0)
        np.maximum(pairs.peak, np.nan_to_num(u, nan=0.0, posinf=1.0), out=pairs.peak)
    if broke.size:
        bonded[broke] = False
        # A broken bond leaves a frictional contact: no tension, no cohesion, and
        # rolling resistance in place of the bond's moment.
        fn_b = np.where(gap[broke] > 0, fn[broke], 0.0)
        fn[broke] = fn_b
        shear_limit[broke] = np.maximum(fn_b, 0.0) * pairs.tan_phi[broke]
        mlim[broke] = np.maximum(fn_b, 0.0) * pairs.roll[broke]
        pairs.cohesion[broke] = 0.0
        pairs.tension[broke] = 0.0
        pairs.mcap[broke] = 0.0
        pairs.kr[broke] = 2.25 * pairs.kn[broke] * pairs.roll[broke] ** 2
    # Intact bonds are inside their limit (else they broke): one clip serves all.
    # The limit is never negative, so this is np.clip without its dispatch cost.
    np.minimum(fs, shear_limit, out=fs)
    np.maximum(fs, np.negative(shear_limit, out=tmp), out=fs)
    if moment:
        np.minimum(ms, mlim, out=ms)
        np.maximum(ms, np.negative(mlim, out=tmp), out=ms)
    mul(fn, nx, out=fx_p)
    fx_p -= mul(fs, ny, out=tmp)
    mul(fn, ny, out=fy_p)
    fy_p += mul(fs, nx, out=tmp)
    fx = np.bincount(j, fx_p, n)
    fx -= np.bincount(i, fx_p, n)
    fy = np.bincount(j, fy_p, n)
    fy -= np.bincount(i, fy_p, n)
    # Torques: the shear force at the contact point, and the moment (+ms on j, -ms on i).
    ri *= fs
    rj *= fs
    if moment:
        ri += ms
        rj -= ms
    tq = np.bincount(i, ri, n)
    tq += np.bincount(j, rj, n)
    np.negative(tq, out=tq)
    return fx, fy, tq, broke


def strain_energy(pairs: Pairs, px: npt.NDArray, py: npt.NDArray) -> float:
    """Elastic energy stored in the bonds and contacts (J per unit thickness)."""
    dist = np.hypot(px[pairs.j] - px[pairs.i], py[pairs.j] - py[pairs.i])
    gap = pairs.rest - dist
    touching = pairs.bonded | (gap > 0)
    en = 0.5 * pairs.kn * gap * gap
    es = 0.5 * pairs.fs**2 / np.where(pairs.ks > 0, pairs.ks, np.inf)
    er = 0.5 * pairs.ms**2 / np.where(pairs.kr > 0, pairs.kr, np.inf)
    return float(np.sum(np.where(touching, en + es + er, 0.0)))


def gershgorin_omega2(
    pairs: Pairs,
    px: npt.NDArray,
    py: npt.NDArray,
    radius: npt.NDArray,
    mass: npt.NDArray,
    inertia: npt.NDArray,
    n: int,
) -> float:
    """An upper bound on the squared highest natural frequency of the assembly.

    Gershgorin's circle theorem on the mass-normalised stiffness matrix: each
    pair adds ``kn a_n a_n^T + ks a_s a_s^T`` over the six degrees of freedom of
    its two disks; a row's absolute sum bounds the eigenvalues.
    """
    # Every listed pair counts, touching or not: any of them may close within the skin.
    i, j = pairs.i, pairs.j
    dx, dy = px[j] - px[i], py[j] - py[i]
    dist = np.hypot(dx, dy)
    nx, ny = dx / dist, dy / dist
    smi, smj = np.sqrt(mass[i]), np.sqrt(mass[j])
    sii, sij = np.sqrt(inertia[i]), np.sqrt(inertia[j])
    # |a| entries, mass-normalised: (xi, yi, thi, xj, yj, thj)
    an = [np.abs(nx) / smi, np.abs(ny) / smi, 0.0 * nx, np.abs(nx) / smj, np.abs(ny) / smj]
    an_sum = sum(an)
    as_ = [
        np.abs(ny) / smi,
        np.abs(nx) / smi,
        radius[i] / sii,
        np.abs(ny) / smj,
        np.abs(nx) / smj,
        radius[j] / sij,
    ]
    as_sum = sum(as_)
    kn, ks = pairs.kn, pairs.ks
    rows = np.zeros((3, n))
    for dof, owner, a_n, a_s in (
        (0, i, an[0], as_[0]),
        (1, i, an[1], as_[1]),
        (2, i, 0.0, as_[2]),
        (0, j, an[3], as_[3]),
        (1, j, an[4], as_[4]),
        (2, j, 0.0, as_[5]),
    ):
        rows[dof] += np.bincount(owner, kn * a_n * an_sum + ks * a_s * as_sum, n)
    # The moment's spring acts on the relative spin: a_r = (-1/sqrt(I_i), 1/sqrt(I_j)).
    ar_sum = 1.0 / sii + 1.0 / sij
    rows[2] += np.bincount(i, pairs.kr / sii * ar_sum, n)
    rows[2] += np.bincount(j, pairs.kr / sij * ar_sum, n)
    return float(rows.max()) if n else 0.0


def critical_time_step(omega2: float) -> float:
    """The undamped explicit (symplectic Euler) stability limit 2 / omega_max."""
    return 2.0 / math.sqrt(omega2) if omega2 > 0 else math.inf
