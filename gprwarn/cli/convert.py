"""``gprwarn convert``: block picks in CSV to a survey file."""

from __future__ import annotations

import click

from gprwarn.picks import FIELDS, LENGTH_UNITS


def _column(ctx: click.Context, param: click.Parameter, values: tuple[str, ...]) -> dict[str, str]:
    """``FIELD=NAME`` pairs as a mapping, FIELD one of the picks fields."""
    out: dict[str, str] = {}
    for value in values:
        field, sep, name = value.partition("=")
        if not sep or field not in FIELDS or not name.strip():
            raise click.BadParameter(
                f"{value!r} is not FIELD=NAME with FIELD one of {', '.join(FIELDS)}"
            )
        out[field] = name.strip()
    return out


@click.command()
@click.argument("picks", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False),
    help="The survey file to write (netCDF-4), replaced whole or not at all.",
)
@click.option("--site-id", required=True, help="The site (tunnel section) the picks belong to.")
@click.option(
    "--units",
    type=click.Choice(sorted(LENGTH_UNITS)),
    default="m",
    show_default=True,
    help="Length unit of the coordinates, sigma, --position-sigma, --tunnel-center and "
    "--tunnel-size; converted to metres.",
)
@click.option(
    "--time-units",
    metavar="'UNIT since INSTANT'",
    default=None,
    help="Times are numbers of UNIT (seconds, minutes, hours, days...) since INSTANT "
    "(ISO 8601 with its UTC offset), e.g. 'days since 2026-01-01T00:00:00Z'. "
    "Default: times are ISO 8601 instants with their UTC offset.",
)
@click.option(
    "--column",
    "columns",
    multiple=True,
    metavar="FIELD=NAME",
    callback=_column,
    help=f"Read FIELD ({', '.join(FIELDS)}) from column NAME; repeat for several. "
    "By default each field's column is named as the field.",
)
@click.option(
    "--position-sigma",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Standard uncertainty of every position (in --units), stored as the file's "
    "position_sigma; a row's own sigma takes precedence.",
)
@click.option(
    "--tunnel-center",
    type=(float, float),
    default=None,
    metavar="X Y",
    help="The opening's centre (in --units, the picks' frame); with --tunnel-size.",
)
@click.option(
    "--tunnel-size",
    type=(click.FloatRange(min=0, min_open=True), click.FloatRange(min=0, min_open=True)),
    default=None,
    metavar="W H",
    help="The opening's width and height (in --units); with --tunnel-center.",
)
@click.option(
    "--untracked",
    is_flag=True,
    help="The picks give no block identities (each survey picked afresh): no block_id "
    "column is needed (one there is not read), each epoch's rows are its blocks, and "
    'the survey says block_tracking = "none".',
)
def convert(
    picks: tuple[str, ...],
    output: str,
    site_id: str,
    units: str,
    time_units: str | None,
    columns: dict[str, str],
    position_sigma: float | None,
    tunnel_center: tuple[float, float] | None,
    tunnel_size: tuple[float, float] | None,
    untracked: bool,
) -> None:
    """Convert block picks in CSV files (PICKS...) to one survey file.

    Each row is one block detected in one epoch: columns time, block_id, x,
    y, and optionally z, sigma and event (docs/SURVEY_FORMAT.md, "Block picks
    in CSV"). A block without a row in an epoch is undetected there (NaN).
    With --untracked the picks carry no block identities and need no
    block_id.
    Every bad cell is printed as FILE:LINE: COLUMN: RULE and nothing is
    written. The survey is then ingested as any other: gprwarn ingest SURVEY.
    """
    from gprwarn.cli.errors import one_line_errors
    from gprwarn.exceptions import PicksError
    from gprwarn.picks import read_picks, to_metres
    from gprwarn.survey import Opening, survey_warnings, write_survey

    if (tunnel_center is None) != (tunnel_size is None):
        raise click.UsageError("give --tunnel-center and --tunnel-size together, or neither")
    opening = None
    if tunnel_center is not None and tunnel_size is not None:
        opening = Opening(*(to_metres(v, units) for v in (*tunnel_center, *tunnel_size)))
    if time_units is not None:
        from gprwarn.picks import TimeUnits

        try:
            TimeUnits.parse(time_units)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--time-units") from None
    with one_line_errors("convert"):
        try:
            survey = read_picks(
                picks,
                site_id=site_id,
                units=units,
                time_units=time_units,
                columns=columns,
                position_sigma=None
                if position_sigma is None
                else to_metres(position_sigma, units),
                opening=opening,
                untracked=untracked,
            )
        except PicksError as exc:
            for problem in exc.problems:
                click.echo(f"gprwarn convert: {problem}", err=True)
            click.echo(f"gprwarn convert: nothing written to {output}", err=True)
            raise SystemExit(1) from None
        write_survey(survey, output)
    for warning in survey_warnings(survey, output):
        click.echo(f"WARNING {warning}", err=True)
    click.echo(
        f"wrote {output}: site {survey.site_id}, {survey.n_epochs} epochs, "
        f"{survey.n_blocks} blocks"
    )
