"""The simulation stages: gravity equilibrium, excavation, blasts and settling.

Each stage ends in a settled state; the blasts' damage accumulates. A state
after a stage is one survey epoch (:class:`Epoch`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from synth.blast import Pulse
from synth.boundaries import apply_rollers, find_boundary, remap, replace_rollers_by_dashpots
from synth.contacts import Bonds, ContactLaw, pair_forces
from synth.integrator import Model, SimulationError, SleepPolicy
from synth.lattice import Packing, build_packing
from synth.scene import Scene

#: Calibration of the study's peak load for the rigid physics (docs/SIMULATOR.md);
#: each physics carries its own (:attr:`Physics.calibration`).
DEFAULT_CALIBRATION = 0.009


@dataclass(frozen=True)
class RunConfig:
    """How a blast sequence is run (everything that is not the scene).

    Parameters
    ----------
    pulse
        The blast load; ``pulse.calibration`` scales the study's peak.
    local_damping
        Cundall local damping while settling (gravity, excavation, after blasts).
    spin_damping
        Viscous decay rate (1/s) of disk spin while settling, standing in for
        rolling resistance so loose rubble comes to rest (0 with the
        parallel-bond physics, whose contacts resist rolling).
    undamped_flight
        Spare blocks in free flight the local damping (which would slow their
        fall to 0.3 g).
    dynamic_damping
        Cundall local damping during a blast's dynamic window (0: the wave
        travels undamped; energy leaves through the dashpots).
    damping_ratio
        Critical-damping ratio of the pair dashpots.
    settle_speed
        Settling ends when the kinetic energy is below that of the whole mass
        moving at this speed (m/s), i.e. ``KE < M settle_speed^2 / 2``.
    settle_cap
        Longest settle phase (simulated s), whatever the kinetic energy.
    dynamic_window
        Simulated time of a blast before settling starts; default the pulse
        plus two passes of a P wave through the model height.
    damage_softening
        How much of a bond's blast damage its stiffness loses too: its normal
        and shear stiffness are the intact ones times ``1 - damage_softening *
        damage`` (0: damage weakens, never softens; the blast-damage rule and
        its ``damage_threshold`` and ``damage_rate`` are in :meth:`Simulation._damage`).
    """

    blasts: int = 20
    pulse: Pulse = field(default_factory=lambda: Pulse(calibration=DEFAULT_CALIBRATION))
    seed: int = 0
    local_damping: float = 0.7
    spin_damping: float = 20.0
    undamped_flight: bool = False
    dynamic_damping: float = 0.0
    damping_ratio: float = 0.05
    dt_safety: float = 0.75
    settle_speed: float = 1e-3
    settle_cap: float = 2.0
    gravity_cap: float = 6.0
    dynamic_window: float | None = None
    sleep: SleepPolicy = field(default_factory=SleepPolicy)
    zone_depth: float = 3.0
    crown_zone_depth: float = 8.0
    excavation_stages: int = 10
    damage_threshold: float = 0.5
    damage_rate: float = 0.5
    damage_softening: float = 0.0


@dataclass(frozen=True)
class Physics:
    """A named, calibrated model of the rock: what it changes in a scene and a run.

    Parameters
    ----------
    scene
        :class:`~synth.scene.Scene` fields it sets.
    run
        :class:`RunConfig` fields it sets.
    calibration
        Its factor on the study's peak load (``Pulse.calibration``), found
        against the study's Table 5 for this model (docs/SIMULATOR.md).
    """

    scene: dict[str, object]
    run: dict[str, object]
    calibration: float


#: The physics of a simulation (docs/SIMULATOR.md). ``parallel-bond``, the default:
#: bonds with a moment, rolling resistance, undamped free flight, damaged rock
#: softer, settle phases ending on their tolerance, on the turned lattice whose roof
#: can yield, with the damage rule and calibration that follow the study's Table 5.
#: ``rigid``: the first model (bonds without a moment, spin decay for rubble, damped
#: falls, 2 s settle caps, rows lattice), kept as what the default is measured against.
PHYSICS: dict[str, Physics] = {
    "rigid": Physics(scene={"lattice": "rows"}, run={}, calibration=DEFAULT_CALIBRATION),
    "parallel-bond": Physics(
        scene={"bond_radius": 1.0, "rolling_friction": 0.1, "lattice": "columns"},
        run={
            "spin_damping": 0.0,
            "undamped_flight": True,
            "damage_softening": 1.0,
            "settle_cap": 10.0,
            "damage_threshold": 0.3,
            "damage_rate": 0.15,
        },
        calibration=0.0055,
    ),
}

#: The physics the commands and campaigns use unless told otherwise.
DEFAULT_PHYSICS = "parallel-bond"


def with_physics(name: str, scene: Scene, config: RunConfig) -> tuple[Scene, RunConfig]:
    """The scene and run configuration with the named physics (:data:`PHYSICS`).

    The physics' calibration replaces ``config.pulse.calibration``; set another one
    after this call to override it.
    """
    try:
        physics = PHYSICS[name]
    except KeyError:
        raise ValueError(f"unknown physics {name!r}; choose one of {sorted(PHYSICS)}") from None
    pulse = replace(config.pulse, calibration=physics.calibration)
    config = replace(config, pulse=pulse, **physics.run)  # type: ignore[arg-type]
    return scene.with_(**physics.scene), config


@dataclass
class Epoch:
    """The settled state after one stage."""

    event: int
    centroids: npt.NDArray[np.float64]  # (blocks, 2)
    crown_displacement: float
    max_displacement: float
    broken_fraction: float
    sim_time: float
    steps: int
    settle_time: float = 0.0  # simulated s of the settle phase that ended this stage
    settled: bool = True  # the settle phase ended on its tolerance, not on the cap


def make_bonds(scene: Scene, packing: Packing, cohesion_scale: float = 1.0) -> Bonds:
    """Bond table of a packing with the rock's or the joint's properties."""
    area = scene.bond_length() * scene.thickness
    joint = packing.bond_joint
    s = packing.bond_strength
    rock, jp = scene.rock, scene.joints
    kn = np.where(joint, scene.joint_normal_stiffness(), scene.rock_normal_stiffness())
    ks = np.where(joint, scene.joint_shear_stiffness(), scene.rock_shear_stiffness())
    tension = np.where(joint, jp.tensile_strength, rock.tensile_strength) * area * s
    cohesion = np.where(joint, jp.cohesion, rock.cohesion) * area * s * cohesion_scale
    tan_phi = np.tan(np.radians(np.where(joint, jp.friction_deg, rock.friction_deg)))
    rest = geostatic_rest_lengths(scene, packing, kn)
    return Bonds(packing.bond_i, packing.bond_j, kn, ks, tension, cohesion, tan_phi, rest)


def geostatic_rest_lengths(
    scene: Scene, packing: Packing, kn: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Bond rest lengths that make the undeformed packing carry the geostatic stress.

    Vertical stress rho g depth, horizontal K0 times that, no shear. In a
    triangular lattice with bonds at 0, 60 and 120 degrees, the stress of a
    cell is (1 / (A t)) sum_k F_k d n_k n_k^T with A = 2 sqrt(3) r^2 per disk:
    the inclined bonds carry F_d = (2/3) sqrt(3) r t P_yy and the horizontal
    ones F_h = sqrt(3) r t P_xx - F_d / 2. The surface is taken half a row
    pitch above the top row, which makes the top row's weight balance exactly.
    Starting in equilibrium avoids the shock (and the spurious joint opening)
    of switching gravity on at once. A ``"columns"`` packing is the same with x
    and y exchanged: bonds at 30 and 150 degrees carry (2/3) sqrt(3) r t P_xx,
    the vertical ones sqrt(3) r t P_yy less half that, and the surface is a
    radius above the highest disks (its columns' tops alternate by a radius).
    """
    r, t = scene.particle_radius, scene.thickness
    x, y, i, j = packing.x, packing.y, packing.bond_i, packing.bond_j
    dx, dy = x[j] - x[i], y[j] - y[i]
    d = np.hypot(dx, dy)
    columns = scene.lattice == "columns"
    surface = y.max() + (r if columns else 0.5 * math.sqrt(3.0) * r)
    depth = np.maximum(surface - 0.5 * (y[i] + y[j]), 0.0)
    p_yy = scene.rock.density * scene.gravity * depth
    p_xx = scene.lateral_stress_ratio * p_yy
    if columns:
        f_inclined = (2.0 / 3.0) * math.sqrt(3.0) * r * t * p_xx
        f_vertical = math.sqrt(3.0) * r * t * p_yy - 0.5 * f_inclined
        force = np.where(np.abs(dx) < 0.1 * d, f_vertical, f_inclined)
        return d + force / kn
    f_d = (2.0 / 3.0) * math.sqrt(3.0) * r * t * p_yy
    f_h = math.sqrt(3.0) * r * t * p_xx - 0.5 * f_d
    horizontal = np.abs(dy) < 0.1 * d
    force = np.where(horizontal, f_h, f_d)
    return d + force / kn


