# The two commands of the README: `make demo` and `make test`. Each runs the set-up first
# (idempotent: about a second when nothing changed).
VENV   := .venv
PY     := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test bench lock colcon-check clean

setup:
	@tools/setup.sh

demo: setup
	@$(PY) -m gravsnake_control.demo

test: setup
	@$(PY) -m pytest $(PYTEST_ARGS)

bench: setup
	@$(PY) bench/run_all.py

# Re-pin requirements.lock from what is installed (after changing requirements.in).
lock:
	@$(PY) -m pip install --quiet -r requirements.in
	@$(PY) tools/lock.py > requirements.lock

clean:
	rm -rf build install log .pytest_cache
