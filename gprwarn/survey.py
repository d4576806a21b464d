"""Survey files: the one netCDF format that ``synth`` writes and ``gprwarn`` reads.

The contract is ``docs/SURVEY_FORMAT.md``. A file holds one or more epochs of
one site; each epoch is the measured centroid of every tracked rock block.

One reader (:func:`read_survey`), one writer (:func:`write_survey`), one
validator (:func:`validate_survey`) that collects *every* breach of the
contract, each naming the file, the variable and the rule. The reader loads
eagerly and closes the file before returning, so a cron run never leaves an
HDF5 handle (and its lock) behind.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gprwarn import __version__
from gprwarn.exceptions import SurveyError

FORMAT_VERSION = 2

#: Global attributes giving the opening's geometry, in metres.
OPENING_ATTRS = ("tunnel_center_x", "tunnel_center_y", "tunnel_width", "tunnel_height")

_TIME_UNITS = (
    ("seconds", 1_000_000_000),
    ("milliseconds", 1_000_000),
    ("microseconds", 1_000),
    ("nanoseconds", 1),
)
_UNIX_EPOCH = "1970-01-01T00:00:00Z"

#: CF attributes of the ground-truth variables ``synth`` writes and training reads.
TRUTH_ATTRS: dict[str, dict[str, Any]] = {
    "truth_crown_displacement": {
        "long_name": "ground truth: displacement of the crown (simulated)",
        "units": "m",
    },
    "truth_max_displacement": {
        "long_name": "ground truth: largest displacement of any block (simulated)",
        "units": "m",
    },
    "truth_broken_fraction": {
        "long_name": "ground truth: fraction of bonds broken (simulated)",
        "units": "1",
    },
    "truth_state": {
        "long_name": "ground truth: damage state",
        "flag_values": np.array([0, 1, 2], dtype=np.int32),
        "flag_meanings": "stable damaged collapse_imminent",
    },
}

#: What a site id must not hold: monitoring-plugin output splits on ``|``
#: (performance data) and ``=`` (label=value), and is read line by line.
_FORBIDDEN_IN_SITE_ID = re.compile(r"[|=\x00-\x1f\x7f]")
_FORBIDDEN_SITE_ID_TEXT = "'|', '=', a line break or another control character"

#: Plausible scales of a tunnel surveyed in metres (docs/SURVEY_FORMAT.md): the
#: median distance from a block to its nearest neighbour, and the opening's
#: width and height. Millimetres or centimetres labelled "m" fall far above.
PLAUSIBLE_SPACING_M = (0.05, 50.0)
PLAUSIBLE_OPENING_M = (0.5, 200.0)

#: Values of the ``block_tracking`` global attribute: ``"tracked"`` (the default, when
#: the attribute is absent) keeps a block's id from epoch to epoch; under ``"none"`` a
#: block column is only a slot of its epoch (docs/SURVEY_FORMAT.md).
BLOCK_TRACKING = ("tracked", "none")


@dataclass(frozen=True)
class Violation:
    """One breach of the survey contract."""

    file: str
    variable: str
    rule: str

    def __str__(self) -> str:
        return f"{self.file}: {self.variable}: {self.rule}"


@dataclass(frozen=True)
class Opening:
    """The tunnel opening: centre and size, in metres."""

    center_x: float
    center_y: float
    width: float
    height: float

    @property
    def center(self) -> npt.NDArray[np.float64]:
        return np.array([self.center_x, self.center_y])


@dataclass(frozen=True, eq=False)
class Survey:
    """The epochs of one site, as read from (or to be written to) a survey file.

    Attributes
    ----------
    site_id
        The monitored site (tunnel section).
    times
        Epoch instants, ``datetime64[ns]`` (UTC), shape ``(epochs,)``.
    block_ids
        Stable integer identity of each block, shape ``(blocks,)``, unique.
    positions
        Measured centroids, shape ``(epochs, blocks, dims)`` with dims 2 or 3,
        float64, NaN where a block was not detected in that epoch.
    sigma
        Per-position standard uncertainty ``(epochs, blocks)`` in metres, or None.
    position_sigma
        File-wide standard uncertainty in metres, or None.
    events
        Blast/event index preceding each epoch (0 = reference state), or None.
    opening
        The opening's geometry, or None when the file does not give it.
    truth
        Ground-truth variables (``truth_*``) that only synthetic files carry,
        name -> array whose first axis is time.
    attrs
        Any other global attributes, passed through.
    block_tracking
        One of :data:`BLOCK_TRACKING`: ``"tracked"``, a column is one block in
        every epoch; ``"none"``, a column is only a slot of each epoch.
    """

    site_id: str
    times: npt.NDArray[np.datetime64]
    block_ids: npt.NDArray[np.int64]
    positions: npt.NDArray[np.float64]
    sigma: npt.NDArray[np.float64] | None = None
    position_sigma: float | None = None
    events: npt.NDArray[np.int64] | None = None
    opening: Opening | None = None
    truth: dict[str, npt.NDArray[Any]] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    block_tracking: str = "tracked"

    def __post_init__(self) -> None:
        if self.block_tracking not in BLOCK_TRACKING:
            raise ValueError(
                f"block_tracking must be one of {', '.join(BLOCK_TRACKING)}, "
                f"got {self.block_tracking!r}"
            )
        n_epochs, n_blocks = len(self.times), len(self.block_ids)
        if self.positions.ndim != 3 or self.positions.shape[:2] != (n_epochs, n_blocks):
            raise ValueError(
                f"positions must have shape (epochs={n_epochs}, blocks={n_blocks}, dims), "
                f"got {self.positions.shape}"
            )
        if self.positions.shape[2] not in (2, 3):
            raise ValueError(f"positions must have 2 or 3 dims, got {self.positions.shape[2]}")

    @property
    def tracked(self) -> bool:
        """Whether a block keeps its column from epoch to epoch."""
        return self.block_tracking == "tracked"

    @property
    def n_epochs(self) -> int:
        return len(self.times)

    @property
    def n_blocks(self) -> int:
        return len(self.block_ids)

    @property
    def dims(self) -> int:
        return int(self.positions.shape[2])

    def uncertainty(self, epoch: int) -> float | None:
        """The typical position uncertainty of an epoch in metres, or None if unknown."""
        if self.sigma is not None:
            values = self.sigma[epoch][np.isfinite(self.sigma[epoch])]
            if values.size:
                return float(np.median(values))
        return self.position_sigma

    def epoch_digest(self, epoch: int) -> str:
        """A content hash of one epoch: equal exactly when the measured epoch is equal.

        Covers the site, the instant, the block ids and positions (NaN
        patterns included) and the uncertainties, not the file it came from.
        """
        h = hashlib.sha256()
        h.update(self.site_id.encode())
        h.update(np.int64(self.times[epoch].astype("datetime64[ns]").astype(np.int64)).tobytes())
        h.update(np.ascontiguousarray(self.block_ids, dtype="<i8").tobytes())
        h.update(_canonical(self.positions[epoch]))
        if self.sigma is not None:
            h.update(_canonical(self.sigma[epoch]))
        if self.position_sigma is not None:
            h.update(np.float64(self.position_sigma).tobytes())
        if self.events is not None:
            h.update(np.int64(self.events[epoch]).tobytes())
        return h.hexdigest()


def _canonical(values: npt.NDArray[np.float64]) -> bytes:
    """Little-endian float64 bytes with one NaN bit pattern, so equal data hash equal."""
    out = np.ascontiguousarray(values, dtype="<f8").copy()
    out[np.isnan(out)] = np.nan
    return out.tobytes()


# ---------------------------------------------------------------- reading


def validate_survey(path: str | os.PathLike[str]) -> list[Violation]:
    """Every breach of the survey contract in a file; an empty list when it is valid."""
    try:
        read_survey(path)
    except SurveyError as exc:
        return exc.violations
    return []


def survey_warnings(survey: Survey, name: str) -> list[Violation]:
    """What is allowed in a survey file but will not give what a person expects.

    A file without any position uncertainty founds a site that is UNKNOWN for
    ever (there is no noise band to compare a drop with); positions or an
    opening far outside the sizes of a tunnel in metres are most likely in
    another unit labelled ``"m"``. ``gprwarn validate`` prints these as
    warnings and still exits 0: they are not breaches of the contract.

    Parameters
    ----------
    survey
        A file's content, as :func:`read_survey` returned it.
    name
        The file's name, for the messages.
    """
    out: list[Violation] = []
    sigma_known = survey.sigma is not None and bool(np.isfinite(survey.sigma).any())
    if survey.position_sigma is None and not sigma_known:
        out.append(
            Violation(
                name,
                "position_sigma",
                "no position uncertainty (position_sigma or sigma): its site's noise band "
                "cannot be estimated and every epoch will be UNKNOWN; give the file "
                "position_sigma, or ingest it with --position-sigma S",
            )
        )
    low, high = PLAUSIBLE_SPACING_M
    spacing = _median_spacing(survey)
    if spacing is not None and not low <= spacing <= high:
        out.append(
            Violation(
                name,
                "x/y",
                f"blocks are {spacing:.4g} m from their nearest neighbour (median), outside "
                f"{low:g}-{high:g} m, implausible for rock blocks around a tunnel: "
                "are the positions in metres?",
            )
        )
    if survey.opening is not None:
        low, high = PLAUSIBLE_OPENING_M
        for attr, size in (
            ("tunnel_width", survey.opening.width),
            ("tunnel_height", survey.opening.height),
        ):
            if not low <= size <= high:
                out.append(
                    Violation(
                        name,
                        attr,
                        f"{size:.4g} m is outside {low:g}-{high:g} m, implausible for a "
                        "tunnel's opening: is it in metres?",
                    )
                )
    return out


def _median_spacing(survey: Survey) -> float | None:
    """Median nearest-neighbour distance of the best-detected epoch's blocks, or None."""
    detected = np.asarray(np.isfinite(survey.positions).all(axis=2), dtype=bool)
    epoch = int(np.argmax(detected.sum(axis=1)))
    points = survey.positions[epoch][detected[epoch]]
    if len(points) < 2:
        return None
    # Centred first: a site-local frame may sit millions of metres from its origin.
    points = points - points.mean(axis=0)
    nearest = []
    for chunk in range(0, len(points), 512):  # bounded memory for large files
        block = points[chunk : chunk + 512]
        d = np.linalg.norm(block[:, None, :] - points[None, :, :], axis=2)
        d[np.arange(len(block)), np.arange(chunk, chunk + len(block))] = np.inf
        nearest.append(d.min(axis=1))
    return float(np.median(np.concatenate(nearest)))


