"""The disk assembly and its explicit time integration.

Symplectic Euler (leapfrog: ``v += a dt`` then ``x += v dt``) for translation
and spin, with optional Cundall local damping. Forces are accumulated with
``np.bincount``. Rock that does not move costs nothing: every ``check_every``
steps one full step finds the disks that are quiet (slow and in equilibrium),
and the following steps compute only the pairs that touch an awake disk and
integrate only awake disks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from synth.contacts import (
    Bonds,
    ContactLaw,
    Pairs,
    build_pairs,
    critical_time_step,
    gershgorin_omega2,
    pair_forces,
    strain_energy,
)


class SimulationError(RuntimeError):
    """The integration went unstable; nothing is written from such a run."""


@dataclass
class SleepPolicy:
    """When a disk counts as quiet and may sleep.

    A disk is quiet when its speed is below ``speed`` (m/s), its spin times
    radius below ``speed`` and its unbalanced force over mass below ``accel``
    (m/s^2); the awake set is dilated by ``rings`` neighbour rings so that a
    disturbance reaches sleeping rock before it matters.
    """

    speed: float = 1e-4
    accel: float = 5e-2
    rings: int = 2
    check_every: int = 10


class Model:
    """Disks, their pair list and boundary conditions.

    Parameters
    ----------
    x, y, radius
        Disk centres and radii (m).
    density
        Disk material density (kg/m^3); masses are per ``thickness``.
    bonds
        The bond table (indices into the disks).
    law
        Contact law for non-bonded pairs.
    group
        Block index per disk (contacts inside a block take the rock's law).
    dt_safety
        Time step as a fraction of the Gershgorin bound on the critical step.
    skin
        Neighbour-list skin (m); default half the smallest radius.
    """

    def __init__(
        self,
        x: npt.NDArray[np.float64],
        y: npt.NDArray[np.float64],
        radius: npt.NDArray[np.float64],
        density: float | npt.NDArray[np.float64],
        bonds: Bonds,
        law: ContactLaw,
        group: npt.NDArray[np.int64] | None = None,
        *,
        thickness: float = 1.0,
        gravity: float = 0.0,
        dt_safety: float = 0.75,
        skin: float | None = None,
        sleep: SleepPolicy | None = None,
    ):
        n = len(x)
        self.px = np.array(x, dtype=np.float64)
        self.py = np.array(y, dtype=np.float64)
        self.r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)).copy()
        self.vx = np.zeros(n)
        self.vy = np.zeros(n)
        self.w = np.zeros(n)
        self.mass = np.asarray(density) * math.pi * self.r**2 * thickness
        self.mass = np.broadcast_to(self.mass, (n,)).copy()
        self.inertia = 0.5 * self.mass * self.r**2
        self.group = np.zeros(n, np.int64) if group is None else np.asarray(group, np.int64)
        self.ids = np.arange(n)  # original index of each disk, kept through removals
        self.bonds = bonds
        self.law = law
        self.thickness = thickness
        self.gravity = gravity
        self.skin = 0.5 * float(self.r.min()) if skin is None else skin
        self.sleep = sleep or SleepPolicy()
        self.dt_safety = dt_safety
        self.free_x = np.ones(n)
        self.free_y = np.ones(n)
        self.free_w = np.ones(n)
        self.ext_fx = np.zeros(n)
        self.ext_fy = np.zeros(n)
        self.dash_x = np.zeros(n)  # N s/m, viscous boundary coefficients
        self.dash_y = np.zeros(n)
        self.load_ids = np.zeros(0, dtype=np.int64)
        self.load_len = np.zeros(0)
        self.pressure: Callable[[float], float] | None = None
        self.local_damping = 0.0
        self.spin_damping = 0.0  # 1/s, viscous decay rate of spin while settling
        # Local damping per disk: with undamped_flight, 0 for the disks of a block in
        # free flight (see _damped).
        self.undamped_flight = False
        self.damp = np.ones(n)
        self.t = 0.0
        self.steps = 0
        self.pair_steps = 0
        self.particle_steps = 0
        self.rebuilds = 0
        self._weight: tuple = (None, 0.0, None)  # (mass array, gravity, mass * gravity)
        self._dash_on: bool | None = None  # fixed during run(); None: look at dash_x, dash_y
        self.pairs: Pairs = self._rebuild(None)
        self.dt = self.stable_dt()

    # ---------------------------------------------------------- bookkeeping

    @property
    def n(self) -> int:
        return len(self.px)

    def _rebuild(self, old: Pairs | None) -> Pairs:
        self._x0, self._y0 = self.px.copy(), self.py.copy()
        self.rebuilds += 1
        pairs = build_pairs(
            self.px, self.py, self.r, self.mass, self.group, self.bonds, self.law, self.skin, old
        )
        if old is not None and old.peak is not None:
            pairs.peak = np.zeros(len(pairs))
        return pairs

    def stable_dt(self) -> float:
        """``dt_safety`` times the Gershgorin bound on the critical step."""
        omega2 = gershgorin_omega2(
            self.pairs, self.px, self.py, self.r, self.mass, self.inertia, self.n
        )
        # Pair dashpots lower the limit by sqrt(1 + zeta^2) - zeta (5 % at zeta 0.05),
        # well inside the safety factor.
        return self.dt_safety * critical_time_step(omega2)

    def sync_bonds(self) -> None:
        """Copy broken-bond flags from the pair list into the bond table."""
        p = self.pairs
        was = p.bond >= 0
        assert self.bonds.intact is not None and self.bonds.peak is not None  # __post_init__
        self.bonds.intact[p.bond[was]] &= p.bonded[was]
        if p.peak is not None:
            b = p.bond[was]
            self.bonds.peak[b] = np.maximum(self.bonds.peak[b], p.peak[was])

    def track_utilisation(self, on: bool) -> None:
        """Start (with zeroed peaks) or stop recording each bond's peak utilisation."""
        self.sync_bonds()
        if on:
            assert self.bonds.peak is not None  # Bonds.__post_init__ fills it
            self.bonds.peak[:] = 0.0
            self.pairs.peak = np.zeros(len(self.pairs))
        else:
            self.pairs.peak = None

    def remove(self, drop: npt.NDArray[np.bool_]) -> None:
        """Delete disks (excavation); their bonds and pairs go with them."""
        self.sync_bonds()
        keep = ~drop
        new_index = np.cumsum(keep) - 1
        bkeep = keep[self.bonds.i] & keep[self.bonds.j]
        bonds = self.bonds.subset(bkeep)
        bonds.i = new_index[bonds.i]
        bonds.j = new_index[bonds.j]
        self.bonds = bonds
        for name in (
            "px py r vx vy w mass inertia group ids free_x free_y free_w ext_fx ext_fy "
            "dash_x dash_y damp"
        ).split():
            setattr(self, name, getattr(self, name)[keep])
        lkeep = keep[self.load_ids]
        self.load_ids = new_index[self.load_ids[lkeep]]
        self.load_len = self.load_len[lkeep]
        self.pairs = self._rebuild(None)

    # ------------------------------------------------------------ energies

    def kinetic_energy(self) -> float:
        translation = np.dot(self.mass, self.vx**2 + self.vy**2)
        return float(0.5 * (translation + np.dot(self.inertia, self.w**2)))

    def synchronized_kinetic_energy(self) -> float:
        """Kinetic energy at the integer time level of the positions.

        Symplectic Euler keeps velocities half a step behind the positions
        (leapfrog); adding half a step of the current acceleration brings them
        level, so that kinetic plus strain energy is a conserved quantity to
        second order in dt.
        """
        fx, fy, tq = self._forces(self.pairs.take(np.arange(len(self.pairs))), dt=0.0)
        h = 0.5 * self.dt
        vx = self.vx + fx / self.mass * h * self.free_x
        vy = self.vy + fy / self.mass * h * self.free_y
        w = self.w + tq / self.inertia * h
        return float(0.5 * (np.dot(self.mass, vx**2 + vy**2) + np.dot(self.inertia, w**2)))

    def strain_energy(self) -> float:
        return strain_energy(self.pairs, self.px, self.py)

    def momentum(self) -> tuple[float, float, float]:
        """Linear momentum (x, y) and angular momentum about the origin."""
        px = float(np.dot(self.mass, self.vx))
        py = float(np.dot(self.mass, self.vy))
        lz = float(
            np.dot(self.mass, self.px * self.vy - self.py * self.vx) + np.dot(self.inertia, self.w)
        )
        return px, py, lz

    # ---------------------------------------------------------- integration

    def _forces(
        self, pairs: Pairs, dt: float | None = None
    ) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray]:
        fx, fy, tq, _ = pair_forces(
            pairs,
            self.px,
            self.py,
            self.vx,
            self.vy,
            self.w,
            self.r,
            self.dt if dt is None else dt,
            self.n,
        )
        dash = self._dash_on
        if dash is None:
            dash = bool(self.dash_x.any() or self.dash_y.any())
        if dash:
            fx += self.ext_fx - self.dash_x * self.vx
            fy += self.ext_fy - self.dash_y * self.vy
        else:
            # Rollers (no dashpots) on most steps: skip multiplying by zeros.
            fx += self.ext_fx
            fy += self.ext_fy
        if self.gravity:
            # The weights change only with the mass array (compact steps swap it in
            # and out) or gravity; recomputing them every step cost two array passes.
            w_mass, w_g, weight = self._weight
            if w_mass is not self.mass or w_g != self.gravity:
                weight = self.mass * self.gravity
                self._weight = (self.mass, self.gravity, weight)
            fy -= weight
        if self.pressure is not None and len(self.load_ids):
            p = self.pressure(self.t)
            if p:
                fy[self.load_ids] -= p * self.load_len * self.thickness
        return fx, fy, tq

    def _advance(
        self,
        fx: npt.NDArray,
        fy: npt.NDArray,
        tq: npt.NDArray,
        awake: npt.NDArray[np.int64] | None,
    ) -> None:
        dt = self.dt
        lam = self.local_damping
        if awake is None:
            vx, vy, w = self.vx, self.vy, self.w
            m, inertia, fxm, fym = self.mass, self.inertia, self.free_x, self.free_y
        else:
            fx, fy, tq = fx[awake], fy[awake], tq[awake]
            vx, vy, w = self.vx[awake], self.vy[awake], self.w[awake]
            m, inertia = self.mass[awake], self.inertia[awake]
            fxm, fym = self.free_x[awake], self.free_y[awake]
        if lam:
            lam_d = lam * (self.damp if awake is None else self.damp[awake])
            fx = fx - lam_d * np.abs(fx) * np.sign(vx)
            fy = fy - lam_d * np.abs(fy) * np.sign(vy)
            tq = tq - lam_d * np.abs(tq) * np.sign(w)
        vx = (vx + fx / m * dt) * fxm
        vy = (vy + fy / m * dt) * fym
        w = (w + tq / inertia * dt) * (self.free_w if awake is None else self.free_w[awake])
        if self.spin_damping:
            # Without rolling resistance in the contact law a free disk rolls forever on
            # a flat floor; decaying its spin lets friction bring rubble to rest.
            w = w * math.exp(-self.spin_damping * dt)
        if awake is None:
            self.vx, self.vy, self.w = vx, vy, w
            self.px += vx * dt
            self.py += vy * dt
            self.particle_steps += self.n
        else:
            self.vx[awake], self.vy[awake], self.w[awake] = vx, vy, w
            self.px[awake] += vx * dt
            self.py[awake] += vy * dt
            self.particle_steps += len(awake)
        self.t += dt
        self.steps += 1

    _LOCAL = "px py vx vy w r mass inertia free_x free_y free_w ext_fx ext_fy dash_x dash_y damp"

    def _compact_substeps(self, awake_mask: npt.NDArray[np.bool_], n_sub: int) -> None:
        """``n_sub`` steps of the awake disks only, on compact copies of the arrays.

        The copies hold the awake disks and the sleeping disks they touch (held
        fixed), so a step costs in proportion to the awake rock, not the scene.
        """
        p = self.pairs
        sel = np.flatnonzero(awake_mask[p.i] | awake_mask[p.j])
        sub = p.take(sel)
        in_nodes = awake_mask.copy()
        in_nodes[sub.i] = True
        in_nodes[sub.j] = True
        nodes = np.flatnonzero(in_nodes)
        local = np.full(self.n, -1, dtype=np.int64)
        local[nodes] = np.arange(len(nodes))
        sub.i = local[sub.i]
        sub.j = local[sub.j]
        names = self._LOCAL.split()
        full = {k: getattr(self, k) for k in names}
        loads = (self.load_ids, self.load_len)
        for k in names:
            setattr(self, k, full[k][nodes])
        moving = awake_mask[nodes].astype(np.float64)
        self.free_x = self.free_x * moving
        self.free_y = self.free_y * moving
        self.free_w = self.free_w * moving
        at = local[self.load_ids]
        self.load_ids, self.load_len = at[at >= 0], self.load_len[at >= 0]
        try:
            for _ in range(n_sub):
                fx, fy, tq = self._forces(sub)
                self._advance(fx, fy, tq, None)
            for k in ("px", "py", "vx", "vy", "w"):
                full[k][nodes] = getattr(self, k)
        finally:
            for k in names:
                setattr(self, k, full[k])
            self.load_ids, self.load_len = loads
        # _advance counted the held neighbours too; count only the disks that moved.
        self.particle_steps -= n_sub * (len(nodes) - int(awake_mask.sum()))
        p.put_state(sel, sub)
        self.pair_steps += n_sub * len(sel)

    def _quiet(self, fx: npt.NDArray, fy: npt.NDArray) -> npt.NDArray[np.bool_]:
        s = self.sleep
        v2 = self.vx**2 + self.vy**2 + (self.w * self.r) ** 2
        a2 = ((fx * self.free_x) ** 2 + (fy * self.free_y) ** 2) / self.mass**2
        return (v2 < s.speed**2) & (a2 < s.accel**2)

    def _dilate(self, awake: npt.NDArray[np.bool_], rings: int) -> npt.NDArray[np.bool_]:
        i, j = self.pairs.i, self.pairs.j
        for _ in range(rings):
            hit = np.bincount(i, awake[j], self.n) + np.bincount(j, awake[i], self.n)
            awake = awake | (hit > 0)
        return awake

    def _damped(self) -> npt.NDArray[np.float64]:
        """1 for the disks of a block touching another block or held, 0 for a block in flight.

        Cundall's local damping opposes the unbalanced force, which for a falling
        block is its weight: applied to it, 0.7 slows a free fall to 0.3 g, so a
        block falling the opening's height took 3.4 s instead of 1.9 s and was
        surveyed in mid-air. The damping stands in for energy lost in contacts; a
        block touching nothing but itself loses none.
        """
        p = self.pairs
        dist2 = (self.px[p.j] - self.px[p.i]) ** 2 + (self.py[p.j] - self.py[p.i]) ** 2
        touching = p.bonded | (dist2 < p.rest**2)
        cross = touching & (self.group[p.i] != self.group[p.j])
        nb = int(self.group.max()) + 1 if self.n else 0
        held = np.bincount(self.group[p.i[cross]], minlength=nb)
        held += np.bincount(self.group[p.j[cross]], minlength=nb)
        fixed = (self.free_x == 0) | (self.free_y == 0) | (self.ext_fx != 0) | (self.ext_fy != 0)
        held += np.bincount(self.group[fixed], minlength=nb)
        return (held[self.group] > 0).astype(np.float64)

    def _check(self, what: str) -> None:
        speed2 = self.vx**2 + self.vy**2
        if not (np.isfinite(self.px).all() and np.isfinite(self.py).all()):
            bad = "non-finite positions"
        elif not np.isfinite(speed2).all():
            bad = "non-finite velocities"
        else:
            # A disk crossing half its radius in one step means the step is unstable.
            limit = (0.5 * self.r / self.dt) ** 2
            over = speed2 > limit
            if not over.any():
                return
            k = int(np.argmax(speed2))
            bad = (
                f"disk {int(self.ids[k])} moves {math.sqrt(speed2[k]):.3g} m/s, more than half "
                f"its radius per step"
            )
        raise SimulationError(
            f"simulation unstable during {what} at step {self.steps} (t = {self.t:.6g} s, "
            f"dt = {self.dt:.3g} s): {bad}; reduce dt_safety or check stiffness and masses"
        )

    def run(
        self,
        duration: float,
        *,
        sleep: bool = False,
        keep_awake: Callable[[Model], npt.NDArray[np.bool_]] | None = None,
        stop: Callable[[Model], bool] | None = None,
        what: str = "run",
    ) -> None:
        """Advance by ``duration`` seconds, or until ``stop(model)`` is true.

        Parameters
        ----------
        sleep
            Let quiet disks sleep (see :class:`SleepPolicy`).
        keep_awake
            With ``sleep``, disks that must be integrated whatever their state
            (e.g. those the blast wave may have reached), as a boolean mask.
        stop
            Checked every ``check_every`` steps.
        """
        self._dash_on = bool(self.dash_x.any() or self.dash_y.any())
        try:
            self._run(duration, sleep, keep_awake, stop, what)
        finally:
            self._dash_on = None

    def _run(
        self,
        duration: float,
        sleep: bool,
        keep_awake: Callable[[Model], npt.NDArray[np.bool_]] | None,
        stop: Callable[[Model], bool] | None,
        what: str,
    ) -> None:
        t_end = self.t + duration
        chunk = max(1, self.sleep.check_every)
        while self.t < t_end - 0.5 * self.dt:
            # Rebuild when the farthest-moved disk could pass half the skin in this chunk.
            moved2 = np.max((self.px - self._x0) ** 2 + (self.py - self._y0) ** 2, initial=0)
            vmax = math.sqrt(np.max(self.vx**2 + self.vy**2, initial=0))
            if math.sqrt(moved2) + 2 * vmax * self.dt * chunk > 0.5 * self.skin:
                self.sync_bonds()
                self.pairs = self._rebuild(self.pairs)
                self.dt = min(self.dt, self.stable_dt())
            if self.local_damping and self.undamped_flight:
                self.damp = self._damped()
            fx, fy, tq = self._forces(self.pairs)
            self.pair_steps += len(self.pairs)
            awake_mask = None
            if sleep:
                awake_mask = self._dilate(~self._quiet(fx, fy), self.sleep.rings)
                if keep_awake is not None:
                    awake_mask |= keep_awake(self)
            self._advance(fx, fy, tq, None)
            n_sub = min(chunk - 1, math.floor((t_end - self.t) / self.dt + 0.5))
            if n_sub > 0:
                if awake_mask is None or awake_mask.all():
                    for _ in range(n_sub):
                        fx, fy, tq = self._forces(self.pairs)
                        self._advance(fx, fy, tq, None)
                    self.pair_steps += n_sub * len(self.pairs)
                else:
                    asleep = ~awake_mask
                    self.vx[asleep] = 0.0
                    self.vy[asleep] = 0.0
                    self.w[asleep] = 0.0
                    if awake_mask.any():
                        self._compact_substeps(awake_mask, n_sub)
                    else:
                        # Everything sleeps: time passes, nothing moves.
                        self.t += n_sub * self.dt
                        self.steps += n_sub
            self._check(what)
            if stop is not None and stop(self):
                break
        self.sync_bonds()
