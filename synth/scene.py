"""The scene: geometry, materials, joint sets and resolution of the tunnel model.

Every number the study gives (METHOD.md section 4) is a field of :class:`Scene`
with the study's value as its default, so a campaign can vary any of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Material:
    """Mohr-Coulomb strength and elastic moduli of the intact rock."""

    density: float = 2300.0  # kg/m3
    bulk_modulus: float = 4.17e9  # Pa
    shear_modulus: float = 1.92e9  # Pa
    friction_deg: float = 35.0
    cohesion: float = 0.5e6  # Pa
    tensile_strength: float = 1.0e6  # Pa

    @property
    def p_wave_modulus(self) -> float:
        """K + 4G/3, the modulus that sets the P-wave speed."""
        return self.bulk_modulus + 4.0 * self.shear_modulus / 3.0

    @property
    def p_wave_speed(self) -> float:
        return math.sqrt(self.p_wave_modulus / self.density)

    @property
    def s_wave_speed(self) -> float:
        return math.sqrt(self.shear_modulus / self.density)


@dataclass(frozen=True)
class JointSet:
    """A persistent joint set: parallel planes at ``spacing`` dipping ``dip_deg``."""

    dip_deg: float
    spacing: float = 5.0  # m
    offset: float = 0.0  # m, shift of the set along its normal

    def normal(self) -> npt.NDArray[np.float64]:
        d = math.radians(self.dip_deg)
        return np.array([-math.sin(d), math.cos(d)])

    def cell(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray:
        """Index of the slab between two joints of this set that each point lies in."""
        n = self.normal()
        return np.floor((x * n[0] + y * n[1] - self.offset) / self.spacing).astype(np.int64)


@dataclass(frozen=True)
class JointProperties:
    """Strength and stiffness of the joints (per unit joint area)."""

    normal_stiffness: float = 10e9  # Pa/m
    shear_stiffness: float = 10e9  # Pa/m
    friction_deg: float = 20.0
    cohesion: float = 0.04e6  # Pa
    tensile_strength: float = 0.0  # Pa


#: Horizontal to vertical stress ratio of the scene. Our blocks are rigid disk
#: assemblies: at the elastic 0.43 a single keyblock at the crown falls out
#: between two surveys (0.02 m to 1.25 m in one blast), where the study's
#: deformable blocks sag. Horizontal stress clamps the roof into an arch, and at
#: 1.5 (shallow rock usually carries more horizontal stress than vertical) the
#: roof sags 0.33 -> 0.52 -> 0.90 -> 1.45 m over blasts 4-7 before it falls
#: (docs/SIMULATOR.md, "Roof clamping").
DEFAULT_K0 = 1.5


#: Most disks a scene may hold (about 40 times the default preset's 7,800).
MAX_DISKS = 300_000

#: How the hexagonal packing can lie (:attr:`Scene.lattice`).
LATTICES: tuple[str, ...] = ("rows", "columns")


@dataclass(frozen=True)
class Scene:
    """The 2-D tunnel scene with the study's defaults (plane strain, unit thickness).

    Parameters
    ----------
    width, height
        Model size in metres.
    opening_width, opening_height
        The arched opening: straight walls topped by a semicircular arch of
        radius ``opening_width / 2`` (the study gives no more shape than that).
    cover
        Depth of the crown below the ground surface.
    particle_radius
        Disk radius of the hexagonal packing; sets the resolution.
    shear_ratio
        ks/kn of the rock contacts (the lattice cannot match both wave speeds;
        see docs/SIMULATOR.md).
    k0
        Initial horizontal to vertical stress ratio (default :data:`DEFAULT_K0`);
        None for the elastic gravity state nu/(1-nu).
    strength_cv
        Coefficient of variation of the bond strengths (lognormal), drawn from
        the run's seed, so seeds give different but statistically equal rock.
    bond_radius
        Width of a bond over the disk diameter (Potyondy and Cundall's radius
        multiplier): it sets the bond's bending stiffness and strength; 0 gives
        bonds without a moment.
    rolling_friction
        Rolling-resistance coefficient mu_r of contacts: the moment that stops a
        disk rolling is ``mu_r R_eff F_n``. Rubble of angular blocks interlocks;
        round disks without it roll like sand.
    lattice
        How the hexagonal packing lies: ``"rows"``, rows of disks along x (bonds
        at 0, 60 and 120 degrees), or ``"columns"``, the same packing turned 90
        degrees (bonds at 30, 90 and 150). Elastically the same; not in strength:
        a compression along a line of bonds (the roof's horizontal stress, in
        rows) has no bond to break, where in columns it pulls the vertical bonds
        apart (docs/SIMULATOR.md, "The lattice turned").
    """

    width: float = 140.0
    height: float = 76.5
    opening_width: float = 20.59
    opening_height: float = 17.49
    cover: float = 16.0
    center_x: float | None = None
    particle_radius: float = 0.625
    thickness: float = 1.0
    rock: Material = Material()
    joint_sets: tuple[JointSet, ...] = (JointSet(50.0), JointSet(100.0))
    joints: JointProperties = JointProperties()
    shear_ratio: float = 0.25
    strength_cv: float = 0.1
    gravity: float = 9.81
    k0: float | None = DEFAULT_K0
    bond_radius: float = 0.0
    rolling_friction: float = 0.0
    lattice: str = "rows"

    def __post_init__(self) -> None:
        if self.lattice not in LATTICES:
            raise ValueError(f"lattice must be one of {', '.join(LATTICES)}, got {self.lattice!r}")
        if not self.particle_radius > 0:
            raise ValueError(f"particle_radius must be > 0, got {self.particle_radius!r}")
        # A hexagonal packing holds width * height / (2 sqrt(3) r^2) disks; past a few
        # million the arrays alone exhaust a workstation before the first step.
        disks = self.width * self.height / (2.0 * math.sqrt(3.0) * self.particle_radius**2)
        if disks > MAX_DISKS:
            raise ValueError(
                f"particle_radius {self.particle_radius:g} m would pack about {disks:.3g} disks "
                f"into the {self.width:g} m x {self.height:g} m section (at most {MAX_DISKS:,})"
            )

    @property
    def lateral_stress_ratio(self) -> float:
        """K0 = sigma_h / sigma_v of the initial (geostatic) stress.

        ``k0=None`` gives nu / (1 - nu) of the rock (0.43), what gravity on
        rollers gives an elastic rock with the study's moduli; the lattice's own
        Poisson ratio would give 0.30, below 1/3, which puts the horizontal bonds
        in tension and opens every joint of zero tensile strength.
        """
        if self.k0 is not None:
            return self.k0
        k, g = self.rock.bulk_modulus, self.rock.shear_modulus
        nu = (3 * k - 2 * g) / (2 * (3 * k + g))
        return nu / (1 - nu)

    @property
    def opening_center_x(self) -> float:
        return self.width / 2 if self.center_x is None else self.center_x

    @property
    def crown_y(self) -> float:
        return self.height - self.cover

    @property
    def floor_y(self) -> float:
        return self.crown_y - self.opening_height

    @property
    def springline_y(self) -> float:
        """Height of the arch centre (where the walls meet the arch)."""
        return self.crown_y - self.opening_width / 2

    @property
    def opening_center_y(self) -> float:
        return self.floor_y + self.opening_height / 2

    def in_opening(
        self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.bool_]:
        """Whether points lie inside the excavated opening."""
        cx, half = self.opening_center_x, self.opening_width / 2
        walls = (np.abs(x - cx) <= half) & (y >= self.floor_y) & (y <= self.springline_y)
        arch = (np.hypot(x - cx, y - self.springline_y) <= half) & (y > self.springline_y)
        return walls | arch

    def distance_to_opening(
        self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """Distance from points outside the opening to its outline (0 inside)."""
        cx, half = self.opening_center_x, self.opening_width / 2
        above = y > self.springline_y
        d_arch = np.maximum(np.hypot(x - cx, y - self.springline_y) - half, 0.0)
        dx = np.maximum(np.abs(x - cx) - half, 0.0)
        dy = np.maximum(self.floor_y - y, 0.0)
        d_box = np.hypot(dx, dy)
        return np.where(above, d_arch, d_box)

    # ------------------------------------------------------ contact stiffness

    def rock_normal_stiffness(self) -> float:
        """Normal stiffness kn (N/m) of a rock bond, from the rock's P-wave modulus.

        A regular triangular lattice of springs kn, ks per unit thickness t has
        P-wave modulus (sqrt(3)/4)(3 kn + ks)/t; setting it to K + 4G/3 makes
        the lattice carry P waves at the rock's speed (given the density
        correction of :meth:`disk_density`). Independent of the disk size.
        """
        m = self.rock.p_wave_modulus * self.thickness
        return 4.0 * m / (math.sqrt(3.0) * (3.0 + self.shear_ratio))

    def rock_shear_stiffness(self) -> float:
        return self.shear_ratio * self.rock_normal_stiffness()

    def bond_length(self) -> float:
        """Tributary length of one bond (m): the disk diameter."""
        return 2.0 * self.particle_radius

    def joint_normal_stiffness(self) -> float:
        """kn of a bond crossing a joint: the rock bond in series with the joint.

        The joint's 10 GPa/m acts over the bond's tributary area (diameter x t).
        """
        kj = self.joints.normal_stiffness * self.bond_length() * self.thickness
        return 1.0 / (1.0 / self.rock_normal_stiffness() + 1.0 / kj)

    def joint_shear_stiffness(self) -> float:
        kj = self.joints.shear_stiffness * self.bond_length() * self.thickness
        return 1.0 / (1.0 / self.rock_shear_stiffness() + 1.0 / kj)

    def disk_density(self) -> float:
        """Disk density: the rock's divided by the hexagonal packing fraction pi/(2 sqrt 3)."""
        return self.rock.density / (math.pi / (2.0 * math.sqrt(3.0)))

    def lattice_p_wave_speed(self) -> float:
        """P-wave speed the lattice should carry (equals the rock's by construction)."""
        kn, ks = self.rock_normal_stiffness(), self.rock_shear_stiffness()
        modulus = math.sqrt(3.0) / 4.0 * (3 * kn + ks) / self.thickness
        return math.sqrt(modulus / self.rock.density)

    def lattice_s_wave_speed(self) -> float:
        """S-wave speed of the lattice (not the rock's: a lattice has nu_2D <= 1/3)."""
        kn, ks = self.rock_normal_stiffness(), self.rock_shear_stiffness()
        modulus = math.sqrt(3.0) / 4.0 * (kn + ks) / self.thickness
        return math.sqrt(modulus / self.rock.density)

    def with_(self, **changes: object) -> Scene:
        """A copy with some fields changed."""
        return replace(self, **changes)  # type: ignore[arg-type]


#: Named resolutions of the study's scene.
PRESETS: dict[str, Scene] = {
    "default": Scene(particle_radius=0.625),
    "coarse": Scene(particle_radius=1.25),
}


def preset(name: str) -> Scene:
    """The scene of a named preset (``default`` or ``coarse``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
