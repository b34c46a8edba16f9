# odoscope: every target bootstraps .venv itself (Python 3.11+, gcc and make are enough).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
JOBS ?= auto

.PHONY: demo test lint verilog bench docs clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/odoscope demo -o build/demo

test: $(STAMP)
	$(PY) -m pytest -n $(JOBS) -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

docs: $(STAMP)
	$(PY) -c 'from odoscope.host.format import format_markdown as f; print(f(), end="")' > docs/format.md

bench: $(STAMP)
	$(PY) bench/host_decode.py

clean:
	rm -rf build sim_build .pytest_cache