def contact_law(scene: Scene, damping_ratio: float) -> ContactLaw:
    return ContactLaw(
        kn_same=scene.rock_normal_stiffness(),
        ks_same=scene.rock_shear_stiffness(),
        tan_same=math.tan(math.radians(scene.rock.friction_deg)),
        kn_diff=scene.joint_normal_stiffness(),
        ks_diff=scene.joint_shear_stiffness(),
        tan_diff=math.tan(math.radians(scene.joints.friction_deg)),
        damping_ratio=damping_ratio,
        bond_radius=scene.bond_radius,
        rolling_friction=scene.rolling_friction,
    )


class Simulation:
    """A blast sequence on one scene.

    Call :meth:`prepare` (gravity equilibrium and excavation, giving epoch 0),
    then :meth:`blast` once per blast. ``progress(fraction)`` is called during
    a blast.
    """

    def __init__(self, scene: Scene, config: RunConfig | None = None):
        self.scene = scene
        self.config = config or RunConfig()
        rng = np.random.default_rng(self.config.seed)
        packing = build_packing(scene, rng)
        self.packing = packing
        self.model = Model(
            packing.x,
            packing.y,
            packing.radius,
            scene.disk_density(),
            make_bonds(scene, packing),
            contact_law(scene, self.config.damping_ratio),
            packing.block,
            thickness=scene.thickness,
            gravity=scene.gravity,
            dt_safety=self.config.dt_safety,
            sleep=self.config.sleep,
        )
        self.boundary = find_boundary(
            self.model.px, self.model.py, scene.particle_radius, scene.lattice
        )
        self.ref_x = self.model.px.copy()
        self.ref_y = self.model.py.copy()
        self.n_bonds0 = 0
        self.blasts_done = 0
        self.block_ids = packing.block_ids
        self.epochs: list[Epoch] = []
        self.settle_time = 0.0

    # --------------------------------------------------------------- stages

    def _ke_tol(self) -> float:
        return 0.5 * float(self.model.mass.sum()) * self.config.settle_speed**2

    def _settle(self, cap: float, what: str, progress: Callable[[float], None] | None) -> bool:
        """Settle until the kinetic energy is below its tolerance, or ``cap``; whether it was."""
        m = self.model
        m.local_damping = self.config.local_damping
        m.spin_damping = self.config.spin_damping
        m.undamped_flight = self.config.undamped_flight
        ke_tol = self._ke_tol()
        t0 = m.t

        def stop(model: Model) -> bool:
            if progress is not None:
                progress(min(1.0, (model.t - t0) / cap))
            return model.kinetic_energy() < ke_tol and model.t - t0 > 20 * model.dt

        m.run(cap, sleep=True, stop=stop, what=what)
        m.spin_damping = 0.0
        m.damp[:] = 1.0
        self.settle_time = m.t - t0
        return m.kinetic_energy() < ke_tol

    def prepare(self) -> Epoch:
        """Gravity equilibrium on rollers, then the excavation; returns epoch 0."""
        m, s = self.model, self.scene
        apply_rollers(m, self.boundary)
        self._settle(self.config.gravity_cap, "gravity equilibrium", None)
        # Displacements count from the pre-excavation equilibrium (the natural state).
        self.ref_x = m.px.copy()
        self.ref_y = m.py.copy()
        drop = s.in_opening(m.px, m.py)
        keep = ~drop
        support_x, support_y = self._support_of(drop)
        self.boundary = remap(self.boundary, keep)
        m.remove(drop)
        apply_rollers(m, self.boundary)
        # Relaxation: the excavated rock's pull on the walls is released in steps,
        # as a staged excavation would, rather than in one shock. Rock that falls
        # into the opening meanwhile is mucked out (removed), as on site, so the
        # natural state is the standing rock.
        base_x, base_y = m.ext_fx.copy(), m.ext_fy.copy()
        support_x, support_y = support_x[keep], support_y[keep]
        stages = max(1, self.config.excavation_stages)
        for k in range(1, stages + 1):
            left = 1.0 - k / stages
            m.ext_fx = base_x + left * support_x
            m.ext_fy = base_y + left * support_y
            cap = self.config.gravity_cap if k == stages else self.config.gravity_cap / stages
            t_stage = m.t
            while True:
                self._settle(min(0.05, cap), f"excavation stage {k}", None)
                fallen = s.in_opening(m.px, m.py)
                if fallen.any():
                    kept = ~fallen
                    self.boundary = remap(self.boundary, kept)
                    base_x, base_y = base_x[kept], base_y[kept]
                    support_x, support_y = support_x[kept], support_y[kept]
                    m.remove(fallen)
                    continue
                if m.kinetic_energy() < self._ke_tol() or m.t - t_stage >= cap:
                    break
        # Epoch 0's settle phase is the last excavation stage's, not its last 0.05 s slice.
        self.settle_time = m.t - t_stage
        self.n_bonds0 = len(m.bonds)
        self.tension0 = m.bonds.tension.copy()
        self.cohesion0 = m.bonds.cohesion.copy()
        self.kn0 = m.bonds.kn.copy()
        self.ks0 = m.bonds.ks.copy()
        self.damage = np.zeros(len(m.bonds))
        self.block_index = self.packing.block[m.ids]
        present = np.unique(self.block_index)
        self.block_ids = self.packing.block_ids[present]
        self.block_of_disk = np.searchsorted(present, self.block_index)
        self.block_count = np.bincount(self.block_of_disk, minlength=len(present))
        self._zones()
        m.pressure = None
        m.load_ids = self.boundary.top
        m.load_len = np.full(len(self.boundary.top), self.boundary.row_length)
        epoch = self.measure(0, settled=m.kinetic_energy() < self._ke_tol())
        self.epochs.append(epoch)
        return epoch

    def _damage(self) -> None:
        """Blast damage: bonds loaded near their strength lose some of it.

        A bond whose peak utilisation u (load over strength, 1 = failure) in a
        blast exceeds ``damage_threshold`` gains damage
        ``damage_rate (u - threshold) / (1 - threshold)``; its tensile strength
        and cohesion are the intact ones times ``1 - damage``. This is what
        makes identical blasts accumulate damage, as in the study.
        """
        c, b = self.config, self.model.bonds
        if c.damage_rate <= 0:
            return
        th = c.damage_threshold
        assert b.peak is not None and b.intact is not None  # Bonds.__post_init__ fills them
        excess = np.clip((b.peak - th) / (1.0 - th), 0.0, None)
        self.damage = np.minimum(self.damage + c.damage_rate * excess * b.intact, 1.0)
        keep = 1.0 - self.damage
        b.tension = self.tension0 * keep
        b.cohesion = self.cohesion0 * keep
        # Damaged rock is softer as well as weaker (continuum damage: E = E0 (1 - D)),
        # which lets a damaged roof sag before it breaks.
        soft = 1.0 - c.damage_softening * self.damage
        b.kn = self.kn0 * soft
        b.ks = self.ks0 * soft
        b.intact &= self.damage < 1.0
        self.model.pairs = self.model._rebuild(self.model.pairs)

    def _support_of(
        self, drop: npt.NDArray[np.bool_]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Force the disks in ``drop`` exert on the others (zero on themselves)."""
        m = self.model
        p = m.pairs
        across = np.flatnonzero(drop[p.i] != drop[p.j])
        fx, fy, _, _ = pair_forces(p.take(across), m.px, m.py, m.vx, m.vy, m.w, m.r, 0.0, m.n)
        fx[drop] = 0.0
        fy[drop] = 0.0
        return fx, fy

    def _zones(self) -> None:
        m, s = self.model, self.scene
        d = s.distance_to_opening(m.px, m.py)
        near = d <= self.config.zone_depth
        cx = s.opening_center_x
        self.crown_zone = (
            (d <= self.config.crown_zone_depth)
            & (m.py > s.springline_y)
            & (np.abs(m.px - cx) <= s.opening_width / 4)
        )
        self.boundary_blocks = np.unique(self.block_of_disk[near])
        if not len(self.boundary_blocks):
            # Disks larger than the zone's depth leave no centre near the opening, and
            # a survey of this scene would have no block to measure there.
            raise SimulationError(
                f"no disk lies within {self.config.zone_depth:g} m of the opening: disks of "
                f"radius {s.particle_radius:g} m are too coarse for this scene"
            )

    def blast(self, progress: Callable[[float], None] | None = None) -> Epoch:
        """One blast: the pulse on the surface, the wave, then settling."""
        m, s, c = self.model, self.scene, self.config
        cp = s.lattice_p_wave_speed()
        window = c.dynamic_window
        if window is None:
            window = c.pulse.duration + 2.0 * s.height / cp
        t0 = m.t
        pulse = c.pulse
        m.pressure = lambda t: pulse(t - t0)
        m.local_damping = c.dynamic_damping
        top = s.height
        margin = 4 * s.particle_radius + cp * m.dt * m.sleep.check_every * 2

        def reached(model: Model) -> npt.NDArray[np.bool_]:
            front = top - 1.2 * cp * (model.t - t0) - margin
            return model.py > front

        # Dynamic window on absorbing boundaries; settling on rollers again, so
        # the settled rock has a restraint to settle against (dashpots alone
        # have no stiffness and would let the whole model creep).
        rho = s.rock.density
        replace_rollers_by_dashpots(m, self.boundary, rho * cp, rho * s.lattice_s_wave_speed())
        m.track_utilisation(True)
        t_end = t0 + window
        what = f"blast {self.blasts_done + 1}"
        steps = 20
        for k in range(steps):
            m.run(window / steps, sleep=True, keep_awake=reached, what=what)
            if progress is not None:
                progress(0.5 * (k + 1) / steps)
        if m.t < t_end:
            m.run(t_end - m.t, sleep=True, keep_awake=reached, what=what)
        m.pressure = None
        m.track_utilisation(False)
        self._damage()
        apply_rollers(m, self.boundary)

        def settle_progress(f: float) -> None:
            if progress is not None:
                progress(0.5 + 0.5 * f)

        settled = self._settle(
            c.settle_cap, f"settling after blast {self.blasts_done + 1}", settle_progress
        )
        self.blasts_done += 1
        epoch = self.measure(self.blasts_done, settled=settled)
        self.epochs.append(epoch)
        return epoch

    # ---------------------------------------------------------- measurement

    def centroids(self) -> npt.NDArray[np.float64]:
        """True centroid of every block (mean of its equal-area disks), (blocks, 2)."""
        m = self.model
        b, nb = self.block_of_disk, len(self.block_ids)
        cx = np.bincount(b, m.px, nb) / self.block_count
        cy = np.bincount(b, m.py, nb) / self.block_count
        return np.column_stack([cx, cy])

    def measure(self, event: int, *, settled: bool = True) -> Epoch:
        m = self.model
        ux = m.px - self.ref_x[m.ids]
        uy = m.py - self.ref_y[m.ids]
        u = np.hypot(ux, uy)
        crown = float(u[self.crown_zone].mean()) if self.crown_zone.any() else 0.0
        cen = self.centroids()
        b, nb = self.block_of_disk, len(self.block_ids)
        ref = np.column_stack(
            [
                np.bincount(b, self.ref_x[m.ids], nb) / self.block_count,
                np.bincount(b, self.ref_y[m.ids], nb) / self.block_count,
            ]
        )
        block_u = np.hypot(*(cen - ref).T)
        max_u = float(block_u[self.boundary_blocks].max())
        assert m.bonds.intact is not None  # Bonds.__post_init__ fills it
        broken = 1.0 - float(m.bonds.intact.mean()) if len(m.bonds) else 0.0
        return Epoch(event, cen, crown, max_u, broken, m.t, m.steps, self.settle_time, settled)