def site_id_problem(site_id: object) -> str | None:
    """Why ``site_id`` cannot name a site, or None when it can."""
    if not isinstance(site_id, str) or not site_id.strip():
        return "global attribute must be a non-empty string"
    if _FORBIDDEN_IN_SITE_ID.search(site_id.strip()):
        return f"must not contain {_FORBIDDEN_SITE_ID_TEXT}, got {site_id!r}"
    return None


def read_survey(path: str | os.PathLike[str]) -> Survey:
    """Read and validate a survey file.

    Raises
    ------
    SurveyError
        Listing every breach of the contract; nothing is returned from a file
        that breaks it.
    """
    import xarray as xr  # heavy; only commands that read surveys pay for it

    name = str(path)
    try:
        # decode_times=False: time is decoded below, where a bad unit can be named.
        with xr.open_dataset(path, engine="netcdf4", decode_times=False) as opened:
            ds = opened.load()
    except FileNotFoundError:
        raise SurveyError([Violation(name, "(file)", "file does not exist")]) from None
    except Exception as exc:  # netCDF4/HDF5 raise OSError, ValueError, RuntimeError...
        rule = f"not a readable netCDF file (truncated or corrupt?): {exc}"
        if name.lower().endswith(".csv"):
            rule = "a CSV file, not a survey: convert block picks first (gprwarn convert)"
        raise SurveyError([Violation(name, "(file)", rule)]) from None
    return _survey_from_dataset(ds, name)


