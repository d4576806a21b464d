"""Benchmark of the synth DEM: step rate against pymunk, sequence wall times, time vs error.

Run ``python benchmarks/bench_dem.py`` (add ``--quick`` to skip the default-preset
sequence and the 40,000-disk size). Prints one table. Step rates are the best of
``--repeat`` runs of each engine (the machine is shared; the best run is the least
disturbed one), the same number of steps at every size. pymunk is a benchmark-only
dependency (the ``bench`` extra); synth never imports it.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from synth.contacts import Bonds, ContactLaw
from synth.integrator import Model
from synth.lattice import hexagonal_packing
from synth.run import simulate
from synth.scene import preset
from synth.stages import PHYSICS, RunConfig, with_physics

RADIUS = 0.5
DENSITY = 2536.0
KN = 4.78e9


def settling_disks(n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """About n disks of radius 0.5 m on a hexagonal grid with 2 % gaps, in a square box."""
    side = math.sqrt(n * 2 * math.sqrt(3) * (1.02 * RADIUS) ** 2)
    x, y = hexagonal_packing(side, side, 1.02 * RADIUS)
    return x, y, side


def synth_rate(
    n: int, steps: int, sleep: bool, rolling_friction: float = 0.0
) -> tuple[float, int, float]:
    x, y, side = settling_disks(n)
    z = np.zeros(0, dtype=np.int64)
    f = np.zeros(0)
    law = ContactLaw(
        KN,
        0.25 * KN,
        0.5,
        KN,
        0.25 * KN,
        0.5,
        damping_ratio=0.1,
        rolling_friction=rolling_friction,
    )
    m = Model(x, y, RADIUS, DENSITY, Bonds(z, z, f, f, f, f, f, f), law, gravity=9.81)
    floor = m.py < 1.5 * RADIUS
    m.free_x[floor] = 0.0
    m.free_y[floor] = 0.0
    m.free_x[(m.px < 1.5 * RADIUS) | (m.px > side - 1.5 * RADIUS)] = 0.0
    m.run(10 * m.dt)  # warm-up: first neighbour list, first caches
    t0, p0 = time.perf_counter(), m.particle_steps
    m.run(steps * m.dt, sleep=sleep)
    wall = time.perf_counter() - t0
    done = steps * m.n  # particle-steps of the scene, whether or not each disk was computed
    return done / wall, m.n, (m.particle_steps - p0) / done


def pymunk_rate(n: int, steps: int) -> float:
    import pymunk

    x, y, side = settling_disks(n)
    space = pymunk.Space()
    space.gravity = (0.0, -9.81)
    static = space.static_body
    for a, b in (((0, 0), (side, 0)), ((0, 0), (0, 2 * side)), ((side, 0), (side, 2 * side))):
        seg = pymunk.Segment(static, a, b, 0.1)
        seg.friction = 0.5
        space.add(seg)
    mass = DENSITY * math.pi * RADIUS**2
    moment = pymunk.moment_for_circle(mass, 0, RADIUS)
    for xi, yi in zip(x, y, strict=True):
        body = pymunk.Body(mass, moment)
        body.position = (float(xi), float(yi))
        shape = pymunk.Circle(body, RADIUS)
        shape.friction = 0.5
        space.add(body, shape)
    dt = 1e-3
    for _ in range(10):
        space.step(dt)
    t0 = time.perf_counter()
    for _ in range(steps):
        space.step(dt)
    return len(x) * steps / (time.perf_counter() - t0)


def sequence_time(name: str, physics: str) -> tuple[float, float, str]:
    """Wall time of a 20-blast sequence, its final crown and its settle phases' endings."""
    scene, config = with_physics(physics, preset(name), RunConfig(blasts=20))
    epochs: list = []
    t0 = time.perf_counter()
    s = simulate(scene, config, noise=0.0, on_epoch=epochs.append)
    wall = time.perf_counter() - t0
    settled = sum(e.settled for e in epochs[1:])
    return wall, float(s.truth["truth_crown_displacement"][-1]), f"{settled}/{len(epochs) - 1}"


