"""Build a training dataset from drive logs and their HD map (``mapcheck dataset``); numpy only, no torch.

Each log is replayed and fused (``mapcheck.grid.fusion.fuse_log``); every ``every_n``-th fused frame becomes a
sample whose label is the map's stop lines rasterized in that frame's ego grid (``targets.stopline_mask``; the
line width from the map's ``width`` tag or 0.3 m). The town of a sample is ``town`` or, by default, the map's
folder name (``simulate world --out DIR`` writes ``DIR/map.osm``) or file stem; its log is the log's file name.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.config import Config
from mapcheck.errors import InputError
from mapcheck.hdmap.model import HDMap
from mapcheck.model.shards import Manifest, ShardWriter
from mapcheck.model.targets import line_width_m, lines_map_to_ego, stopline_mask


def town_of(map_path: str | Path) -> str:
    """Default town name of a map file: its folder for ``map.osm``/``map.geojson``, else its stem."""
    p = Path(map_path)
    return p.parent.name if p.stem == "map" and p.parent.name else p.stem


def painted_stop_ids(map_path: str | Path) -> set[int] | None:
    """Stop-line ids a simulated world paints (its world.json beside the map), or None without a world file.

    A world around a real map paints one of a stacked pair of map lines (sim/real_paint.py): the other is no
    paint on the street and is not labelled.
    """
    world = Path(map_path).parent / "world.json"
    if not world.is_file():
        return None
    doc = json.loads(world.read_text(encoding="utf-8"))
    return {int(p["map_id"]) for p in doc.get("paint", []) if p.get("kind") == "stop_line"}


def label_lines(
    hdmap: HDMap, include_implicit: bool = False, painted: set[int] | None = None
) -> tuple[list[np.ndarray], list[float]]:
    """Map-frame polylines to label and their widths (implicit lanelet-end lines optional, 0.3 m).

    ``painted``, where given, keeps only the stop lines with those ids.
    """
    keep = [sl for sl in hdmap.stop_line_list() if painted is None or sl.id in painted]
    if painted is not None and hdmap.stop_lines and not keep:
        raise InputError(
            f"{hdmap.source}: its world.json paints none of the map's stop lines",
            hint="the world file beside the map belongs to another map: rebuild the world or move it away",
        )
    lines = [np.asarray(sl.xy_m, dtype=np.float64) for sl in keep]
    widths = [line_width_m(sl.tags) for sl in keep]
    if include_implicit:
        for il in hdmap.implicit_stop_lines:
            lines.append(np.asarray(il.xy_m, dtype=np.float64))
            widths.append(line_width_m(None))
    return lines, widths


def frame_mask(frame: Any, lines_map: Sequence[np.ndarray], widths: Sequence[float]) -> np.ndarray:
    """(H, W) uint8 label of one GridFrame (``spec``, ``map_T_ego``) from map-frame lines near the grid."""
    spec = frame.spec
    reach = max(spec.ahead_m, spec.behind_m) + spec.side_m
    ego = lines_map_to_ego(lines_map, frame.map_T_ego)
    keep = [i for i, e in enumerate(ego) if float(np.min(np.abs(e).max(axis=1))) <= reach + 10.0]
    return stopline_mask(spec, [ego[i] for i in keep], [float(widths[i]) for i in keep])


def add_frames(
    writer: ShardWriter,
    frames: Iterable[Any],
    lines_map: Sequence[np.ndarray],
    widths: Sequence[float],
    *,
    log: str,
    town: str,
) -> int:
    """Append every GridFrame of ``frames`` with its label; returns the count."""
    n = 0
    for frame in frames:
        if tuple(frame.channels) != writer.channels:
            raise InputError(f"log {log}: grid channels {frame.channels} differ from the dataset's {writer.channels}")
        writer.add(
            frame.grid,
            frame_mask(frame, lines_map, widths),
            log=log,
            town=town,
            stamp_ns=int(frame.stamp_ns),
            map_T_ego=frame.map_T_ego,
        )
        n += 1
    return n


def build_dataset(
    logs: Sequence[str | Path],
    map_path: str | Path,
    out_dir: str | Path,
    *,
    config: Config | None = None,
    every_n: int = 5,
    town: str | None = None,
    input_dtype: str = "uint8",
    include_implicit: bool = False,
    append: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Manifest:
    """Replay and fuse each log, label its grids from the map, and write the dataset folder (atomically)."""
    from mapcheck.grid.fusion import CHANNEL_GROUPS, CHANNELS, fuse_log, spec_from_config
    from mapcheck.hdmap import load_map
    from mapcheck.logs.replay import open_log

    if every_n < 1:
        raise InputError(f"--every-n must be >= 1, got {every_n}")
    cfg = config or Config.default()
    hdmap = load_map(map_path, cfg)
    lines, widths = label_lines(hdmap, include_implicit, painted_stop_ids(map_path))
    spec = spec_from_config(cfg)
    town_name = town or town_of(map_path)
    info = {
        "maps": {town_name: str(map_path)},
        "channel_groups": {k: list(v) for k, v in CHANNEL_GROUPS.items()},
        "every_n": every_n,
        "include_implicit": include_implicit,
    }
    with ShardWriter(out_dir, CHANNELS, spec, input_dtype=input_dtype, info=info, append=append) as writer:
        for log_path in logs:
            with open_log(log_path, cfg, hdmap.frame) as replay:
                n = add_frames(
                    writer,
                    fuse_log(replay, every_n=every_n, spec=spec, config=cfg),
                    lines,
                    widths,
                    log=Path(log_path).name,
                    town=town_name,
                )
            if progress is not None:
                progress(f"{log_path}: {n} samples")
        if not len(writer):
            raise InputError(
                "no samples: the logs produced no fused frames", hint="check the logs with `mapcheck inspect`"
            )
    from mapcheck.model.shards import open_dataset

    return open_dataset(out_dir)
