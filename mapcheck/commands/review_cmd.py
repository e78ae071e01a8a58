"""``mapcheck review``: record a reviewer's decisions on a report's findings in its review.json, without a browser."""

from __future__ import annotations

import click


@click.command("review")
@click.argument("report_dir", type=click.Path(file_okay=False))
@click.option("--accept", multiple=True, metavar="ID", help="A finding to accept (repeat it; ids as in report.html).")
@click.option("--reject", multiple=True, metavar="ID", help="A finding to reject (repeat it).")
@click.option("--note", default="", help="A note kept with each of these decisions.")
@click.option("--reviewer", default="", help="Who decided.")
def review_cmd(report_dir: str, accept: tuple[str, ...], reject: tuple[str, ...], note: str, reviewer: str) -> None:
    """Accept or reject findings of REPORT_DIR (line:<id>, new:<x>,<y>, or a bare stop-line id): REPORT_DIR/review.json.

    Decisions already in the file are kept unless the same id is decided again. The next night's validate and
    --write-fixed-map read the file (docs/reports.md).
    """
    from mapcheck.report.review import write_review

    path, doc = write_review(report_dir, accept, reject, note, reviewer)
    verbs = [d["decision"] for d in doc["decisions"].values()]
    click.echo(f"{path}: {verbs.count('accept')} accepted, {verbs.count('reject')} rejected")


COMMANDS: list[click.Command] = [review_cmd]
