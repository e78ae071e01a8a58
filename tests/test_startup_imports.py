"""Start-up: each command imports only what it uses, checked in a fresh interpreter (behaviour, not timing)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from .hdmap.osm_fixtures import OsmBuilder, crossing

ROOT = Path(__file__).resolve().parents[1]

# Runs mapcheck in-process with the argv given as JSON, then prints the imported modules as the last line.
PROBE = """
import json, sys
from mapcheck.cli import main
code = main(json.loads(sys.argv[1]))
sys.stdout.flush()
print()
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""

NEVER_AT_START = ("torch", "scipy.optimize", "cv2")  # no command that does not need them may import these
NOT_AT_HELP = (*NEVER_AT_START, "scipy", "rosbags", "geopandas", "shapely", "pyproj", "mcap")
# A lat/lon map is read in a transverse Mercator frame, projected in numpy; its geometry is hdmap/planar.py's.
NOT_AT_LATLON_MAP_INFO = ("torch", "scipy", "cv2", "pyproj", "shapely", "geopandas", "ruamel")


def _modules_after(argv: list[str]) -> tuple[int, set[str]]:
    res = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(argv)], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    return int(doc["code"]), set(doc["modules"])


def _loaded(modules: set[str], names: tuple[str, ...]) -> list[str]:
    """Those of ``names`` imported, as a package or any of its submodules."""
    return [n for n in names if any(m == n or m.startswith(n + ".") for m in modules)]


def test_help_imports_no_pipeline() -> None:
    code, modules = _modules_after(["--help"])
    assert code == 0
    assert "mapcheck.cli" in modules
    assert not _loaded(modules, NOT_AT_HELP), f"`mapcheck --help` imported {_loaded(modules, NOT_AT_HELP)}"


SUBCOMMANDS = [["map", "--help"], ["map", "info", "--help"], ["simulate", "--help"], ["inspect", "--help"],
               ["validate", "--help"], ["config", "show"]]


@pytest.mark.parametrize("argv", SUBCOMMANDS)
def test_subcommand_help_imports_no_heavy_modules(argv: list[str]) -> None:
    code, modules = _modules_after(argv)
    assert code == 0
    assert not _loaded(modules, NOT_AT_HELP), f"`mapcheck {' '.join(argv)}` imported {_loaded(modules, NOT_AT_HELP)}"


@pytest.mark.parametrize("argv", [["--version"], ["config", "show"]])
def test_commands_of_the_cli_module_import_no_command_module(argv: list[str]) -> None:
    code, modules = _modules_after(argv)
    assert code == 0
    loaded = sorted(m for m in modules if m.startswith("mapcheck.commands.")) + _loaded(modules, ("numpy",))
    assert not loaded, f"`mapcheck {' '.join(argv)}` imported {loaded}"


@pytest.mark.parametrize("fmt", ["osm", "geojson"])
@pytest.mark.parametrize("as_json", [False, True])
def test_map_info_of_a_latlon_map_imports_no_torch_scipy_cv2_pyproj_or_shapely(
    tmp_path: Path, as_json: bool, fmt: str
) -> None:
    b = OsmBuilder()
    crossing(b)
    path = b.write(tmp_path / "crossing.osm")  # lat/lon only, no projector file: the bbox-centre frame
    if fmt == "geojson":
        from mapcheck.hdmap import load_map, write_geojson

        write_geojson(load_map(path), tmp_path / "crossing.geojson")
        path = tmp_path / "crossing.geojson"
    code, modules = _modules_after(["map", "info", str(path), *(["--json"] if as_json else [])])
    assert code == 0
    assert f"mapcheck.hdmap.{'lanelet2' if fmt == 'osm' else 'geojson'}" in modules  # the map was really loaded
    loaded = _loaded(modules, NOT_AT_LATLON_MAP_INFO)
    assert not loaded, f"`mapcheck map info` of a lat/lon map imported {loaded}"


def test_map_info_of_an_mgrs_map_imports_no_torch_scipy_or_cv2(tmp_path: Path) -> None:
    b = OsmBuilder()
    crossing(b)
    path = b.write(tmp_path / "crossing.osm", local=True, mgrs="54SVE")  # pyproj is this frame's projection
    code, modules = _modules_after(["map", "info", str(path)])
    assert code == 0
    assert "mapcheck.hdmap.lanelet2" in modules and "pyproj" in modules
    assert not _loaded(modules, NEVER_AT_START), f"`mapcheck map info` imported {_loaded(modules, NEVER_AT_START)}"


def test_the_check_counts_submodules() -> None:
    assert _loaded({"json", "scipy.optimize._lsap", "cv2"}, ("scipy.optimize", "cv2", "torch")) == [
        "scipy.optimize",
        "cv2",
    ]


def test_the_tracker_imports_scipy_optimize_only_when_it_matches() -> None:
    res = subprocess.run(
        [sys.executable, "-c", "import sys, mapcheck.grid.tracking; print('scipy.optimize' in sys.modules)"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"


def test_the_cli_table_names_every_command_of_every_command_module() -> None:
    import importlib
    import pkgutil

    import mapcheck.commands
    from mapcheck.cli import _COMMAND_MODULES, cli

    modules = sorted(f"mapcheck.commands.{m.name}" for m in pkgutil.iter_modules(mapcheck.commands.__path__))
    assert sorted({m for ms in _COMMAND_MODULES.values() for m in ms}) == modules
    for name in modules:
        for command in importlib.import_module(name).COMMANDS:
            assert name in _COMMAND_MODULES.get(str(command.name), ()), f"{command.name} of {name} not in the table"
    ctx = cli.make_context("mapcheck", ["--help"], resilient_parsing=True)
    for name in _COMMAND_MODULES:
        command = cli.get_command(ctx, name)
        assert command is not None and command.name == name


def test_map_commands_load_numpy_with_one_blas_thread_and_leave_the_environment() -> None:
    code = (
        "import os, sys; from mapcheck.commands.map_cmd import _numpy_with_one_blas_thread; "
        "assert 'numpy' not in sys.modules; _numpy_with_one_blas_thread(); "
        "tasks = len(os.listdir('/proc/self/task')) if os.path.isdir('/proc/self/task') else 1; "
        "print('numpy' in sys.modules, 'OPENBLAS_NUM_THREADS' in os.environ, tasks)"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["True", "False", "1"]  # numpy loaded, environment as it was, no BLAS worker thread
