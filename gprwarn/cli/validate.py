"""``gprwarn validate``: check survey files against the contract."""

from __future__ import annotations

import click


@click.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "--region-size",
    type=click.IntRange(min=3),
    default=42,
    show_default=True,
    help="Blocks in the region of a new site, as 'gprwarn ingest --region-size' would take.",
)
def validate(files: tuple[str, ...], region_size: int) -> None:
    """Check survey FILES against the survey contract.

    Prints every breach of each file on its own line (INVALID), else OK; a
    file's reference epoch is checked as ingest checks it before founding a
    site (a loop of blocks around the opening, few enough undetected).
    WARNING lines (no position uncertainty, implausible scales, a later epoch
    that could not found its site) do not fail the file. Exits 0 only when
    every file is valid.
    """
    from gprwarn.core import WarningSettings
    from gprwarn.exceptions import SurveyError
    from gprwarn.site.records import is_reference_file, reference_problems
    from gprwarn.survey import read_survey, survey_warnings

    settings = WarningSettings(region_size=region_size)
    failed = 0
    for path in files:
        try:
            survey = read_survey(path)
        except SurveyError as exc:
            failed += 1
            for violation in exc.violations:
                click.echo(f"INVALID {violation}")
            continue
        warnings = survey_warnings(survey, path)
        # The reference check binds a file that would found its site (event 0, or
        # no events at all); a file of later epochs founds one only if no event 0
        # ever arrives, so there it is a warning.
        problems = reference_problems(survey, settings, path)
        if not is_reference_file(survey):
            warnings += problems
            problems = []
        for violation in problems:
            click.echo(f"INVALID {violation}")
        for violation in warnings:
            click.echo(f"WARNING {violation}")
        if problems:
            failed += 1
        else:
            click.echo(f"OK {path}")
    if failed:
        raise SystemExit(1)
