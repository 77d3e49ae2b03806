# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Test processes (pytest-xdist) and kernel-compiling processes (tiltquad warmup).
JOBS ?= 2

.PHONY: demo test test-portable bench clean

# The tested versions (constraints.txt); `pip install .` alone takes pyproject's ranges.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/tiltquad demo --out out

# The first run on a machine compiles the flight kernels (in JOBS processes), later runs load
# them from numba's cache.
test: $(STAMP)
	$(BIN)/tiltquad warmup --jobs $(JOBS)
	$(BIN)/python -m pytest -q -n $(JOBS)

# The suite with numba compiling for a generic x86-64 CPU (other SIMD and FMA code paths, as on
# another machine), in a kernel cache of its own.
test-portable: $(STAMP)
	NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$(CURDIR)/.numba-generic $(BIN)/tiltquad warmup --jobs $(JOBS)
	NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$(CURDIR)/.numba-generic $(BIN)/python -m pytest -q -n $(JOBS)

bench: $(STAMP)
	$(BIN)/python scripts/bench.py

clean:
	rm -rf $(VENV) out build *.egg-info .numba-generic