def _survey_from_dataset(ds: Any, name: str) -> Survey:
    problems: list[Violation] = []

    def breach(variable: str, rule: str) -> None:
        problems.append(Violation(name, variable, rule))

    site_id = ds.attrs.get("site_id")
    if site_id is None:
        breach("site_id", "global attribute is required")
    elif (problem := site_id_problem(site_id)) is not None:
        breach("site_id", problem)

    for dim in ("time", "block"):
        if dim not in ds.dims:
            breach(dim, "dimension is required")

    times = _read_times(ds, breach)
    block_ids = _read_block_ids(ds, breach)
    coords = [_read_coordinate(ds, axis, breach, required=axis != "z") for axis in "xyz"]

    # The positions can only be checked once their variables are sound, but the
    # attributes below are checked whatever else is broken: every breach of a
    # file is reported at once, not one run of the validator at a time.
    positions = np.empty((0, 0, 2))
    if not problems:
        present = [c for c in coords if c is not None]
        positions = np.stack(present, axis=-1)
        _check_positions(positions, times, breach)

    sigma = _read_sigma(ds, breach)
    # 0 would mean "exact": a zero-width noise band that any rounding leaves.
    position_sigma = _read_scalar_attr(ds, "position_sigma", breach, "positive")
    events = _read_events(ds, breach)
    opening_values = [
        _read_scalar_attr(ds, a, breach, "positive" if a in OPENING_ATTRS[2:] else "any")
        for a in OPENING_ATTRS
    ]
    present = [a in ds.attrs for a in OPENING_ATTRS]
    if any(present) and not all(present):
        breach("tunnel_*", f"give all of {', '.join(OPENING_ATTRS)} or none")

    block_tracking = ds.attrs.get("block_tracking", "tracked")
    if block_tracking not in BLOCK_TRACKING:
        breach(
            "block_tracking",
            f"global attribute must be one of {', '.join(repr(v) for v in BLOCK_TRACKING)} "
            f"(absent: 'tracked'), got {block_tracking!r}",
        )

    if problems:
        raise SurveyError(problems)

    opening = Opening(*opening_values) if opening_values[0] is not None else None  # type: ignore[arg-type]
    truth = {v: np.asarray(ds[v].values) for v in ds.data_vars if str(v).startswith("truth_")}
    known = {
        "site_id",
        "position_sigma",
        "Conventions",
        "featureType",
        "gprwarn_format_version",
        "block_tracking",
        *OPENING_ATTRS,
    }
    attrs = {k: v for k, v in ds.attrs.items() if k not in known}
    return Survey(
        site_id=str(site_id).strip(),
        times=times,
        block_ids=block_ids,
        positions=positions,
        sigma=sigma,
        position_sigma=position_sigma,
        events=events,
        opening=opening,
        truth=truth,
        attrs=attrs,
        block_tracking=str(block_tracking),
    )


