"""Boundary conditions: rollers for gravity, Lysmer-Kuhlemeyer dashpots for blasts.

Sides and bottom are rollers while the rock comes to gravity equilibrium. For
the blasts the rollers are replaced by their reaction forces (so the static
state is unchanged) plus dashpots: traction ``-rho Cp v_n`` and ``-rho Cs v_s``
times each boundary disk's tributary length. The dashpots use the wave speeds
the lattice actually carries (``Scene.lattice_*_wave_speed``), so they match
the simulated medium's impedance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from synth.integrator import Model


@dataclass
class Boundary:
    """Disks on each side of the box and their tributary lengths (m)."""

    left: npt.NDArray[np.int64]
    right: npt.NDArray[np.int64]
    bottom: npt.NDArray[np.int64]
    top: npt.NDArray[np.int64]
    side_length: float
    row_length: float


def find_boundary(
    px: npt.NDArray[np.float64],
    py: npt.NDArray[np.float64],
    radius: float,
    lattice: str = "rows",
) -> Boundary:
    """The outermost disk of every row (sides) and the bottom and top rows.

    For a ``"columns"`` packing (:attr:`synth.scene.Scene.lattice`): the first and
    last columns (sides) and the lowest and highest disk of every column.
    """
    if lattice == "columns":
        turned = find_boundary(py, px, radius)
        return Boundary(
            left=turned.bottom,
            right=turned.top,
            bottom=turned.left,
            top=turned.right,
            side_length=turned.row_length,
            row_length=turned.side_length,
        )
    rows = np.round((py - py.min()) / (math.sqrt(3.0) * radius)).astype(np.int64)
    order = np.lexsort((px, rows))
    r_sorted = rows[order]
    first = np.r_[True, r_sorted[1:] != r_sorted[:-1]]
    last = np.r_[r_sorted[1:] != r_sorted[:-1], True]
    return Boundary(
        left=order[first],
        right=order[last],
        bottom=np.flatnonzero(rows == rows.min()),
        top=np.flatnonzero(rows == rows.max()),
        side_length=math.sqrt(3.0) * radius,
        row_length=2.0 * radius,
    )


def apply_rollers(model: Model, b: Boundary) -> None:
    """Fix the horizontal motion of the sides and the vertical motion of the bottom.

    Clears any dashpots and reaction forces: the rollers carry the boundary.
    """
    model.free_x[:] = 1.0
    model.free_y[:] = 1.0
    model.free_x[b.left] = 0.0
    model.free_x[b.right] = 0.0
    model.free_y[b.bottom] = 0.0
    model.vx[b.left] = model.vx[b.right] = 0.0
    model.vy[b.bottom] = 0.0
    model.dash_x[:] = 0.0
    model.dash_y[:] = 0.0
    model.ext_fx[:] = 0.0
    model.ext_fy[:] = 0.0


def replace_rollers_by_dashpots(
    model: Model, b: Boundary, impedance_p: float, impedance_s: float
) -> None:
    """Swap the rollers for their reactions plus viscous (absorbing) dashpots.

    ``impedance_*`` are rho C in Pa s/m. The reaction of a roller is minus the
    unbalanced force on its constrained component in the current (settled)
    state, so the static state is unchanged and only the motion is absorbed.
    """
    apply_rollers(model, b)
    fx, fy, _ = model._forces(model.pairs.take(np.arange(len(model.pairs))))
    t = model.thickness
    for side in (b.left, b.right):
        model.ext_fx[side] -= fx[side]
        model.dash_x[side] += impedance_p * b.side_length * t
        model.dash_y[side] += impedance_s * b.side_length * t
    model.ext_fy[b.bottom] -= fy[b.bottom]
    model.dash_y[b.bottom] += impedance_p * b.row_length * t
    model.dash_x[b.bottom] += impedance_s * b.row_length * t
    model.free_x[:] = 1.0
    model.free_y[:] = 1.0


def remap(b: Boundary, keep: npt.NDArray[np.bool_]) -> Boundary:
    """The boundary after removing disks (indices shift; removed disks drop out)."""
    new_index = np.cumsum(keep) - 1

    def m(ids: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        return new_index[ids[keep[ids]]]

    return Boundary(m(b.left), m(b.right), m(b.bottom), m(b.top), b.side_length, b.row_length)
