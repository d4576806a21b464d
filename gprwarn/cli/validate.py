"""``gprwarn validate``: check survey files against the contract."""

from __future__ import annotations

import click


@click.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
def validate(files: tuple[str, ...]) -> None:
    """Check survey FILES against the survey contract.

    Prints OK or every violation for each file; exits 0 only when all are valid.
    """
    from gprwarn.survey import validate_survey

    failed = 0
    for path in files:
        violations = validate_survey(path)
        if violations:
            failed += 1
            for violation in violations:
                click.echo(f"INVALID {violation}")
        else:
            click.echo(f"OK {path}")
    if failed:
        raise SystemExit(1)