#: Largest coordinate magnitude a survey may hold (m): every projected coordinate on Earth
#: is within about 2e7 m, and squares of larger numbers overflow in the movement channel.
MAX_COORDINATE_M = 1e9


def _check_positions(
    positions: npt.NDArray[np.float64], times: npt.NDArray[np.datetime64], breach: Any
) -> None:
    missing = np.isnan(positions)
    if np.any(missing.any(axis=-1) != missing.all(axis=-1)):
        epoch = int(np.nonzero((missing.any(axis=-1) != missing.all(axis=-1)).any(axis=1))[0][0])
        breach("x/y", f"a block must be NaN in every coordinate or none (epoch index {epoch})")
    empty = missing.all(axis=(1, 2))
    for index in np.nonzero(empty)[0]:
        breach("x", f"epoch index {index} ({times[index]}) has no detected block (all NaN)")
    if np.isinf(positions).any():
        breach("x/y", "positions must be finite or NaN, not infinite")
    # Finite ones only: an infinite position has its own breach just above.
    huge = np.isfinite(positions) & (np.abs(positions) > MAX_COORDINATE_M)
    if huge.any():
        epoch, block = (int(i) for i in np.argwhere(huge)[0][:2])
        breach(
            "x/y",
            f"positions must lie within {MAX_COORDINATE_M:.0e} m of the origin "
            f"(epoch index {epoch}, block index {block}: {positions[epoch, block].tolist()}); "
            "no projected coordinate on Earth is that large",
        )


