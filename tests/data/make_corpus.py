"""Regenerate the tiny survey files in tests/data/good and tests/data/broken.

Run from anywhere: ``python tests/data/make_corpus.py``. The files are
committed; this script is how they were made, so a reader can see exactly what
each broken file breaks.

Good files are written with gprwarn's own writer. ``tests/data/v1`` holds
the same good files as the format-version-1 writer made them (``x(time,
block)``, int64 times since 1970); they are not regenerated: they are the old
files that must still read to the same epochs. Broken files are written
with netCDF4 directly, so that each breaks exactly one rule of the contract
(see ``BROKEN`` below and ``tests/test_survey.py``, which names the rule each
must be rejected for).
"""

from __future__ import annotations

from pathlib import Path

import netCDF4
import numpy as np

from gprwarn.survey import Opening, Survey, write_survey

HERE = Path(__file__).resolve().parent
START = np.datetime64("2026-01-01T00:00:00", "ns")
DAY = np.timedelta64(86_400_000_000_000, "ns")


def ring_survey(
    n_blocks: int = 42,
    n_epochs: int = 3,
    radius: float = 14.0,
    closing: float = 0.2,
    sigma: float = 0.02,
    seed: int = 0,
    site_id: str = "ring-test",
) -> Survey:
    """Blocks on a ring around an opening that closes by ``closing`` metres an epoch."""
    rng = np.random.default_rng(seed)
    angles = np.linspace(0.0, 2 * np.pi, n_blocks, endpoint=False)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    radii = radius - closing * np.arange(n_epochs)[:, None, None]
    positions = radii * unit[None] + rng.normal(0.0, sigma, size=(n_epochs, n_blocks, 2))
    return Survey(
        site_id=site_id,
        times=START + DAY * np.arange(n_epochs),
        block_ids=np.arange(100, 100 + n_blocks, dtype=np.int64),
        positions=positions,
        position_sigma=sigma,
        events=np.arange(n_epochs, dtype=np.int64),
        opening=Opening(0.0, 0.0, 20.59, 17.49),
        truth={"truth_crown_displacement": closing * np.arange(n_epochs, dtype=float)},
    )


def _raw(
    path: Path,
    *,
    site_id: object = "broken-test",
    time: object = (0.0, 86400.0),
    time_units: str = "seconds since 2026-01-01T00:00:00Z",
    block_id: object = (1, 2, 3, 4),
    block_id_type: str = "i8",
    x: object = None,
    y: object = None,
    x_units: str = "m",
    x_dims: tuple[str, ...] = ("time", "block"),
    omit: tuple[str, ...] = (),
    attrs: dict[str, object] | None = None,
) -> None:
    """Write a two-epoch, four-block file by hand, with one thing changed."""
    times = np.asarray(time, dtype="f8")
    ids = np.asarray(block_id)
    shape = (len(times), len(ids))
    base = np.array([[0.0, 5.0, 0.0, 5.0]] * shape[0])[:, : shape[1]]
    xs = base if x is None else np.asarray(x, dtype="f8")
    ys = base.T[::-1].T + 1.0 if y is None else np.asarray(y, dtype="f8")
    with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
        if "site_id" not in omit:
            nc.site_id = site_id
        for key, value in (attrs or {}).items():
            setattr(nc, key, value)
        nc.createDimension("time", len(times))
        nc.createDimension("block", len(ids))
        if "time" not in omit:
            t = nc.createVariable("time", "f8", ("time",))
            t.units = time_units
            t[:] = times
        if "block_id" not in omit:
            b = nc.createVariable("block_id", block_id_type, ("block",))
            b[:] = ids
        for name, values in (("x", xs), ("y", ys)):
            if name in omit:
                continue
            dims = x_dims if name == "x" else ("time", "block")
            v = nc.createVariable(name, "f8", dims)
            v.units = x_units if name == "x" else "m"
            v[:] = {("time", "block"): values, ("block", "time"): values.T}.get(dims, values[0])


def _truncated(path: Path) -> None:
    whole = HERE / "good" / "ring.nc"
    data = whole.read_bytes()
    path.write_bytes(data[: len(data) // 2])


#: broken file name -> how it is made. The rule each breaks is asserted in tests/test_survey.py.
BROKEN = {
    "missing_site_id.nc": lambda p: _raw(p, omit=("site_id",)),
    "empty_site_id.nc": lambda p: _raw(p, site_id="  "),
    "missing_time.nc": lambda p: _raw(p, omit=("time",)),
    "missing_block_id.nc": lambda p: _raw(p, omit=("block_id",)),
    "missing_x.nc": lambda p: _raw(p, omit=("x",)),
    "missing_y.nc": lambda p: _raw(p, omit=("y",)),
    "wrong_dims_x.nc": lambda p: _raw(p, x_dims=("block",)),
    "wrong_units_x.nc": lambda p: _raw(p, x_units="ft"),
    "duplicate_block_id.nc": lambda p: _raw(p, block_id=(1, 2, 2, 4)),
    "float_block_id.nc": lambda p: _raw(p, block_id=(1.0, 2.0, 3.0, 4.0), block_id_type="f8"),
    "nonfinite_time.nc": lambda p: _raw(p, time=(0.0, np.nan)),
    "duplicate_time.nc": lambda p: _raw(p, time=(3600.0, 3600.0)),
    "unknown_time_units.nc": lambda p: _raw(p, time_units="furlongs since 2026-01-01"),
    "time_units_not_time.nc": lambda p: _raw(p, time_units="m"),
    "all_nan_epoch.nc": lambda p: _raw(
        p, x=[[0, 5, 0, 5], [np.nan] * 4], y=[[0, 0, 5, 5], [np.nan] * 4]
    ),
    "half_nan_block.nc": lambda p: _raw(p, x=[[0, 5, 0, 5], [0, np.nan, 0, 5]]),
    "negative_position_sigma.nc": lambda p: _raw(p, attrs={"position_sigma": -0.02}),
    "partial_opening.nc": lambda p: _raw(p, attrs={"tunnel_center_x": 0.0}),
    "not_netcdf.nc": lambda p: p.write_text("block_id,x,y\n1,0.0,0.0\n"),
    "truncated.nc": _truncated,
}


def main() -> None:
    good, broken = HERE / "good", HERE / "broken"
    good.mkdir(exist_ok=True)
    broken.mkdir(exist_ok=True)
    write_survey(ring_survey(), good / "ring.nc")
    write_survey(
        ring_survey(n_epochs=2, site_id="ring-classic"), good / "classic.nc", classic=True
    )
    flat = ring_survey(n_blocks=8, n_epochs=2, site_id="ring-3d")
    with_z = np.concatenate([flat.positions, np.zeros((2, 8, 1))], axis=-1)
    write_survey(
        Survey(flat.site_id, flat.times, flat.block_ids, with_z, position_sigma=0.02),
        good / "three_d.nc",
    )
    for name, make in BROKEN.items():
        make(broken / name)


if __name__ == "__main__":
    main()
