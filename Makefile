# The two commands of the README: `make demo` and `make test`. Each runs the set-up first
# (tools/setup.sh: idempotent, well under a second when nothing changed).
VENV   := .venv
PY     := $(VENV)/bin/python
PYTEST_ARGS ?=
DEMO_ARGS ?=
BENCH_ARGS ?=

.PHONY: setup demo test bench lock colcon-check clean

setup:
	@tools/setup.sh

demo: setup
	@$(PY) -m gravsnake_control.app.demo $(DEMO_ARGS)

# Two pytest-xdist workers (test/conftest.py): the ROS process tests one at a time on one, the
# other modules at idle priority on whichever worker is free.
test: setup
	@$(PY) -m pytest -n 2 --dist loadgroup $(PYTEST_ARGS)

# Every bench/bench_*.py, then a summary table; fails if any missed its target.
bench: setup
	@$(PY) bench/run_all.py $(BENCH_ARGS)

# The documented colcon build of both packages in a scratch workspace, every file compiled anew
# (make test reuses the interfaces' C++ that setup compiled: test/test_workspace.py), and its controller.
colcon-check: setup
	@GRAVSNAKE_COLCON_FROM_SCRATCH=1 $(PY) -m pytest -s test/test_workspace.py -k colcon $(PYTEST_ARGS)

# Re-pin requirements.lock from what is installed (after changing requirements.in).
lock:
	@$(PY) -m pip install --quiet -r requirements.in
	@$(PY) tools/lock.py > requirements.lock.tmp && mv requirements.lock.tmp requirements.lock

clean:
	rm -rf build install log .pytest_cache
