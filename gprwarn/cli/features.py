"""``gprwarn features``: the fourteen barcode features of every epoch of a survey file."""

from __future__ import annotations

import json
import sys
from typing import Any

import click

from gprwarn.cli.options import json_option


@click.command()
@click.argument("file", type=click.Path(dir_okay=False))
@json_option("Print one JSON document instead of tables.")
@click.option(
    "--region-size",
    type=click.IntRange(min=1),
    default=None,
    help="Region size: the K blocks nearest the opening on the reference epoch "
    "(as for 'gprwarn ingest'). [default: 42]",
)
@click.option(
    "--region-k",
    type=click.IntRange(min=1),
    default=None,
    hidden=True,
    help="Deprecated name of --region-size, kept so that scripts using it still run.",
)
def features(file: str, as_json: bool, region_size: int | None, region_k: int | None) -> None:
    """Print the barcode features of every epoch in survey FILE.

    The region (the K blocks nearest the opening centre, or the centroid when
    the file gives no opening) and the length thresholds (from the block
    spacing) are fixed on the reference epoch (event 0, else the earliest) and
    kept for every epoch, so that epochs are comparable.
    """
    from gprwarn.exceptions import SurveyError
    from gprwarn.plainfile import jsonable
    from gprwarn.site.records import survey_features
    from gprwarn.survey import read_survey

    if region_size is not None and region_k is not None and region_size != region_k:
        raise click.UsageError("give --region-size only (--region-k is its old name)")
    size = region_size or region_k or 42
    try:
        survey = read_survey(file)
    except SurveyError as exc:
        click.echo(f"INVALID {exc}", err=True)
        raise SystemExit(1) from None
    result = survey_features(survey, region_size=size)
    result = {"file": file, **result}
    if as_json:
        click.echo(json.dumps(jsonable(result), indent=2, allow_nan=False))
    else:
        _print_tables(result)


def _print_tables(result: dict[str, Any]) -> None:
    from gprwarn.topology import FEATURE_NAMES

    region = result["region"]
    centre = ", ".join(f"{c:.2f}" for c in region["center"])
    ref = result["epochs"][region["reference_epoch"]]
    th = result["thresholds"]
    out = sys.stdout
    out.write(f"{result['file']}  site {result['site_id']}\n")
    if result["block_tracking"] == "none":
        out.write(
            f"region: untracked blocks, the {region['k']} nearest ({centre}) in every epoch\n"
        )
    else:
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