def _read_times(ds: Any, breach: Any) -> npt.NDArray[np.datetime64]:
    import xarray as xr

    if "time" not in ds.variables:
        breach("time", "coordinate variable is required")
        return np.array([], dtype="datetime64[ns]")
    var = ds["time"]
    if var.dims != ("time",):
        breach("time", f"must have dims ('time',), has {var.dims}")
        return np.array([], dtype="datetime64[ns]")
    if var.size < 1:
        breach("time", "needs at least one epoch")
        return np.array([], dtype="datetime64[ns]")
    raw = np.asarray(var.values)
    if raw.dtype.kind not in "iuf":
        breach("time", f"must be numeric with CF time units, is {raw.dtype}")
        return np.array([], dtype="datetime64[ns]")
    if not np.all(np.isfinite(raw)):
        breach("time", "every epoch time must be finite")
        return np.array([], dtype="datetime64[ns]")
    units = var.attrs.get("units")
    if not isinstance(units, str) or " since " not in units:
        breach("time", f"units must be CF time units such as 'seconds since ...', got {units!r}")
        return np.array([], dtype="datetime64[ns]")
    try:
        decoded = xr.decode_cf(xr.Dataset({"time": var})).time.values
    except Exception:
        breach("time", f"units {units!r} are not CF time units this reader can decode")
        return np.array([], dtype="datetime64[ns]")
    if decoded.dtype.kind != "M":
        breach("time", f"units {units!r} do not decode to instants")
        return np.array([], dtype="datetime64[ns]")
    decoded = decoded.astype("datetime64[ns]")
    if np.isnat(decoded).any():
        breach("time", "every epoch time must be finite")
    elif len(np.unique(decoded)) != len(decoded):
        breach("time", "epoch times must be unique within a file")
    return decoded


def _read_block_ids(ds: Any, breach: Any) -> npt.NDArray[np.int64]:
    if "block_id" not in ds.variables:
        breach("block_id", "variable is required")
        return np.array([], dtype=np.int64)
    var = ds["block_id"]
    if var.dims != ("block",):
        breach("block_id", f"must have dims ('block',), has {var.dims}")
        return np.array([], dtype=np.int64)
    values = np.asarray(var.values)
    if values.dtype.kind not in "iu":
        breach("block_id", f"must be an integer variable, is {values.dtype}")
        return np.array([], dtype=np.int64)
    values = values.astype(np.int64)
    unique, counts = np.unique(values, return_counts=True)
    if (counts > 1).any():
        dupes = ", ".join(str(v) for v in unique[counts > 1][:5])
        breach("block_id", f"values must be unique; repeated: {dupes}")
    return values


def _read_coordinate(ds: Any, axis: str, breach: Any, required: bool) -> Any:
    if axis not in ds.variables:
        if required:
            breach(axis, "variable is required")
        return None
    var = ds[axis]
    values = _epoch_major(var, axis, breach)
    if values is None:
        return None
    if values.dtype.kind != "f":
        breach(axis, f"must be a float variable, is {var.dtype}")
        return None
    units = var.attrs.get("units")
    if units != "m":
        breach(axis, f"units must be 'm', got {units!r}")
        return None
    return np.asarray(values, dtype=np.float64)


def _epoch_major(var: Any, name: str, breach: Any) -> npt.NDArray[Any] | None:
    """A per-block, per-epoch variable as an (epochs, blocks) array, in either layout.

    Files written since format version 2 are block-major, ``(block, time)``,
    the CF orthogonal time-series layout; version 1 files are ``(time,
    block)``. Both read to the same array, so an old file's epochs keep their
    digests.
    """
    if var.dims == ("time", "block"):
        return np.asarray(var.values)
    if var.dims == ("block", "time"):
        return np.asarray(var.values).T
    breach(name, f"must have dims ('block', 'time') or ('time', 'block'), has {var.dims}")
    return None


