"""``mapcheck store info``: what an evidence store holds."""

from __future__ import annotations

import datetime as dt
import json

import click


@click.group("store")
def store() -> None:
    """Inspect the persistent evidence store of nightly runs."""


@store.command("info")
@click.argument("store_url", metavar="STORE")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def info(store_url: str, as_json: bool) -> None:
    """List the evidence entries of STORE (a folder or an fsspec URL): log, frames, log time, size."""
    from mapcheck.errors import InputNotFoundError
    from mapcheck.validate.store import EvidenceStore

    st = EvidenceStore(store_url)
    if not st.fs.exists(st.root):
        raise InputNotFoundError(f"evidence store not found: {store_url}", hint="check the STORE path or URL")
    entries = list(st.entries())
    if as_json:
        click.echo(json.dumps({"store": store_url, "entries": [e.__dict__ for e in entries]}, indent=1))
        return
    click.echo(f"{'log':<28} {'frames':>6} {'log s':>7} {'log start (UTC)':<20} {'KB':>7}  key")
    for e in entries:
        start = "" if e.start_ns is None else dt.datetime.fromtimestamp(e.start_ns / 1e9, dt.UTC).strftime(
            "%Y-%m-%d %H:%M:%S")
        click.echo(f"{e.log[:28]:<28} {e.frames:>6} {e.duration_s:>7.1f} {start:<20} {e.size_bytes / 1024:>7.1f}  "
                   f"{e.key}")
    total = sum(e.size_bytes for e in entries)
    hours = sum(e.duration_s for e in entries) / 3600
    click.echo(f"{len(entries)} logs, {hours:.2f} h of log time, {total / 1e6:.2f} MB")


COMMANDS: list[click.Command] = [store]
