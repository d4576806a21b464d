"""Exact sparse Rips barcodes against dense ripser and ripser's greedy subsampling.

Run: ``python benchmarks/bench_topology.py`` (about a minute; add
``--dense-max 4000`` for a dense ripser run at 4,000 blocks, about 3 minutes
more). Prints one table.

Clouds: a jittered 5 m lattice (uniform jitter of +-0.5 m) around a round
opening 20 m across, the ``n`` blocks nearest the opening. Each (method, n)
runs in its own fresh process; ``peak MB`` is the peak resident set during the
computation (the kernel's high-water mark, reset just before it) minus the
resident set just before it. Time is the best of ``--repeat`` runs (one run for
dense ripser above 1,000 blocks and for 50,000 blocks).

Errors are against gprwarn's exact diagrams: the bottleneck distance on finite
bars (persim; where persim's dense matching would be too big, an upper bound
from matching bars in order of length, marked ``<=``), and the difference in
the number of infinite bars (H0/H1). Dense ripser beyond ``--dense-max`` is not
run: its time and memory are extrapolated from a power law fitted to the
measured dense runs of at least 1,000 blocks, and marked ``~ (extrap.)``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES = (42, 200, 1_000, 4_000, 10_000, 50_000)
METHODS = ("dense ripser", "gprwarn exact", "ripser n_perm=n/10")
#: persim's bottleneck builds dense matchings; above this many bars use the bound
PERSIM_MAX_BARS = 5_000


def lattice(n: int, spacing: float = 5.0, opening: float = 20.0, seed: int = 0) -> np.ndarray:
    """The ``n`` blocks nearest a round opening in a jittered square lattice."""
    rng = np.random.default_rng(seed)
    radius = opening / 2
    side = int(np.ceil(np.sqrt(n + np.pi * (radius / spacing) ** 2))) + 2
    axis = (np.arange(side) - side / 2) * spacing
    gx, gy = np.meshgrid(axis, axis)
    grid = np.c_[gx.ravel(), gy.ravel()]
    grid = grid[np.hypot(grid[:, 0], grid[:, 1]) > radius]
    grid = grid[np.argsort(np.hypot(grid[:, 0], grid[:, 1]), kind="stable")][:n]
    return grid + rng.uniform(-0.5, 0.5, grid.shape)


def _status_mb(field: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {field} in /proc/self/status")


def _reset_peak() -> None:
    """Reset the kernel's peak-RSS mark (Linux >= 4.0), so imports do not count."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def worker(method: str, n: int, repeat: int, out: str) -> None:
    """Time one method on one cloud in this (fresh) process; save its diagrams."""
    from ripser import ripser

    from gprwarn.topology import barcodes, features

    points = lattice(n)

    def exact_and_features() -> list[np.ndarray]:
        dgms = barcodes(points)
        features(dgms)
        return dgms

    computations = {
        "gprwarn exact": lambda: barcodes(points),
        "gprwarn exact + features": exact_and_features,
        "dense ripser": lambda: ripser(points, maxdim=1)["dgms"],
        "ripser n_perm=n/10": lambda: ripser(points, maxdim=1, n_perm=max(n // 10, 10))["dgms"],
    }
    compute = computations[method]
    if method.startswith("gprwarn"):
        barcodes(lattice(50))  # warm the lazy imports
    _reset_peak()
    base = _status_mb("VmRSS")
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        dgms = compute()
        best = min(best, time.perf_counter() - start)
    peak = _status_mb("VmHWM")
    np.savez(out, h0=np.asarray(dgms[0]), h1=np.asarray(dgms[1]))
    print(json.dumps({"time": best, "peak_mb": max(peak - base, 0.0)}))


def run_case(method: str, n: int, repeat: int, tmp: Path) -> dict:
    out = tmp / f"{method.replace(' ', '_').replace('/', '_')}_{n}.npz"
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", method, str(n), str(repeat), str(out)],
        check=True,
        capture_output=True,
        text=True,
    )
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    with np.load(out) as data:
        result["dgms"] = [data["h0"], data["h1"]]
    return result


def bottleneck_finite(a: np.ndarray, b: np.ndarray) -> str:
    a = a[np.isfinite(a[:, 1])]
    b = b[np.isfinite(b[:, 1])]
    if len(a) + len(b) <= PERSIM_MAX_BARS:
        from persim import bottleneck

        return f"{bottleneck(a, b):.2e}"
    # Any matching bounds the bottleneck distance from above: pair bars by rank of
    # length, the surplus to the diagonal (cost: half its length).
    la, lb = a[np.argsort(a[:, 0] - a[:, 1])], b[np.argsort(b[:, 0] - b[:, 1])]
    k = min(len(la), len(lb))
    paired = np.abs(la[:k] - lb[:k]).max(initial=0.0)
    rest = np.r_[la[k:, 1] - la[k:, 0], lb[k:, 1] - lb[k:, 0]]
    return f"<={max(paired, rest.max(initial=0.0) / 2):.2e}"


def inf_mismatch(a: list[np.ndarray], b: list[np.ndarray]) -> str:
    return "/".join(
        str(int(np.isinf(x[:, 1]).sum()) - int(np.isinf(y[:, 1]).sum()))
        for x, y in zip(a, b, strict=True)
    )


def power_law(ns: list[int], values: list[float], n: int) -> float:
    slope, intercept = np.polyfit(np.log(ns), np.log(values), 1)
    return float(np.exp(intercept) * n**slope)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--dense-max", type=int, default=2_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    load = os.getloadavg()
    print(f"# load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {os.cpu_count()} cores")
    header = (
        f"{'n':>7} {'method':<26} {'time s':>10} {'peak MB':>9} {'vs dense':>12} "
        f"{'H0 bottleneck':>14} {'H1 bottleneck':>14} {'inf H0/H1':>9}"
    )
    print(header)
    print("-" * len(header))
    dense_ns: list[int] = []
    dense_time: list[float] = []
    dense_mem: list[float] = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for n in args.sizes:
            repeat = 1 if n >= 50_000 else args.repeat
            exact = run_case("gprwarn exact", n, repeat, tmp)
            rows = []
            if n <= args.dense_max:
                dense = run_case("dense ripser", n, repeat if n <= 1_000 else 1, tmp)
                if n >= 1_000:
                    dense_ns.append(n)
                    dense_time.append(dense["time"])
                    dense_mem.append(dense["peak_mb"])
                rows.append(("dense ripser", dense, f"{dense['time']:.3g}", dense["peak_mb"]))
                dense_seconds, mark = dense["time"], ""
            elif len(dense_ns) >= 2:
                dense_seconds = power_law(dense_ns, dense_time, n)
                rows.append(
                    (
                        "dense ripser (extrap.)",
                        None,
                        f"~{dense_seconds:.3g}",
                        power_law(dense_ns, dense_mem, n),
                    )
                )
                mark = "~"
            else:
                dense_seconds, mark = float("nan"), ""
            rows.append(("gprwarn exact", exact, f"{exact['time']:.3g}", exact["peak_mb"]))
            if n == 42:
                both = run_case("gprwarn exact + features", n, max(repeat, 20), tmp)
                rows.append(("gprwarn exact + features", both, f"{both['time']:.3g}", None))
            approx = run_case("ripser n_perm=n/10", n, repeat, tmp)
            rows.append(("ripser n_perm=n/10", approx, f"{approx['time']:.3g}", approx["peak_mb"]))
            for name, result, seconds, peak in rows:
                ratio = ""
                if name == "gprwarn exact" and np.isfinite(dense_seconds):
                    speedup = dense_seconds / exact["time"]
                    ratio = f"{mark}{speedup:.2f}x" if speedup < 10 else f"{mark}{speedup:.0f}x"
                if result is None or name.startswith("gprwarn"):
                    errors = ("reference", "reference", "0/0") if result is not None else ("",) * 3
                else:
                    errors = (
                        bottleneck_finite(exact["dgms"][0], result["dgms"][0]),
                        bottleneck_finite(exact["dgms"][1], result["dgms"][1]),
                        inf_mismatch(result["dgms"], exact["dgms"]),
                    )
                if name == "gprwarn exact + features":
                    errors = ("", "", "")
                peak_text = "" if peak is None else f"{peak:.0f}"
                print(
                    f"{n:>7} {name:<26} {seconds:>10} {peak_text:>9} {ratio:>12} "
                    f"{errors[0]:>14} {errors[1]:>14} {errors[2]:>9}",
                    flush=True,
                )
    load = os.getloadavg()
    print(f"# load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print("# vs dense: dense ripser time / gprwarn exact time on the same cloud")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        worker(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
    else:
        main()
