"""One validated configuration (TOML) with its defaults in code; ``mapcheck config show`` prints it.

Sections and keys are fixed by ``DEFAULTS``: an unknown key, a value of the wrong type or a value outside its
range in ``BOUNDS`` is an error that names the key. A user file only needs the keys it changes.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from mapcheck.errors import ConfigError, InputNotFoundError

DEFAULTS: dict[str, dict[str, Any]] = {
    "map": {
        # "" = default rule (projector file beside the map, MGRS local coords, or bbox centre); else "LAT,LON"
        "origin": "",
        "local_crs": "",
        "tolerant": False,
        "implicit_from_lanelet_end": True,
        "intersection_merge_m": 25.0,  # a stop line without junction topology joins the nearest within this (m)
    },
    "logs": {
        "preset": "auto",  # auto | mapcheck | autoware
        "lidar_topic": "",
        "pose_topic": "",
        "gnss_topic": "",
        "tracks_topic": "",
        "ground_topic": "",
        "max_gap_s": 0.5,
        "max_pose_jump_m": 5.0,
        "lookahead_s": 1.0,  # how long a sweep waits for the pose sample after it (log time)
        "map_frame": "map",
        "base_frame": "base_link",
        "lidar_extrinsic": "",  # "" = from /tf_static; else "x,y,z,roll_deg,pitch_deg,yaw_deg" base_link -> lidar
        "prefetch": True,  # replay in a second process, overlapping fusion (logs/prefetch.py); same frames
        "camera_hz": 0.0,  # images used per camera and second of log time (0: every image)
    },
    "grid": {
        "resolution_m": 0.26,
        "ahead_m": 58.24,
        "behind_m": 24.96,
        "side_m": 33.28,
        "traffic_decay_s": 20.0,
        "occupancy_hit_logodds": 0.85,
        "occupancy_miss_logodds": -0.4,
    },
    "model": {
        "threads": 2,
        "threshold": 0.0,  # 0 = the checkpoint's tuned threshold (inference.threshold), else 0.5
    },
    "lines": {
        "merge_dist_m": 0.3,
        "merge_angle_deg": 8.0,
        "merge_max_gap_m": 3.0,  # the paper sets no gap limit; without one, aligned noise chains into long lines
        "min_length_m": 1.0,
    },
    "associate": {
        "angle_thresh_deg": 8.0,  # Algorithm 1's angle limit in `evaluate` (the paper's); validate's evidence uses 15
        "search_margin_m": 6.0,
    },
    "validate": {
        "inference_hz": 1.0,
        "moved_threshold_m": 0.5,
        "max_range_m": 50.0,
        "overlap_inference": True,  # run the network on a second thread while the next batch is fused
        "snapshot_every_s": 5.0,  # log seconds between the frames whose PNG snapshot is kept (0: every frame)
    },
}


@dataclass(frozen=True)
class Bound:
    """The allowed values of one key: a finite number within ``lo``/``hi`` (each open or closed), or ``choices``."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()

    def ok(self, value: Any) -> bool:
        """Whether ``value`` (already of the key's type) is allowed."""
        if self.choices:
            return value in self.choices
        v = float(value)
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)

    def text(self) -> str:
        """The range as a user reads it: ``> 0``, ``in [0, 1)``, ``one of a, b``."""
        if self.choices:
            return f"one of {', '.join(self.choices)}"
        if self.lo is not None and self.hi is not None:
            return f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        return f"{'<' if self.hi_open else '<='} {self.hi:g}" if self.hi is not None else "finite"


def _pos(hi: float | None = None) -> Bound:
    return Bound(0.0, hi, lo_open=True)


def _nonneg(hi: float | None = None) -> Bound:
    return Bound(0.0, hi)


