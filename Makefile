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
# few cores, where threaded OpenBLAS spins (measured: 8 ms instead of 5 us for
# a 2x2 solve under load).
test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) -m pytest -q -p no:cacheprovider

# The ROS-free tests alone (no node, no rclpy.init): under a minute.
test-fast: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) -m pytest -q -p no:cacheprovider -m "not ros"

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
