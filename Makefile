# The README's commands. `make test` and `make demo` do all set-up on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed

.PHONY: install test lint typecheck unit demo example-report clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first: the pinned CPU build on local disk; an unpinned torch would pull a CUDA build.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -c "import torch" 2>/dev/null || $(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check mapcheck tests benchmarks tools

typecheck: $(STAMP)
	$(VENV)/bin/mypy mapcheck

unit: $(STAMP)
	$(VENV)/bin/pytest

test: lint typecheck unit

# The embedded default: simulate a town, a stale map and drives, validate, compare with the truth.
demo: $(STAMP)
	$(VENV)/bin/mapcheck demo --out reports/demo

# The committed example report (reports/example/) is regenerated from the demo, never edited by hand.
example-report: $(STAMP)
	$(VENV)/bin/mapcheck demo --out reports/example --work build/demo-work

clean:
	rm -rf $(VENV) build *.egg-info