def _read_sigma(ds: Any, breach: Any) -> npt.NDArray[np.float64] | None:
    if "sigma" not in ds.variables:
        return None
    var = ds["sigma"]
    raw = _epoch_major(var, "sigma", breach)
    if raw is None:
        return None
    if var.attrs.get("units") != "m":
        breach("sigma", f"units must be 'm', got {var.attrs.get('units')!r}")
        return None
    values = np.asarray(raw, dtype=np.float64)
    # 0 is refused as position_sigma is: a measured position is never exact.
    if (values[np.isfinite(values)] <= 0).any() or np.isinf(values).any():
        breach("sigma", "uncertainties must be finite and positive (NaN for unknown)")
        return None
    return values


def _read_scalar_attr(ds: Any, name: str, breach: Any, sign: str) -> float | None:
    """A numeric global attribute; ``sign`` is "any", "non-negative" or "positive"."""
    if name not in ds.attrs:
        return None
    value = np.asarray(ds.attrs[name])
    if value.size != 1 or value.dtype.kind not in "iuf":
        breach(name, "global attribute must be a single number (metres)")
        return None
    number = float(value.reshape(()))
    allowed = {
        "any": np.isfinite(number),
        "non-negative": np.isfinite(number) and number >= 0,
        "positive": np.isfinite(number) and number > 0,
    }[sign]
    if not allowed:
        rule = "finite" if sign == "any" else f"finite and {sign}"
        breach(name, f"global attribute must be {rule}, got {number}")
        return None
    return number


def _read_events(ds: Any, breach: Any) -> npt.NDArray[np.int64] | None:
    if "event" not in ds.variables:
        return None
    var = ds["event"]
    if var.dims != ("time",):
        breach("event", f"must have dims ('time',), has {var.dims}")
        return None
    values = np.asarray(var.values)
    if values.dtype.kind not in "iu":
        breach("event", f"must be an integer variable, is {values.dtype}")
        return None
    return values.astype(np.int64)


# ---------------------------------------------------------------- writing


