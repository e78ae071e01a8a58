"""The layout's rules, checked on the source: stage order, no cycles, torch in one package, sizes, clean docs."""

from __future__ import annotations

import ast
import json
import re
import struct
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "mapcheck"

# Each package may import only from packages of lower rank (and from itself): data flows one way.
RANKS: dict[str, int] = {
    "mapcheck": 0,  # the package root and its shared modules: errors, typing, io, geo, config
    "mapcheck.hdmap": 1,
    "mapcheck.logs": 1,
    "mapcheck.grid": 2,
    "mapcheck.sim": 2,
    "mapcheck.model": 3,
    "mapcheck.detect": 4,
    "mapcheck.changes": 5,
    "mapcheck.report": 6,
    "mapcheck.validate": 7,
    "mapcheck.evaluation": 8,
    "mapcheck.commands": 9,
}
TOP_LEVEL_MODULES = {"__init__", "cli", "config", "errors", "geo", "io", "typing"}
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = p
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> Iterator[str]:
    """Modules of mapcheck that ``name`` imports, at any depth (lazy and TYPE_CHECKING imports included)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES]
            yield from subs if len(subs) == len(node.names) else [base, *subs]
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names)


def _graph() -> dict[str, set[str]]:
    return {n: {m for m in _imports(n, p) if m in MODULES and m != n} for n, p in MODULES.items()}


def _package(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 and f"{parts[0]}.{parts[1]}" in RANKS else "mapcheck"


def test_every_package_has_a_rank_and_the_top_level_holds_only_shared_modules() -> None:
    packages = {".".join(p.parent.relative_to(ROOT).parts) for p in PKG.glob("*/__init__.py")}
    assert packages <= set(RANKS), f"packages without a rank in this test: {sorted(packages - set(RANKS))}"
    loose = {p.stem for p in PKG.glob("*.py")} - TOP_LEVEL_MODULES
    assert not loose, f"stage modules loose at the top of mapcheck/: {sorted(loose)}"


def test_imports_run_one_way_between_stages() -> None:
    bad = []
    for src, dsts in _graph().items():
        for dst in dsts:
            a, b = _package(src), _package(dst)
            if a != b and RANKS[b] >= RANKS[a]:
                bad.append(f"{src} -> {dst}")
    assert not bad, "imports that run back up the pipeline: " + ", ".join(sorted(bad))


def test_no_import_cycles() -> None:
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        stack.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state and (cyc := visit(w)) is not None:
                return cyc
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state:
            cycle = visit(v)
            assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_torch_is_imported_only_inside_mapcheck_model() -> None:
    offenders = [
        n for n, p in MODULES.items()
        if not n.startswith("mapcheck.model") and any(m.split(".")[0] == "torch" for m in _imports(n, p))
    ]
    assert not offenders, f"torch imported outside mapcheck.model: {offenders}"


def _reason(lines: list[str], lineno: int, tag: str) -> bool:
    """A ``# {tag}: why`` comment on the line, or on one of the three lines above it."""
    return any(f"# {tag}:" in ln for ln in lines[max(0, lineno - 4): lineno])


def test_modules_and_functions_stay_small_unless_a_comment_says_why() -> None:
    big = []
    for name, path in MODULES.items():
        lines = path.read_text(encoding="utf-8").split("\n")
        if len(lines) > MAX_MODULE_LINES and not any("# size:" in ln for ln in lines[:30]):
            big.append(f"{name}: {len(lines)} lines")
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                if n > MAX_FUNCTION_LINES and not _reason(lines, first, "long"):
                    big.append(f"{name}.{node.name}: {n} lines")
    assert not big, "over the size limits without a '# size:' / '# long:' comment: " + "; ".join(big)


MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|home|root|Users|tmp)/|[A-Z]:\\\\Users")
PAST_PERIOD = re.compile(r"\bsessions?[ -]?\d", re.IGNORECASE)


def _doc_files() -> Iterator[Path]:
    yield ROOT / "README.md"
    yield ROOT / "CHANGELOG.md"
    for folder in ("docs", "tools", "benchmarks", "maps"):  # maps/: its README, NOTICE and projector files
        yield from (p for p in sorted((ROOT / folder).rglob("*")) if p.is_file() and p.suffix not in (".pyc", ".osm"))
    yield from sorted((PKG / "data").glob("*.json"))


def _safetensors_header(path: Path) -> str:
    with path.open("rb") as fh:
        (n,) = struct.unpack("<Q", fh.read(8))
        return json.dumps(json.loads(fh.read(n)).get("__metadata__", {}))


def test_docs_tools_and_shipped_metadata_name_no_machine_paths_or_past_work_periods() -> None:
    hits = []
    texts = [(p, p.read_text(encoding="utf-8", errors="replace")) for p in _doc_files() if p.is_file()]
    texts += [(p, _safetensors_header(p)) for p in sorted((PKG / "data").glob("*.safetensors"))]
    for path, text in texts:
        for k, line in enumerate(text.split("\n"), 1):
            if MACHINE_PATH.search(line) or PAST_PERIOD.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()[:100]}")
    assert not hits, "machine paths or past work periods:\n" + "\n".join(hits[:40])


def test_architecture_doc_names_every_package_and_only_modules_that_exist() -> None:
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    named: set[Path] = set()
    for line in text.split("\n"):
        cells = line.split("|")
        row_pkg = re.fullmatch(r"\s*`([a-z_]+)/`.*", cells[1]) if line.startswith("|") and len(cells) > 2 else None
        base = PKG if row_pkg is None or row_pkg.group(1) == "mapcheck" else PKG / row_pkg.group(1)
        for token in re.findall(r"`([a-z_0-9]+(?:/[a-z_0-9]+)*(?:\.py|/))", line):
            if token == "mapcheck/":
                continue
            named.add((PKG / token) if "/" in token else (base / token))
    missing = sorted(str(n.relative_to(ROOT)) for n in named if not n.exists())
    assert not missing, f"docs/architecture.md names what does not exist: {missing}"
    packages = {p.parent for p in PKG.glob("*/__init__.py")}
    unnamed = sorted(p.name for p in packages - named)
    assert not unnamed, f"docs/architecture.md does not name these packages: {unnamed}"
    modules = {p for p in PKG.rglob("*.py") if p.name != "__init__.py"}
    unlisted = sorted(str(m.relative_to(PKG)) for m in modules - named)
    assert not unlisted, f"docs/architecture.md does not name these modules: {unlisted}"


@pytest.mark.parametrize(
    "line", ["see /work/train/s7/run.sh", "--out /tmp/gap/x", "the session-6 checkpoint", "Sessions 4"]
)
def test_the_doc_check_catches_what_it_should(line: str) -> None:
    assert MACHINE_PATH.search(line) or PAST_PERIOD.search(line)
