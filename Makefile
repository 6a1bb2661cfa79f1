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

.PHONY: demo demo-ipopt test test-slow install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,control]'
	touch $(STAMP)

install: $(STAMP)

# The paper's scenario (N = 1750, delta = 0.01 s, 25 s on the real arm) with two SQP iterations per step and
# the project's compiled Riccati interior-point QP solver (about 80 s; within 0.5 % of IPOPT's closed-loop
# cost). demo-ipopt: the paper's solver (about 25 minutes).
demo: $(STAMP)
	$(BIN)/passivempc robot --solver sqp-ipm-rti2 --out results/robot

demo-ipopt: $(STAMP)
	$(BIN)/passivempc robot --solver ipopt --out results/robot-ipopt

test: $(STAMP)
	$(BIN)/python -m pytest

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

clean:
	rm -rf $(VENV) results
