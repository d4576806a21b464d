"""``gprwarn features``: the fourteen barcode features of every epoch of a survey file."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

import click


@click.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document instead of tables.")
@click.option(
    "--region-k",
    type=click.IntRange(min=1),
    default=42,
    show_default=True,
    help="Region size: the K blocks nearest the opening on the reference epoch.",
)
def features(file: str, as_json: bool, region_k: int) -> None:
    """Print the barcode features of every epoch in survey FILE.

    The region (the K blocks nearest the opening centre, or the centroid when
    the file gives no opening) and the length thresholds (from the block
    spacing) are fixed on the reference epoch (event 0, else the earliest) and
    kept for every epoch, so that epochs are comparable.
    """
    from gprwarn.survey import SurveyError, read_survey

    try:
        survey = read_survey(file)
    except SurveyError as exc:
        click.echo(f"INVALID {exc}", err=True)
        raise SystemExit(1) from None
    result = survey_features(survey, region_k=region_k)
    result = {"file": file, **result}
    if as_json:
        click.echo(json.dumps(_jsonable(result), indent=2, allow_nan=False))
    else:
        _print_tables(result)


def survey_features(survey: Any, *, region_k: int = 42) -> dict[str, Any]:
    """Region, thresholds and per-epoch features of a survey, as plain Python data.

    Parameters
    ----------
    survey : gprwarn.survey.Survey
    region_k : int
        Region size.

    Returns
    -------
    dict
        ``site_id``, ``region`` (reference epoch, centre, block ids),
        ``thresholds`` and ``epochs`` (time, event, blocks, missing, features).
    """
    import numpy as np

    from gprwarn.topology import barcodes, features, region_cloud, select_region

    reference = _reference_epoch(survey)
    ref_positions = survey.positions[reference]
    center = None
    if survey.opening is not None:
        center = survey.opening.center
        if survey.dims == 3:
            # The opening is given in plan (x, y); take the detected blocks' mean depth.
            center = np.append(center, np.nanmean(ref_positions[:, 2]))
    region = select_region(ref_positions, survey.block_ids, center=center, k=region_k)
    if center is None:
        detected = np.isfinite(ref_positions).all(axis=1)
        center = ref_positions[detected].mean(axis=0)

    ref_cloud, _ = region_cloud(ref_positions, survey.block_ids, region)
    ref_features = features(barcodes(ref_cloud))
    thresholds = {
        "spacing": ref_features["spacing"],
        "long_threshold": ref_features["long_threshold"],
        "filter_value": ref_features["filter_value"],
    }
    epochs = []
    for epoch in range(survey.n_epochs):
        cloud, missing = region_cloud(survey.positions[epoch], survey.block_ids, region)
        values = features(
            barcodes(cloud),
            long_threshold=thresholds["long_threshold"],
            filter_value=thresholds["filter_value"],
        )
        epochs.append(
            {
                "epoch": epoch,
                "time": str(np.datetime_as_string(survey.times[epoch], unit="s")),
                "event": None if survey.events is None else int(survey.events[epoch]),
                "blocks": len(cloud),
                "missing": missing,
                "features": values,
            }
        )
    return {
        "site_id": survey.site_id,
        "region": {
            "reference_epoch": reference,
            "k": region_k,
            "center": [float(c) for c in center],
            "block_ids": [int(b) for b in region],
        },
        "thresholds": thresholds,
        "epochs": epochs,
    }


def _reference_epoch(survey: Any) -> int:
    import numpy as np

    if survey.events is not None and np.any(survey.events == 0):
        candidates = np.nonzero(survey.events == 0)[0]
    else:
        candidates = np.arange(survey.n_epochs)
    return int(candidates[np.argmin(survey.times[candidates])])


def _jsonable(value: Any) -> Any:
    """NaN (a feature of no bar) becomes null: strict JSON has no NaN."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _print_tables(result: dict[str, Any]) -> None:
    from gprwarn.topology import FEATURE_NAMES

    region = result["region"]
    centre = ", ".join(f"{c:.2f}" for c in region["center"])
    ref = result["epochs"][region["reference_epoch"]]
    th = result["thresholds"]
    out = sys.stdout
    out.write(f"{result['file']}  site {result['site_id']}\n")
    out.write(
        f"region: {len(region['block_ids'])} blocks nearest ({centre}), "
        f"chosen on epoch {region['reference_epoch']} ({ref['time']})\n"
    )
    out.write(
        f"thresholds (m): spacing {th['spacing']:.4g}, long_threshold {th['long_threshold']:.4g}, "
        f"filter_value {th['filter_value']:.4g}\n"
    )
    width = max(len(name) for name in FEATURE_NAMES)
    for epoch in result["epochs"]:
        event = "-" if epoch["event"] is None else epoch["event"]
        out.write(
            f"\nepoch {epoch['epoch']}  {epoch['time']}  event {event}  "
            f"blocks {epoch['blocks']}  missing {epoch['missing']}\n"
        )
        for name in FEATURE_NAMES:
            value = epoch["features"][name]
            text = f"{value:.0f}" if name.endswith("_count") else f"{value:.6g}"
            out.write(f"  {name:<{width}}  {text:>12}\n")
