"""Which sensor channels each log supplied, and a plain-language line for each group it did not.

The counts come from fusion (``Fuser.channel_frames``: frames, and the frames with a used lidar sweep, a ground
layer (markings, semantics) and the log's tracks) and are stored with a log's evidence. ``channel_presence``
turns them into the reports' per-log ``channels`` object; the line of a missing group quotes the checkpoint's
measured per-range recall where its metadata has it (``metrics.without.<group>``: measured without that group;
else ``metrics.range_bins``: measured with all), else it is generic.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

GROUPS: tuple[str, ...] = ("lidar", "camera", "traffic")
_COUNT_KEY = {"lidar": "lidar", "camera": "camera", "traffic": "tracks"}
_EMPTY = {
    "lidar": "occupancy, intensity and elevation empty",
    "camera": "markings and semantics empty",
    "traffic": "traffic channels empty",
}
# where recall suffers without the group (m; None: little effect), from the ablations in docs/results.md
_LOWER_FROM_M: dict[str, float | None] = {"lidar": 0.0, "camera": 20.0, "traffic": None}


def _bins(value: object) -> list[dict[str, Any]]:
    """Range bins (``[{"range_m": [lo, hi], "recall": r}, ...]``) of a metrics entry (a list, or ``{"bins": ...}``)."""
    if isinstance(value, dict):
        value = value.get("bins") or value.get("range_bins")
    if not isinstance(value, list):
        return []
    out = []
    for b in value:
        rng, rec = (b.get("range_m"), b.get("recall")) if isinstance(b, dict) else (None, None)
        if (isinstance(rng, list) and len(rng) == 2 and isinstance(rec, int | float)
                and not isinstance(rec, bool)):
            out.append({"lo": float(rng[0]), "hi": float(rng[1]), "recall": float(rec)})
    return out


def _bin_name(b: Mapping[str, float]) -> str:
    return f"{b['lo']:g}-{b['hi']:g} m"


def _expectation(group: str, meta: Mapping[str, Any] | None) -> str:
    """What a missing group means for recall: measured without it, measured with all inputs, or generic."""
    metrics = (meta or {}).get("metrics") or {}
    metrics = metrics if isinstance(metrics, dict) else {}
    without = metrics.get("without")
    measured = _bins(without.get(group)) if isinstance(without, dict) else []
    full = {(b["lo"], b["hi"]): b["recall"] for b in _bins(metrics.get("range_bins"))}
    if measured:
        parts = [f"{b['recall']:.2f} at {_bin_name(b)}" + (f" ({full[(b['lo'], b['hi'])]:.2f} with it)"
                                                           if (b["lo"], b["hi"]) in full else "") for b in measured]
        return f"the checkpoint's measured recall without {group}: {', '.join(parts)}"
    lower_from = _LOWER_FROM_M[group]
    if lower_from is None:
        return "expect little change in recall"
    where = "at every range" if lower_from <= 0 else f"beyond {lower_from:g} m"
    quoted = [f"{r:.2f} at {_bin_name({'lo': lo, 'hi': hi})}" for (lo, hi), r in sorted(full.items())
              if hi > lower_from]
    if quoted:
        return f"expect lower recall {where} than the checkpoint's measured {', '.join(quoted)}"
    return f"expect lower recall {where}"


def _missing(counts: Mapping[str, int], meta: Mapping[str, Any] | None) -> list[dict[str, str]]:
    """One ``{"group", "message"}`` per group (or camera layer) the log did not supply."""
    out = []
    for group in GROUPS:
        if counts.get(_COUNT_KEY[group], 0) > 0:
            continue
        what = f"none, {_EMPTY[group]}"
        if group == "traffic" and counts.get("derived_tracks", 0) > 0:
            what = "none in the log, traffic channels from lidar-derived tracks"
        out.append({"group": group, "message": f"{group}: {what}; {_expectation(group, meta)}"})
    if counts.get("camera", 0) > 0:
        for layer in ("markings", "semantics"):
            if counts.get(layer, 0) == 0:
                out.append({"group": "camera", "message": f"camera: no {layer} layer, {layer} empty; "
                                                          f"{_expectation('camera', meta)}"})
    return out


def channel_presence(counts: Mapping[str, int] | None, meta: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """The reports' per-log ``channels`` object from fusion's counts (None when they were not recorded).

    ``{"frames": N, "lidar": {"frames", "supplied"}, "camera": {"frames", "supplied", "markings", "semantics"},
    "traffic": {"frames", "supplied", "derived_frames"}, "missing": [{"group", "message"}, ...]}``; a log with
    no fused frame has no ``missing`` lines (its skip reason says why).
    """
    if counts is None:
        return None
    n = int(counts.get("frames", 0))

    def group(name: str) -> dict[str, Any]:
        k = int(counts.get(_COUNT_KEY[name], 0))
        return {"frames": k, "supplied": k > 0}

    return {
        "frames": n,
        "lidar": group("lidar"),
        "camera": {**group("camera"), "markings": int(counts.get("markings", 0)),
                   "semantics": int(counts.get("semantics", 0))},
        "traffic": {**group("traffic"), "derived_frames": int(counts.get("derived_tracks", 0))},
        "missing": _missing(counts, meta) if n > 0 else [],
    }


def channels_line(channels: Mapping[str, Any] | None) -> str:
    """A short line: "lidar 8/8, camera 0/8 (markings 0, semantics 0), traffic 8/8" and the missing groups."""
    if not channels:
        return "not recorded (the log was not replayed, or its stored evidence predates channel counts)"
    n = channels.get("frames", 0)
    cam = channels.get("camera") or {}
    parts = [f"lidar {(channels.get('lidar') or {}).get('frames', 0)}/{n}",
             f"camera {cam.get('frames', 0)}/{n} (markings {cam.get('markings', 0)}, "
             f"semantics {cam.get('semantics', 0)})",
             f"traffic {(channels.get('traffic') or {}).get('frames', 0)}/{n}"]
    missing = [str(m.get("message", "")) for m in channels.get("missing", []) if isinstance(m, dict)]
    return ", ".join(parts) + "".join(f"; {m}" for m in missing)


def channel_issues(inputs: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Autoware-validator-shaped issues (``log.channel_missing``) for each log's missing groups."""
    out = []
    for entry in inputs.get("logs", []):
        channels = entry.get("channels") if isinstance(entry, dict) else None
        for m in (channels or {}).get("missing", []):
            out.append({
                "issue_code": "log.channel_missing", "severity": "Warning", "primitive": "log", "id": None,
                "log": entry.get("name"), "kind": "channel_missing", "group": m.get("group"),
                "message": str(m.get("message", "")), "topic": None, "time": None,
            })
    return out


def missing_channel_lines(per_log: Sequence[Mapping[str, Any]]) -> list[str]:
    """One console line per missing group of each log (``evaluate``'s per-log dicts): "LOG: camera: none, ..."."""
    return [f"{e.get('log')}: {m.get('message')}" for e in per_log
            for m in ((e.get("channels") or {}).get("missing") or [])]


def echo_missing_channels(per_log: Sequence[Mapping[str, Any]], echo: Callable[[str], Any]) -> None:
    """Pass each of ``missing_channel_lines(per_log)`` to ``echo`` (e.g. ``click.echo``)."""
    for line in missing_channel_lines(per_log):
        echo(line)
