# `make demo` and `make test` each bootstrap .venv from requirements.txt when missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m lqgame_ros.demo

# One BLAS thread per process: the ROS tests run several numpy processes on
# few cores, where threaded OpenBLAS spins under load (milliseconds instead of
# microseconds for a 2x2 solve). numba's compiled kernels are cached in one directory
# shared by every test process (the first compile takes tens of seconds of CPU; a CI
# job can keep the directory between jobs). Bytecode is written even where the environment
# says PYTHONDONTWRITEBYTECODE (as some container images do): without it every test process
# and every interpreter a test starts compiles the package and the tests again (a few seconds
# of CPU each). Both print their 10 slowest tests.
NUMBA_CACHE_DIR ?= $(CURDIR)/.cache/numba
TEST_ENV := OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 NUMBA_CACHE_DIR=$(NUMBA_CACHE_DIR) \
	PYTHONDONTWRITEBYTECODE=

# The whole suite in TEST_JOBS processes (pytest-xdist, a test file to a process): the ROS
# tests wait on their node processes much of the time, so 3 keep 2 cores busy (the paced
# runs' tests hold a player late under that load and check the run as played);
# `make test TEST_JOBS=0` runs it in this process.
TEST_JOBS ?= 3
test: $(STAMP)
	$(TEST_ENV) $(PY) -m pytest -q -p no:cacheprovider --durations=10 -n $(TEST_JOBS) --dist loadfile

# The ROS-free tests alone (no node, no rclpy.init), CPU-bound: a process per core.
TEST_FAST_JOBS ?= 2
test-fast: $(STAMP)
	$(TEST_ENV) $(PY) -m pytest -q -p no:cacheprovider --durations=10 -n $(TEST_FAST_JOBS) -m "not ros"

# Optional bench-only dependencies (QuantEcon for the nnash comparison), never in requirements.txt.
BENCH_STAMP := $(VENV)/.bench-installed

$(BENCH_STAMP): requirements-bench.txt $(STAMP)
	$(PY) -m pip install --quiet -r requirements-bench.txt
	touch $(BENCH_STAMP)

# Every section (core and ROS 2); writes bench/results.md and bench/results.json.
# `make bench BENCH_ARGS='--quick'` or `BENCH_ARGS='--only lockstep recorder'` for part of it.
bench: $(STAMP) $(BENCH_STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) -m lqgame_ros.benchmarks $(BENCH_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
