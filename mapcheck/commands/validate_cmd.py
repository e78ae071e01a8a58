"""``mapcheck validate``: the nightly job."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from mapcheck.config import Config
from mapcheck.errors import InputError
from mapcheck.validate.inputs import expand_logs

COUNTED = ("moved", "missing", "new")


def findings_table(findings: list, limit: int = 60) -> str:  # type: ignore[type-arg]
    """A plain-text table of the non-confirmed findings (then a count of confirmed ones)."""
    rows = [f for f in findings if f.finding != "confirmed"]
    lines = [
        f"{'finding':<11} {'stop line':>10} {'intersection':<16} {'offset m':>8} {'angle':>6} "
        f"{'obs':>4} {'det':>4} {'conf':>5}"
    ]
    for f in rows[:limit]:
        sid = "" if f.stop_line_id is None else str(f.stop_line_id)
        lines.append(
            f"{f.finding:<11} {sid:>10} {f.intersection_id:<16} {f.offset_m:>8.2f} {f.angle_deg:>+6.1f} "
            f"{f.observations:>4} {f.detections:>4} {f.confidence:>5.2f}"
        )
    if len(rows) > limit:
        lines.append(f"... {len(rows) - limit} more in the report")
    lines.append(f"confirmed: {sum(f.finding == 'confirmed' for f in findings)} stop lines")
    return "\n".join(lines)


def make_progress(quiet: bool):  # type: ignore[no-untyped-def]
    """A per-log progress callback: a tqdm bar on a terminal, nothing otherwise."""
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    bars: dict[str, tqdm] = {}  # type: ignore[type-arg]

    def cb(name: str, frac: float) -> None:
        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = tqdm(total=100, desc=name[:30], unit="%", leave=True, file=sys.stderr)
        bar.n = int(round(frac * 100))
        bar.refresh()
        if frac >= 1.0:
            bar.close()

    return cb


@click.command("validate")
@click.argument("logs", nargs=-1, required=True, metavar="LOG...")
@click.option("--map", "map_path", required=True, type=click.Path(), help="The HD map to validate (.osm/.geojson).")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Report folder (default reports/<UTC date>/).",
)
@click.option("--model", "model_path", type=click.Path(), default=None, help="Checkpoint (default: the packaged one).")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None, help="TOML config.")
@click.option("--workers", type=int, default=1, show_default=True, help="Logs processed in parallel.")
@click.option(
    "--store",
    "--cache",
    "store",
    default=None,
    help="Evidence store, a folder or fsspec URL (default <out>/../store); logs already in it are not processed.",
)
@click.option(
    "--window",
    default="14d",
    show_default=True,
    help="Decide over this much log time of nights (e.g. 14d, 36h; 0: tonight's logs only): the earlier reports' "
    "logs in the same reports folder join from the store, newer evidence winning.",
)
@click.option("--scheduler", default=None, help="A running Dask scheduler (tcp://HOST:PORT): one task per log.")
@click.option("--write-fixed-map", is_flag=True, help="Also write fixed_map.osm with the corrections applied.")
@click.option(
    "--review",
    "review_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="A review.json (mapcheck review): rejected findings stay out of the fixed map and --fail-on-change "
    "(default: the previous report's review.json).",
)
@click.option("--fail-on-change", is_flag=True, help="Exit 3 when any moved/missing/new line is found.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def validate_cmd(
    logs: tuple[str, ...],
    map_path: str,
    out_dir: str | None,
    model_path: str | None,
    config_path: str | None,
    workers: int,
    store: str | None,
    window: str,
    scheduler: str | None,
    write_fixed_map: bool,
    review_path: str | None,
    fail_on_change: bool,
    quiet: bool,
) -> None:
    """Validate MAP against drive logs (paths, globs, @list files; a+b joins split files) and write a report."""
    from mapcheck.validate.run import default_out_dir, validate
    from mapcheck.validate.window import parse_window

    if workers < 1:
        raise InputError(f"--workers must be >= 1, not {workers}", hint="pass --workers 1 or more")
    window_s = parse_window(window)
    cfg = Config.load(config_path)
    out = Path(out_dir) if out_dir else default_out_dir()
    # validate() checks that --out and --store can be written before any log is processed, and writes
    # fixed_map.osm into the report folder before it is swapped in (all of the new report, or none of it).
    res = validate(
        expand_logs(logs), map_path, out, model_path, cfg, workers, store, make_progress(quiet),
        fixed_map=write_fixed_map, scheduler=scheduler, review=review_path, window_s=window_s,
    )
    from mapcheck.report.review import changes_left
    from mapcheck.report.summary import log_issue_lines

    click.echo(findings_table(res.findings))
    for line in log_issue_lines(res.summary):  # one line per skipped or damaged log
        click.echo(line)
    click.echo(f"report: {(out / 'report.html').resolve()}")
    # exit codes (docs/reliability.md): 3 = --fail-on-change and a change no review rejected; 4 = logs were skipped
    if fail_on_change and changes_left(res.findings, res.summary) > 0:
        raise click.exceptions.Exit(3)
    if res.summary.get("skipped_logs"):
        raise click.exceptions.Exit(4)


COMMANDS: list[click.Command] = [validate_cmd]


@click.command("demo")
@click.option(
    "--out", "out_dir", type=click.Path(file_okay=False), default=None, help="Report folder (default reports/demo/)."
)
@click.option(
    "--work",
    "work_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Where the simulated town, logs and cache go (default <out>/../.demo-work).",
)
@click.option("--model", "model_path", type=click.Path(), default=None, help="Checkpoint (default: packaged).")
@click.option("--from-map", "from_map", type=click.Path(), default=None,
              help="Build the demo's world around this Lanelet2 map (a file, or a maps/<name> folder).")
def demo_cmd(out_dir: str | None, work_dir: str | None, model_path: str | None, from_map: str | None) -> None:
    """Simulate a town, a stale map with known changes and drives; validate; compare with the truth."""
    from mapcheck.evaluation.demo import DemoSettings, run_demo, score_table

    out = Path(out_dir) if out_dir else Path("reports") / "demo"
    work = Path(work_dir) if work_dir else out.parent / ".demo-work"
    settings = DemoSettings(from_map=from_map or "")
    res, score = run_demo(out, work, settings, model=model_path, say=click.echo)
    click.echo(findings_table(res.findings))
    click.echo(score_table(score))
    click.echo(f"report: {(out / 'report.html').resolve()}")


COMMANDS.append(demo_cmd)
