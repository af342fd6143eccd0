# kp_promp: `make demo` runs the end-to-end demo, `make test` the test suite.
# Both create .venv first if needed (tools/bootstrap.sh; idempotent, pinned versions).
VENV := .venv
PY := $(VENV)/bin/python
# pytest-xdist workers; each takes a ROS domain of its own (test/conftest.py)
WORKERS ?= 2

.PHONY: setup test demo bench clean

setup:
	@tools/bootstrap.sh

test: setup
	$(PY) -m pytest -q -n $(WORKERS) --dist loadscope --no-loadscope-reorder --durations=15 test

demo: setup
	$(PY) -m kp_promp.ros.demo --out out/demo

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf build install log out .pytest_cache
