# are-ref: the two commands of the README.
#   make demo   creates .venv, installs exactly the lock file, runs the main job on its built-in default
#   make test   creates .venv if needed, checks it against the lock, runs ruff, mypy, the layering check and the suite
#   make lock   re-resolves requirements.lock from pyproject.toml (after changing a dependency or to take new releases)
#
# torch is pinned here and only here; it is installed before anything else so that no dependency pulls an
# unpinned (multi-GB CUDA) build, and it is left out of the lock (the CPU build is a local wheel, +cpu).
TORCH_PIN := torch==2.13.0
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
LOCK := requirements.lock
STAMP := $(VENV)/.are-ref-installed
PIP := $(BIN)/python -m pip --disable-pip-version-check
EXTRAS := deep sweep dev plots

.PHONY: demo test lint typecheck bench clean lock check-lock

$(STAMP): $(LOCK) pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet $(TORCH_PIN)
	$(PIP) install --quiet --no-deps --require-hashes -r $(LOCK)
	$(PIP) install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python .ci/check_lock.py $(LOCK) $(TORCH_PIN)
	touch $(STAMP)

# Re-resolve the lock: every distribution of the full install (all extras), exact versions with hashes, for this
# platform and Python. Run it after changing a dependency in pyproject.toml, or to move to today's releases (then
# run make test). torch is held at TORCH_PIN (its CPU wheel) during the resolution and left out of the file.
lock: $(STAMP)
	echo '$(TORCH_PIN)+cpu' > $(VENV)/torch-constraint.txt
	$(BIN)/uv pip compile pyproject.toml $(addprefix --extra ,$(EXTRAS)) --generate-hashes --no-emit-package torch \
	  --find-links /opt/wheels -c $(VENV)/torch-constraint.txt --python-version 3.11 \
	  --python-platform x86_64-manylinux_2_28 --custom-compile-command 'make lock' -o $(LOCK)

# The venv against the lock: exact versions (pip freeze) and consistent dependencies (pip check).
check-lock: $(STAMP)
	$(BIN)/python .ci/check_lock.py $(LOCK) $(TORCH_PIN)

demo: $(STAMP)
	$(BIN)/are-ref demo --out runs/demo
	$(BIN)/are-ref check --quick --out runs/demo/audit
	$(BIN)/are-ref crossval --quick --out runs/demo/crossval
	@echo "reports: runs/demo/report.md, runs/demo/audit/audit.md, runs/demo/crossval/"

lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

test: check-lock lint typecheck oracles
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -n auto

bench: $(STAMP)
	$(BIN)/python -m benchmarks.bench_inner
	$(BIN)/python -m benchmarks.bench_tabular
	$(BIN)/python -m benchmarks.bench_deep --quick

clean:
	rm -rf $(VENV) $(ORACLES) runs .pytest_cache .mypy_cache .ruff_cache .hypothesis

# External oracles for tests/test_external_oracles.py and benchmarks/bench_are.py: sgamesolver in its own
# virtualenv (its sdist needs numpy at build time and Cython < 3, which a lock file cannot express; see
# shared/notes/external-oracles.md), pinned by the constraints file oracles.lock. make test builds it (about 45 s),
# so the suite compares with sgamesolver; run by hand, the tests skip, naming this target, when it is absent.
ORACLES := .venv-oracles

.PHONY: oracles
oracles: $(ORACLES)/.installed

$(ORACLES)/.installed: oracles.lock
	test -x $(ORACLES)/bin/python || $(PYTHON) -m venv $(ORACLES)
	$(ORACLES)/bin/python -m pip install --quiet --disable-pip-version-check -c oracles.lock numpy cython wheel setuptools
	$(ORACLES)/bin/python -m pip install --quiet --disable-pip-version-check -c oracles.lock --no-build-isolation \
	  sgamesolver
	touch $@

# The peer of benchmarks/bench_peer.py: BenchMARL's MADDPG, in its own virtualenv (.venv-peer) because installing
# it into .venv would change the set that make test checks against requirements.lock. peer.lock pins it with hashes
# (make peer-lock re-resolves it: the packages .venv also has held at requirements.lock's versions, torch at
# TORCH_PIN and left out, installed first so that torchvision cannot pull a CUDA build); the project itself goes in
# with --no-deps (editable). Not part of make test: tests/test_peer.py skips, naming this target, when it is absent.
PEER := .venv-peer
PEER_LOCK := peer.lock

.PHONY: peer peer-lock
peer: $(PEER)/.installed

$(PEER)/.installed: $(PEER_LOCK)
	test -x $(PEER)/bin/python || $(PYTHON) -m venv $(PEER)
	$(PEER)/bin/python -m pip install --quiet --disable-pip-version-check $(TORCH_PIN)
	$(PEER)/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --require-hashes -r $(PEER_LOCK)
	$(PEER)/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(PEER)/bin/python -m pip check --disable-pip-version-check
	touch $@

peer-lock: $(STAMP)
	echo '$(TORCH_PIN)+cpu' > $(VENV)/torch-constraint.txt
	sed -n 's/^\([A-Za-z0-9_.-]*==[^ ]*\).*/\1/p' $(LOCK) > $(VENV)/main-constraint.txt
	$(BIN)/uv pip compile pyproject.toml --extra peer --generate-hashes --no-emit-package torch \
	  --find-links /opt/wheels -c $(VENV)/torch-constraint.txt -c $(VENV)/main-constraint.txt --python-version 3.11 \
	  --python-platform x86_64-manylinux_2_28 --custom-compile-command 'make peer-lock' -o $(PEER_LOCK)