def write_survey(survey: Survey, path: str | os.PathLike[str], *, classic: bool = False) -> Path:
    """Write a survey file atomically (a temporary file renamed into place).

    The layout is CF-1.8's orthogonal multidimensional time series
    (``featureType = "timeSeries"``): each block is an instance
    (``block_id`` its ``timeseries_id``) surveyed at every epoch, so every
    per-block variable is ``(block, time)``. Times are integers in the
    coarsest of seconds, milliseconds, microseconds or nanoseconds that
    represents every epoch exactly, so a write/read round trip returns the
    same instants: int32 counted from midnight (UTC) of the earliest epoch
    when they fit, else int64 since 1970 (``docs/SURVEY_FORMAT.md``).

    Parameters
    ----------
    classic
        Write netCDF-3 classic (no int64: block ids and times must fit in
        int32) instead of netCDF-4.
    """
    import xarray as xr

    path = Path(path)
    time_values, time_units = _encode_times(survey.times)
    if classic and time_values.dtype != np.int32:
        raise ValueError(
            "epoch times do not fit netCDF classic's int32 exactly; write netCDF-4 instead"
        )
    block_ids = _narrowest_int(survey.block_ids)
    if classic and block_ids.dtype != np.int32:
        raise ValueError("block ids do not fit in int32, which netCDF classic requires")

    dims = ("block", "time")
    data_vars: dict[str, Any] = {}
    for index, axis in enumerate("xyz"[: survey.dims]):
        data_vars[axis] = (
            dims,
            survey.positions[:, :, index].T,
            {"units": "m", "long_name": f"measured block centroid {axis} (site-local frame)"},
        )
    if survey.sigma is not None:
        sigma_attrs = {"units": "m", "long_name": "standard uncertainty of position"}
        data_vars["sigma"] = (dims, survey.sigma.T, sigma_attrs)
    for name, values in survey.truth.items():
        if not name.startswith("truth_"):
            raise ValueError(f"ground-truth variable {name!r} must start with 'truth_'")
        values = np.asarray(values)
        if values.dtype.kind in "iu":
            values = _narrowest_int(values.astype(np.int64))
        extra = tuple(f"{name}_dim{i}" for i in range(1, values.ndim))
        truth_attrs = dict(TRUTH_ATTRS.get(name, {"long_name": f"ground truth: {name[6:]}"}))
        if "flag_values" in truth_attrs:  # CF: of the variable's own type
            truth_attrs["flag_values"] = truth_attrs["flag_values"].astype(values.dtype)
        data_vars[name] = (("time", *extra), values, truth_attrs)
    coords = {
        "time": (
            ("time",),
            time_values,
            {
                "units": time_units,
                "calendar": "standard",
                "standard_name": "time",
                "long_name": "survey epoch",
                "axis": "T",
            },
        ),
        "block_id": (
            ("block",),
            block_ids,
            {"cf_role": "timeseries_id", "long_name": "rock block identity"},
        ),
    }
    written_by = f"written by gprwarn {__version__} (gprwarn.survey.write_survey)"
    earlier = survey.attrs.get("history")
    attrs: dict[str, Any] = {
        "title": f"GPR block survey of site {survey.site_id}",
        **survey.attrs,
        # Newest first, as NCO and CDO add their lines.
        "history": f"{written_by}\n{earlier}" if earlier else written_by,
        "Conventions": "CF-1.8",
        "featureType": "timeSeries",
        "gprwarn_format_version": FORMAT_VERSION,
        "site_id": survey.site_id,
    }
    if not survey.tracked:
        attrs["block_tracking"] = survey.block_tracking
    if survey.position_sigma is not None:
        attrs["position_sigma"] = float(survey.position_sigma)
    if survey.opening is not None:
        o = survey.opening
        attrs.update(zip(OPENING_ATTRS, (o.center_x, o.center_y, o.width, o.height), strict=True))
    if survey.events is not None:
        # An auxiliary coordinate: it labels the epochs, as block_id labels the blocks.
        coords["event"] = (
            ("time",),
            survey.events.astype(np.int32),
            {"long_name": "blast or event index preceding the epoch (0: reference state)"},
        )
    ds = xr.Dataset(data_vars, coords=coords, attrs=attrs)
    encoding: dict[str, dict[str, Any]] = {
        "time": {"dtype": time_values.dtype, "_FillValue": None},
        "block_id": {"_FillValue": None},
    }

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    # mkstemp creates 0600; a survey file should get the permissions any new file gets.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        ds.to_netcdf(
            tmp,
            engine="netcdf4",
            format="NETCDF3_CLASSIC" if classic else "NETCDF4",
            encoding=encoding,
        )
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _encode_times(times: npt.NDArray[np.datetime64]) -> tuple[npt.NDArray[np.integer], str]:
    """Epoch instants as exact integers and their CF units.

    CF-1.8 has no 64-bit integers, and xarray decodes floating-point times
    only to about 0.1 microseconds, so times are int32 counts of the coarsest
    exact unit from midnight (UTC) of the earliest epoch: any span of up to
    68 years in whole seconds. What int32 cannot hold (finer instants over a
    longer span) is written int64 since 1970, exact still but not CF-1.8.
    """
    ns = times.astype("datetime64[ns]").astype(np.int64)
    unit, factor = next((u, f) for u, f in _TIME_UNITS if np.all(ns % f == 0))
    if ns.size:
        midnight = np.datetime64(int(ns.min()), "ns").astype("datetime64[D]")
        start = int(midnight.astype("datetime64[ns]").astype(np.int64))
        # Python integers: a span of centuries in nanoseconds overflows int64.
        offsets = [(int(t) - start) // factor for t in ns]
        low, high = np.iinfo(np.int32).min, np.iinfo(np.int32).max
        if all(low <= v <= high for v in offsets):
            return np.array(offsets, dtype=np.int32), f"{unit} since {midnight}T00:00:00Z"
    return ns // factor, f"{unit} since {_UNIX_EPOCH}"


def _narrowest_int(values: npt.NDArray[np.int64]) -> npt.NDArray[np.integer]:
    """int32 when every value fits (CF-1.8 has no int64), else int64."""
    int32 = np.iinfo(np.int32)
    if values.size == 0 or (int32.min <= values.min() and values.max() <= int32.max):
        return values.astype(np.int32)
    return values.astype(np.int64)