def time_vs_error(blasts: int) -> list[tuple[str, float, float, float]]:
    """Coarse preset at the default step and at larger steps, against a half-step reference."""
    base = preset("coarse")
    rows = []
    ref = None
    for safety in (0.25, 0.5, 0.75, 0.8):
        t0 = time.perf_counter()
        s = simulate(base, RunConfig(blasts=blasts, dt_safety=safety), noise=0.0)
        wall = time.perf_counter() - t0
        if ref is None:
            ref = (s, wall)
            rows.append((f"dt_safety {safety} (reference)", wall, 0.0, 0.0))
            continue
        rs = ref[0]
        crown_err = float(
            np.max(
                np.abs(s.truth["truth_crown_displacement"] - rs.truth["truth_crown_displacement"])
            )
        )
        cen_err = float(np.sqrt(np.mean(np.sum((s.positions - rs.positions) ** 2, axis=-1))))
        rows.append((f"dt_safety {safety}", wall, crown_err, cen_err))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument(
        "--repeat", type=int, default=3, help="step rates: best of this many runs, each engine"
    )
    args = parser.parse_args()
    sizes = (2500, 10_000) if args.quick else (2500, 10_000, 40_000)
    load = os.getloadavg()
    print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (2 cores)")
    print()
    print(f"{'measure':<46} {'synth':>12} {'pymunk':>12} {'ratio':>7}")
    print("-" * 80)
    for n in sizes:
        # The same number of steps at every size: pymunk's cost depends on the phase
        # (falling disks close their 2 % gaps after 64 ms, 64 of its 1 ms steps), so
        # fewer steps for larger scenes measured pymunk before any contact formed.
        steps = args.steps
        best = max(
            (synth_rate(n, steps, sleep=False) for _ in range(args.repeat)), key=lambda r: r[0]
        )
        full, n_real, _ = best
        lazy, _, frac = max(
            (synth_rate(n, steps, sleep=True) for _ in range(args.repeat)), key=lambda r: r[0]
        )
        ref = max(pymunk_rate(n, steps) for _ in range(args.repeat))
        print(
            f"{f'particle-steps/s, {n_real} disks, every disk':<46} {full:12.3g} {ref:12.3g} "
            f"{full / ref:7.2f}"
        )
        print(
            f"{f'particle-steps/s, {n_real} disks, sleeping on':<46} {lazy:12.3g} {ref:12.3g} "
            f"{lazy / ref:7.2f}   ({frac:.0%} of disks computed)"
        )
        # The parallel-bond physics' contacts resist rolling: the moment's terms run.
        rolling = max(
            synth_rate(n, steps, sleep=False, rolling_friction=0.1)[0] for _ in range(args.repeat)
        )
        print(
            f"{f'particle-steps/s, {n_real} disks, rolling resistance':<46} {rolling:12.3g} "
            f"{ref:12.3g} {rolling / ref:7.2f}"
        )
    print()
    names = ("coarse",) if args.quick else ("coarse", "default")
    targets = {"coarse": 20.0, "default": 180.0}
    for physics in sorted(PHYSICS, reverse=True):
        for name in names:
            wall, final, settled = sequence_time(name, physics)
            print(
                f"{f'{name} 20 blasts, {physics}, wall s (target)':<46} {wall:12.1f} "
                f"{targets[name]:12.0f} {wall / targets[name]:7.2f}   "
                f"(crown at blast 20: {final:.3f} m; settled on tolerance {settled})"
            )
    print()
    print(
        f"{'coarse, 3 blasts: run time against error':<46} {'wall s':>12} "
        f"{'crown err m':>12} {'centroid rms m':>15}"
    )
    for label, wall, crown_err, cen_err in time_vs_error(3):
        print(f"{label:<46} {wall:12.1f} {crown_err:12.4f} {cen_err:15.4f}")
    load = os.getloadavg()
    print()
    print(f"load average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
