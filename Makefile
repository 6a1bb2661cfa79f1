# make demo: the paper's example end to end.  make test: the default test suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# One BLAS/OpenMP thread: the NLPs here are sparse and spinning BLAS threads only cost time.
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1
export MPLBACKEND ?= Agg

.PHONY: demo demo-rti2 demo-ipopt test test-slow install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,control]'
	touch $(STAMP)

install: $(STAMP)

# The paper's scenario (N = 1750, delta = 0.01 s, 25 s on the real arm) in real time: one SQP iteration per
# step, each QP solved by the project's compiled Riccati interior point (about 20 s; closed-loop cost 0.2 %
# above IPOPT's). demo-rti2: two iterations per step (about 28 s; 0.29 % below, no fallbacks).
# demo-ipopt: the paper's solver (about 25 minutes).
demo: $(STAMP)
	$(BIN)/passivempc robot --solver sqp-ipm-rti --out results/robot

demo-rti2: $(STAMP)
	$(BIN)/passivempc robot --solver sqp-ipm-rti2 --out results/robot-rti2

demo-ipopt: $(STAMP)
	$(BIN)/passivempc robot --solver ipopt --out results/robot-ipopt

test: $(STAMP)
	$(BIN)/python -m pytest

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

clean:
	rm -rf $(VENV) results

# The documentation site (MkDocs + Material + mkdocstrings; the tutorials' code runs during the build, so
# an API change that breaks one fails it). docs-check opens built pages in headless Chromium
# (Debian: apt-get install -y chromium) and checks that the equations were typeset and the images load.
.PHONY: docs docs-check
docs: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[docs]'
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

docs-check: docs
	$(BIN)/python docs/tools/check_site.py site
