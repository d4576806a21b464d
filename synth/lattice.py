"""The bonded-particle rock mass: hexagonal disk packing, bonds and joint blocks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from synth.scene import Scene


@dataclass
class Packing:
    """Disks of the rock mass before excavation, with their bonds and blocks.

    Attributes
    ----------
    x, y
        Disk centres (m), float64.
    radius
        Disk radii (m).
    block
        Joint-bounded block index of each disk (into ``block_ids``).
    block_ids
        Stable id of every block of the scene.
    bond_i, bond_j
        Disk indices of each bond, ``bond_i < bond_j``.
    bond_joint
        Whether the bond crosses a joint (takes the joint's properties).
    bond_strength
        Multiplier on the bond's tensile strength and cohesion (mean 1).
    """

    x: npt.NDArray[np.float64]
    y: npt.NDArray[np.float64]
    radius: npt.NDArray[np.float64]
    block: npt.NDArray[np.int64]
    block_ids: npt.NDArray[np.int64]
    bond_i: npt.NDArray[np.int64]
    bond_j: npt.NDArray[np.int64]
    bond_joint: npt.NDArray[np.bool_]
    bond_strength: npt.NDArray[np.float64]

    @property
    def n(self) -> int:
        return len(self.x)


def hexagonal_packing(
    width: float, height: float, radius: float, lattice: str = "rows"
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Centres of touching disks of ``radius`` in a hexagonal packing filling the box.

    ``lattice`` ``"rows"``: rows along x, bonds at 0, 60 and 120 degrees;
    ``"columns"``: the packing of the transposed box, transposed (bonds at 30, 90
    and 150 degrees).
    """
    if lattice == "columns":
        y, x = hexagonal_packing(height, width, radius)
        return x, y
    row_pitch = math.sqrt(3.0) * radius
    rows = math.floor((height - 2 * radius) / row_pitch) + 1
    xs, ys = [], []
    for k in range(rows):
        start = radius + (k % 2) * radius
        cols = math.floor((width - radius - start) / (2 * radius) + 1e-9) + 1
        xs.append(start + 2 * radius * np.arange(cols))
        ys.append(np.full(cols, radius + k * row_pitch))
    return np.concatenate(xs), np.concatenate(ys)


def joint_cells(scene: Scene, x: npt.NDArray, y: npt.NDArray) -> npt.NDArray[np.int64]:
    """Per point, the slab index in every joint set, shape (points, sets)."""
    if not scene.joint_sets:
        return np.zeros((len(x), 1), dtype=np.int64)
    return np.stack([s.cell(x, y) for s in scene.joint_sets], axis=1)


def build_packing(scene: Scene, rng: np.random.Generator) -> Packing:
    """The bonded packing of the whole scene (no opening yet).

    Bonds join every pair of touching disks; a bond whose disks lie in
    different joint blocks crosses a joint.
    """
    r = scene.particle_radius
    x, y = hexagonal_packing(scene.width, scene.height, r, scene.lattice)
    cells = joint_cells(scene, x, y)
    unique, block = np.unique(cells, axis=0, return_inverse=True)
    block = block.reshape(-1).astype(np.int64)
    pairs = cKDTree(np.column_stack([x, y])).query_pairs(2 * r * 1.01, output_type="ndarray")
    pairs = np.sort(pairs.astype(np.int64), axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    pairs = pairs[order]
    bond_joint = block[pairs[:, 0]] != block[pairs[:, 1]]
    cv = scene.strength_cv
    if cv > 0:
        s2 = math.log1p(cv * cv)
        strength = rng.lognormal(-s2 / 2, math.sqrt(s2), size=len(pairs))
    else:
        strength = np.ones(len(pairs))
    return Packing(
        x=x,
        y=y,
        radius=np.full(len(x), r),
        block=block,
        block_ids=np.arange(len(unique), dtype=np.int64),
        bond_i=pairs[:, 0].copy(),
        bond_j=pairs[:, 1].copy(),
        bond_joint=bond_joint,
        bond_strength=strength,
    )
