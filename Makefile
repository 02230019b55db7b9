# are-ref: the two commands of the README.
#   make demo   creates .venv, installs, runs the main job on its built-in default
#   make test   creates .venv if needed, runs ruff, mypy and the whole test suite
#
# torch is pinned here and only here; it is installed before anything else so that no dependency pulls an
# unpinned (multi-GB CUDA) build.
TORCH_PIN := torch==2.13.0
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.are-ref-installed

.PHONY: demo test lint typecheck bench clean

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check $(TORCH_PIN)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[deep,sweep,dev,plots]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/are-ref demo --out runs/demo
	$(BIN)/are-ref check --quick --out runs/demo/audit
	$(BIN)/are-ref crossval --quick --out runs/demo/crossval
	@echo "reports: runs/demo/report.md, runs/demo/audit/audit.md, runs/demo/crossval/"

lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

test: lint typecheck
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -n auto

bench: $(STAMP)
	$(BIN)/python -m benchmarks.bench_inner
	$(BIN)/python -m benchmarks.bench_tabular
	$(BIN)/python -m benchmarks.bench_deep --quick

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache .hypothesis
