"""Synthetic survey sequences for the monitoring tests (ingest, report, CLI).

Blocks of about 5 m on a jittered grid around a round opening of about 20 m,
converging into it epoch by epoch, plus Gaussian measurement noise of
``position_sigma``: the study's scene in miniature, cheap and exactly known.
"""

from __future__ import annotations

import zlib

import numpy as np

from gprwarn.survey import Opening, Survey

START = np.datetime64("2026-01-01T00:00:00", "ns")
DAY = np.timedelta64(86_400_000_000_000, "ns")


def site_survey(
    *,
    site_id: str = "site-a",
    convergence: tuple[float, ...] | list[float] = (0.0, 0.0, 0.0),
    sigma: float = 0.02,
    seed: int = 0,
    first_epoch: int = 0,
    radius: float = 10.3,
    spacing: float = 5.0,
    extent: float = 30.0,
    missing: float = 0.0,
    offset: tuple[float, float] = (0.0, 0.0),
) -> Survey:
    """One survey file: epoch ``e`` has its rock moved ``convergence[e]`` m into the opening.

    Displacement decays as ``(radius / r) ** 2`` away from the wall (the elastic
    convergence of a circular opening), so the hole shrinks as the study's did.
    The block layout depends only on the site (not on ``seed``), so files of
    one site made with different seeds are consistent epochs of the same rock.
    """
    layout = np.random.default_rng(zlib.crc32(site_id.encode()))
    axis = np.arange(-extent, extent + spacing / 2, spacing)
    grid = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2)
    grid = grid + layout.uniform(-0.4, 0.4, size=grid.shape)
    r = np.linalg.norm(grid, axis=1)
    rest = grid[r > radius + 1.0]
    r = np.linalg.norm(rest, axis=1)
    unit = rest / r[:, None]
    rng = np.random.default_rng(seed)
    n = len(convergence)
    u = np.asarray(convergence, dtype=float)[:, None] * (radius / r[None, :]) ** 2
    positions = rest[None] - u[..., None] * unit[None]
    positions = positions + rng.normal(0.0, sigma, size=positions.shape) + np.asarray(offset)
    if missing:
        hide = rng.random(positions.shape[:2]) < missing
        positions[hide] = np.nan
    epochs = first_epoch + np.arange(n)
    return Survey(
        site_id=site_id,
        times=START + DAY * epochs,
        block_ids=np.arange(1000, 1000 + len(rest), dtype=np.int64),
        positions=positions,
        position_sigma=sigma,
        events=epochs.astype(np.int64),
        opening=Opening(offset[0], offset[1], 2 * radius, 2 * radius),
        truth={"truth_crown_displacement": np.asarray(convergence, dtype=float)},
    )


def epochs_of(survey: Survey, part: slice) -> Survey:
    """The epochs ``part`` of ``survey`` as a survey of their own (a file of its own)."""
    return Survey(
        site_id=survey.site_id,
        times=survey.times[part],
        block_ids=survey.block_ids,
        positions=survey.positions[part],
        position_sigma=survey.position_sigma,
        events=survey.events[part],
        opening=survey.opening,
        truth={k: v[part] for k, v in survey.truth.items()},
    )


def one_epoch(survey: Survey, i: int) -> Survey:
    """Epoch ``i`` of ``survey`` as a survey of its own (a one-epoch file, as GPR delivers)."""
    return epochs_of(survey, slice(i, i + 1))