# The range of every numeric key (and of the keys with a fixed set of values), checked on load and merge. Numbers
# must also be finite. The reasons: a zero resolution, decay or rate divides by zero; -1 Hz would mean every sweep;
# log-odds are clamped to [-2, 3.5] per cell, so larger steps make no sense; angles are acute (0..90 deg).
BOUNDS: dict[tuple[str, str], Bound] = {
    ("map", "intersection_merge_m"): _nonneg(1000.0),
    ("logs", "preset"): Bound(choices=("auto", "mapcheck", "autoware")),  # logs/roles.py PRESET_NAMES
    ("logs", "max_gap_s"): _pos(3600.0),
    ("logs", "max_pose_jump_m"): _pos(),
    ("logs", "lookahead_s"): _nonneg(3600.0),
    ("grid", "resolution_m"): _pos(100.0),
    ("grid", "ahead_m"): _pos(),
    ("grid", "behind_m"): _pos(),
    ("grid", "side_m"): _pos(),
    ("grid", "traffic_decay_s"): _pos(),
    ("grid", "occupancy_hit_logodds"): _pos(10.0),
    ("grid", "occupancy_miss_logodds"): Bound(-10.0, 0.0, hi_open=True),
    ("model", "threads"): Bound(1.0, 1024.0),
    ("model", "threshold"): Bound(0.0, 1.0, hi_open=True),  # 0 = the checkpoint's tuned threshold
    ("lines", "merge_dist_m"): _nonneg(),
    ("lines", "merge_angle_deg"): _nonneg(90.0),
    ("lines", "merge_max_gap_m"): _nonneg(),
    ("lines", "min_length_m"): _nonneg(),
    ("associate", "angle_thresh_deg"): _pos(90.0),
    ("associate", "search_margin_m"): _pos(),
    ("validate", "inference_hz"): _pos(1000.0),  # above 1 kHz the schedule period rounds to 0 ns
    ("validate", "moved_threshold_m"): _pos(),
    ("validate", "max_range_m"): _pos(),
    ("validate", "snapshot_every_s"): _nonneg(),
    ("logs", "camera_hz"): _nonneg(1000.0),
}

# A grid above this many cells is refused on load, before anything allocates (the checkpoint loader's limit too).
MAX_GRID_CELLS = 1 << 26  # 8192 x 8192 cells; the default grid has 81,920
_FRAME_CHANNELS = 10  # float32 channels of a fused frame (grid/fusion.py CHANNELS), for the size in GiB

# Keys that only the decisions over all logs read (not one log's evidence): left out of ``Config.evidence_digest``.
DECISION_ONLY: frozenset[tuple[str, str]] = frozenset({("validate", "moved_threshold_m"), ("validate", "max_range_m")})

# Keys that change how a run is executed but never its results: left out of ``Config.digest``. model.threads sets
# torch's thread count (validate's workers already split it between them); map.tolerant only decides whether a map
# with errors is refused, the map it loads is the same.
NO_OUTPUT_EFFECT: frozenset[tuple[str, str]] = frozenset(
    {("logs", "prefetch"), ("validate", "overlap_inference"), ("model", "threads"), ("map", "tolerant")}
)


def _check(section: str, data: Mapping[str, Any], source: str) -> None:
    spec = DEFAULTS.get(section)
    if spec is None:
        raise ConfigError(
            f"unknown config section [{section}]", where=source, hint=f"known sections: {', '.join(DEFAULTS)}"
        )
    for key, value in data.items():
        if key not in spec:
            raise ConfigError(
                f"unknown config key {section}.{key}", where=source, hint=f"known keys: {', '.join(spec)}"
            )
        want = type(spec[key])
        ok = isinstance(value, want) and not (want is not bool and isinstance(value, bool))
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            ok = True
        if not ok:
            raise ConfigError(
                f"config key {section}.{key} must be {want.__name__}, got {type(value).__name__}", where=source
            )
        bound = BOUNDS.get((section, key))
        if bound is not None and not bound.ok(value):
            raise ConfigError(
                f"config key {section}.{key} = {value!r} is {'not allowed' if bound.choices else 'out of range'} "
                f"(allowed: {bound.text()})",
                where=source,
                hint="fix the value or remove the key to use the default",
            )


