"""``mapcheck map info|export``."""

from __future__ import annotations

import json
import os
import sys
from typing import TYPE_CHECKING, Any

import click

from mapcheck.config import Config

if TYPE_CHECKING:
    from mapcheck.hdmap import HDMap


def _numpy_with_one_blas_thread() -> None:
    """Load numpy with one OpenBLAS thread, where nothing loaded it yet and the user set no thread count.

    Reading a map does no linear algebra worth a thread, and OpenBLAS's worker pool costs start-up time (about
    0.1 s per command on a busy 2-core machine, docs/performance.md). The environment is restored at once: OpenBLAS
    reads it when it loads, and child processes are not affected.
    """
    if "numpy" in sys.modules or "OPENBLAS_NUM_THREADS" in os.environ:
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        import numpy  # noqa: F401
    finally:
        del os.environ["OPENBLAS_NUM_THREADS"]


def _load(map_path: str, config_path: str | None, origin: str | None, local_crs: str | None, tolerant: bool) -> HDMap:
    _numpy_with_one_blas_thread()
    from mapcheck.hdmap import load_map

    cfg = Config.load(config_path)
    return load_map(map_path, cfg, origin=origin, local_crs=local_crs, tolerant=tolerant or None)


def map_facts(hdmap: HDMap) -> dict[str, Any]:
    """JSON-ready facts about a map (what ``map info --json`` prints)."""
    sls = hdmap.stop_line_list()
    referenced = [s.id for s in sls if s.referenced]
    origin = None
    if hdmap.frame.origin_lat is not None:
        origin = {"lat": hdmap.frame.origin_lat, "lon": hdmap.frame.origin_lon}
    return {
        "source": hdmap.source,
        "format": hdmap.format,
        "stop_lines": {
            "total": len(sls),
            "referenced": len(referenced),
            "unreferenced": len(sls) - len(referenced),
            "implicit": len(hdmap.implicit_stop_lines),
            "ids": [s.id for s in sls],
        },
        "intersections": {
            "total": len(hdmap.intersections),
            "items": [
                {
                    "id": i.id,
                    "stop_line_ids": list(i.stop_line_ids),
                    "center_m": [round(float(v), 3) for v in i.center_m],
                }
                for i in hdmap.intersections.values()
            ],
        },
        "lanelets": len(hdmap.lanelets),
        "regulatory_elements": len(hdmap.regulatory_elements),
        "origin": origin,
        "crs": hdmap.frame.crs,
        "frame": {"kind": hdmap.frame.kind, "rule": hdmap.frame_rule, "mgrs_code": hdmap.frame.mgrs_code},
        "bounds_m": [round(v, 3) for v in hdmap.bounds_m],
        "problems": [
            {"code": p.code, "severity": p.severity, "primitive": p.primitive, "id": p.id, "message": p.message}
            for p in hdmap.problems
        ],
    }


_common = [
    click.option("--config", "config_path", type=click.Path(dir_okay=False), help="TOML config to overlay."),
    click.option("--origin", default=None, help="Map origin LAT,LON for lat/lon maps (overrides the default rule)."),
    click.option("--local-crs", default=None, help="CRS of a local-coordinates-only map (PROJ string or EPSG)."),
    click.option("--tolerant", is_flag=True, help="Load what is valid and list the problems instead of failing."),
]


def _with_common(f: Any) -> Any:
    for opt in reversed(_common):
        f = opt(f)
    return f


@click.group("map")
def map_group() -> None:
    """Read HD maps: facts and export."""


@map_group.command("info")
@click.argument("map_path", metavar="MAP", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@_with_common
def info(
    map_path: str, as_json: bool, config_path: str | None, origin: str | None, local_crs: str | None, tolerant: bool
) -> None:
    """Stop lines (referenced / unreferenced / implicit), intersections, lanelets, origin, CRS, bounds."""
    facts = map_facts(_load(map_path, config_path, origin, local_crs, tolerant))
    if as_json:
        click.echo(json.dumps(facts, indent=2))
        return
    sl = facts["stop_lines"]
    b = facts["bounds_m"]
    o = facts["origin"]
    click.echo(f"map          {facts['source']} ({facts['format']})")
    click.echo(
        f"stop lines   {sl['total']} (referenced {sl['referenced']}, unreferenced {sl['unreferenced']}); "
        f"implicit {sl['implicit']}"
    )
    click.echo(f"intersections {facts['intersections']['total']}")
    click.echo(f"lanelets     {facts['lanelets']}; regulatory elements {facts['regulatory_elements']}")
    click.echo(f"frame        {facts['frame']['kind']} (rule: {facts['frame']['rule']})")
    origin_txt = "none (local coordinates)" if o is None else f"lat {o['lat']:.7f}, lon {o['lon']:.7f}"
    click.echo(f"origin       {origin_txt}")
    click.echo(f"crs          {facts['crs'] or 'none: pass --local-crs to georeference'}")
    click.echo(f"bounds_m     x {b[0]:.2f} .. {b[2]:.2f}, y {b[1]:.2f} .. {b[3]:.2f}")
    if facts["problems"]:
        click.echo(f"problems     {len(facts['problems'])}")
        for p in facts["problems"][:50]:
            click.echo(f"  [{p['severity']}] {p['code']} ({p['primitive']} {p['id']}): {p['message']}")


@map_group.command("export")
@click.argument("map_path", metavar="MAP", type=click.Path())
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Output .geojson (WGS84).")
@_with_common
def export(
    map_path: str, out_path: str, config_path: str | None, origin: str | None, local_crs: str | None, tolerant: bool
) -> None:
    """Write the map's stop lines as GeoJSON in WGS84."""
    from mapcheck.hdmap import write_geojson

    hdmap = _load(map_path, config_path, origin, local_crs, tolerant)
    write_geojson(hdmap, out_path)
    click.echo(f"wrote {len(hdmap.stop_lines)} stop lines to {out_path}")


COMMANDS: list[click.Command] = [map_group]
