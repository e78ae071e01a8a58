"""Load time and peak memory of a ~60 MB Lanelet2 map (5,000 stop lines, 300k nodes with local_x/local_y/ele).

    .venv/bin/python benchmarks/bench_map_load.py [--path build/mapcheck_big_map.osm]

The map is generated on the first run (in a child process, so its memory does not count) and then loaded.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

GEN = """
import sys
from pathlib import Path
sys.path.insert(0, {root!r})
from tests.hdmap.osm_fixtures import OsmBuilder
b = OsmBuilder()
for i in range(200):
    for j in range(25):
        x0, y0 = i * 50.0, j * 50.0
        b.way([(x0 + k * 0.5, y0) for k in range(60)], type="line_thin", subtype="dashed")
        b.way([(x0, y0 + 1.0), (x0 + 3.0, y0 + 1.0)], type="stop_line")
b.write(Path({path!r}), local=True, ele=True)
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--path", default="build/mapcheck_big_map.osm")
    args = ap.parse_args()
    path = Path(args.path)
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        root = str(Path(__file__).resolve().parents[1])
        subprocess.run([sys.executable, "-c", GEN.format(root=root, path=str(path))], check=True)
    from mapcheck.hdmap import load_map

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    m = load_map(path)
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"{path.stat().st_size / 1e6:.1f} MB map, {len(m.stop_lines)} stop lines: load {dt:.1f} s, "
        f"peak RSS {peak:.0f} MB (after imports {before:.0f} MB)"
    )


if __name__ == "__main__":
    main()
