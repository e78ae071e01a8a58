"""Whole-command wall time: start-up plus the work, each a fresh process (medians over interleaved runs).

    .venv/bin/python benchmarks/bench_startup.py [--runs 5] [--map PATH] [--origin LAT,LON] [--log LOG.mcap]

Cases: `mapcheck --help`; `mapcheck map info` of the fzi Lanelet2 map beside Lanelet2's own loader
(``lanelet2.io.loadRobust`` with a UtmProjector) run in the same rounds; `mapcheck inspect` of a 60 s simulated
log. The map defaults to fzi_mapping_example.osm in ../shared/realdata/maps (or $MAPCHECK_REALDATA/maps); the
origin is read from a map_projector_info.yaml beside the map, else it is the map's first node. The log is
simulated once into build/bench_startup/ (`simulate world --seed 5 --style grid`, `simulate drive --duration 60
--seed 1`) and reused. Each case runs once untimed first (byte-code and file caches; the cases run without
PYTHONDONTWRITEBYTECODE, so that this run writes the byte-code an installed package has), then --runs times, the
cases interleaved round by round so that a busy machine slows them all alike. Prints the medians, the map-info
ratio (of the medians, and the median of the rounds' ratios) and the load average; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / "build" / "bench_startup"
LANELET2 = (
    "import sys, lanelet2; from lanelet2.projection import UtmProjector; from lanelet2.io import Origin; "
    "m, errors = lanelet2.io.loadRobust(sys.argv[1], UtmProjector(Origin(float(sys.argv[2]), float(sys.argv[3])))); "
    "assert len(m.laneletLayer) > 0"
)
L2_CASE = "lanelet2 loadRobust MAP (python -c)"
TARGET_HELP_S = 0.3
TARGET_MAP_RATIO = 4.0
TARGET_INSPECT_S = 1.0


def mapcheck_cmd() -> list[str]:
    """The installed console script beside this interpreter, else the same entry point through ``-c``."""
    script = Path(sys.executable).parent / "mapcheck"
    if script.is_file():
        return [str(script)]
    found = shutil.which("mapcheck")
    return [found] if found else [sys.executable, "-c", "import sys; from mapcheck.cli import main; sys.exit(main())"]


def default_map() -> Path:
    env = os.environ.get("MAPCHECK_REALDATA")
    base = Path(env) if env else ROOT.parent / "shared" / "realdata"
    return base / "maps" / "fzi_mapping_example.osm"


def map_origin(path: Path) -> tuple[float, float]:
    """LAT, LON of the map's projector info (map_projector_info.yaml beside it), else of its first node."""
    info = path.parent / "map_projector_info.yaml"
    if info.is_file():
        text = info.read_text(encoding="utf-8")
        lat = re.search(r"^\s*latitude:\s*([-\d.eE+]+)", text, re.MULTILINE)
        lon = re.search(r"^\s*longitude:\s*([-\d.eE+]+)", text, re.MULTILINE)
        if lat and lon:
            return float(lat.group(1)), float(lon.group(1))
    with path.open(encoding="utf-8") as fh:
        for line in fh:
            if "<node" in line:
                lat_m = re.search(r"\blat=['\"]([-\d.eE+]+)['\"]", line)
                lon_m = re.search(r"\blon=['\"]([-\d.eE+]+)['\"]", line)
                if lat_m and lon_m:
                    return float(lat_m.group(1)), float(lon_m.group(1))
    raise SystemExit(f"no origin found for {path}: pass --origin LAT,LON")


def ensure_log(log: Path, mc: list[str]) -> Path:
    if log.is_file():
        return log
    world = log.parent / "world"
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"simulating the 60 s log once into {log.parent.relative_to(ROOT)}/ ...", flush=True)
    if not (world / "map.osm").is_file():
        subprocess.run([*mc, "simulate", "world", "--seed", "5", "--style", "grid", "--out", str(world)], check=True)
    subprocess.run(
        [*mc, "simulate", "drive", str(world), "--duration", "60", "--seed", "1", "--out", str(log), "--quiet"],
        check=True,
    )
    return log


ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def wall_s(argv: list[str]) -> float:
    t0 = time.perf_counter()
    res = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT, env=ENV)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"failed ({res.returncode}): {' '.join(argv)}\n{res.stderr.decode(errors='replace')}")
    return dt


def lanelet2_available() -> bool:
    return subprocess.run([sys.executable, "-c", "import lanelet2"], capture_output=True).returncode == 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="Timed runs per case (default 5).")
    ap.add_argument("--map", dest="map_path", type=Path, default=None, help="Lanelet2 map (default: the fzi map).")
    ap.add_argument("--origin", default=None, help="LAT,LON for Lanelet2's projector (default: from the map).")
    ap.add_argument("--log", type=Path, default=WORK / "drive60.mcap", help="The 60 s log (simulated if absent).")
    args = ap.parse_args()
    mc = mapcheck_cmd()
    map_path = (args.map_path or default_map()).resolve()
    if not map_path.is_file():
        raise SystemExit(f"map not found: {map_path} (set MAPCHECK_REALDATA or pass --map)")
    lat, lon = (float(v) for v in args.origin.split(",")) if args.origin else map_origin(map_path)
    log = ensure_log(args.log.resolve(), mc)

    cases: dict[str, list[str]] = {
        "python -c pass (interpreter start, reference)": [sys.executable, "-c", "pass"],
        "mapcheck --help": [*mc, "--help"],
        "mapcheck map info MAP": [*mc, "map", "info", str(map_path)],
    }
    if lanelet2_available():
        cases[L2_CASE] = [sys.executable, "-c", LANELET2, str(map_path), str(lat), str(lon)]
    cases["mapcheck inspect LOG (60 s)"] = [*mc, "inspect", str(log)]

    load_before = os.getloadavg()
    for argv in cases.values():  # untimed: byte-code compiled, files in the page cache
        wall_s(argv)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.runs):
        for name, argv in cases.items():
            times[name].append(wall_s(argv))
    med = {k: statistics.median(v) for k, v in times.items()}

    print(f"map {map_path.name} (origin {lat:.6f}, {lon:.6f}); log {log.name} ({log.stat().st_size / 1e6:.0f} MB)")
    load = ", ".join(f"{a:.1f} -> {b:.1f}" for a, b in zip(load_before, os.getloadavg(), strict=True))
    print(f"median wall time of whole processes over {args.runs} interleaved runs ({os.cpu_count()} CPUs; "
          f"load average 1/5/15 min before -> after: {load}):")
    targets = {
        "mapcheck --help": f"target <= {TARGET_HELP_S:.1f} s",
        "mapcheck inspect LOG (60 s)": f"target <= {TARGET_INSPECT_S:.1f} s",
    }
    for name, m in med.items():
        spread = f"[{min(times[name]):.3f} .. {max(times[name]):.3f}]"
        print(f"  {name:<48} {m:7.3f} s  {spread:<18} {targets.get(name, '')}")
    l2 = med.get(L2_CASE)
    if l2:
        ratio = med["mapcheck map info MAP"] / l2
        paired = statistics.median(a / b for a, b in zip(times["mapcheck map info MAP"], times[L2_CASE], strict=True))
        print(f"  ratio map info / lanelet2 loader: {ratio:.2f}x, median of the rounds' ratios {paired:.2f}x  "
              f"(target <= {TARGET_MAP_RATIO:.0f}x)")
    else:
        print("  lanelet2 is not importable here: no ratio")


if __name__ == "__main__":
    main()
