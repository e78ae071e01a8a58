"""One validated configuration (TOML) with its defaults in code; ``mapcheck config show`` prints it.

Sections and keys are fixed by ``DEFAULTS``: an unknown key or a value of the wrong type is an error that
names the key. A user file only needs the keys it changes.
"""

from __future__ import annotations

import copy
import hashlib
import json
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
    },
}


# Keys that change how a run is executed but never its results: left out of ``Config.digest``.
NO_OUTPUT_EFFECT: frozenset[tuple[str, str]] = frozenset({("logs", "prefetch"), ("validate", "overlap_inference")})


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
        values = {s: {k: v for k, v in kv.items() if (s, k) not in NO_OUTPUT_EFFECT} for s, kv in self.values.items()}
        blob = json.dumps(values, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