def _check_grid_size(grid: Mapping[str, Any], source: str) -> None:
    """Refuse a ``[grid]`` whose frames would not fit in memory, naming the size."""
    res = float(grid["resolution_m"])
    cells = (float(grid["ahead_m"]) + float(grid["behind_m"])) / res * (2 * float(grid["side_m"]) / res)
    if cells > MAX_GRID_CELLS:
        gib = cells * _FRAME_CHANNELS * 4 / 2**30
        raise ConfigError(
            f"config [grid] needs {cells:.3g} cells at {res:g} m ({gib:.3g} GiB per frame), above the "
            f"{MAX_GRID_CELLS} cell limit",
            where=source,
            hint="use a coarser grid.resolution_m or smaller extents",
        )


@dataclass(frozen=True)
class Config:
    """A validated configuration: ``cfg.get('grid', 'resolution_m')``."""

    values: Mapping[str, Mapping[str, Any]]
    source: str = "defaults"
    explicit: frozenset[tuple[str, str]] = frozenset()  # (section, key) set by a file or overrides, not defaults

    @classmethod
    def default(cls) -> Config:
        """The defaults in code."""
        return cls(copy.deepcopy(DEFAULTS))

    @classmethod
    def load(cls, path: str | Path | None) -> Config:
        """Defaults overlaid with a TOML file (None gives the defaults)."""
        if path is None:
            return cls.default()
        p = Path(path)
        if not p.is_file():
            raise InputNotFoundError(f"config file not found: {p}", hint="check the --config path")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"config is not valid TOML ({exc})", where=str(p), hint="fix the syntax") from exc
        return cls.default().merged(data, str(p))

    def merged(self, overrides: Mapping[str, Any], source: str = "overrides") -> Config:
        """A new config with ``overrides`` ({section: {key: value}}) applied after validation."""
        values = copy.deepcopy({k: dict(v) for k, v in self.values.items()})
        for section, data in overrides.items():
            if not isinstance(data, Mapping):
                raise ConfigError(f"config entry {section!r} must be a [section] table", where=source)
            _check(section, data, source)
            for key, value in data.items():
                values[section][key] = float(value) if isinstance(DEFAULTS[section][key], float) else value
        if "grid" in overrides:
            _check_grid_size(values["grid"], source)
        explicit = self.explicit | {(s, k) for s, d in overrides.items() for k in d}
        return Config(values, source, explicit)

    def get(self, section: str, key: str) -> Any:
        """One value; unknown names are a ConfigError."""
        try:
            return self.values[section][key]
        except KeyError as exc:
            raise ConfigError(f"unknown config key {section}.{key}") from exc

    def to_toml(self) -> str:
        """The whole config as TOML text."""
        return tomli_w.dumps({k: dict(v) for k, v in self.values.items()})

    def digest(self) -> str:
        """A stable hash of the values that can change outputs (for caches and reports)."""
        return self._hash(frozenset())

    def evidence_digest(self) -> str:
        """The hash of the values one log's evidence depends on (part of the evidence store's key).

        ``digest`` without the keys only the decisions read: [map], [associate] and ``DECISION_ONLY``.
        """
        return self._hash(DECISION_ONLY, frozenset({"map", "associate"}))

    def _hash(self, skip: frozenset[tuple[str, str]], skip_sections: frozenset[str] = frozenset()) -> str:
        """sha256 of the values, without NO_OUTPUT_EFFECT, ``skip`` keys and ``skip_sections``."""
        values = {
            s: {k: v for k, v in kv.items() if (s, k) not in NO_OUTPUT_EFFECT and (s, k) not in skip}
            for s, kv in self.values.items()
            if s not in skip_sections
        }
        blob = json.dumps(values, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
