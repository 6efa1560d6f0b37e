# Quick start: `make demo` runs one fake goal-reaching episode, `make test` runs the test suite.
# Both install whatever is missing first (system packages, .venv, CPU torch, deri itself).
VENV ?= .venv
STAMP := $(VENV)/.deri-setup
export MUJOCO_GL ?= egl

.PHONY: demo test bench setup clean

demo: $(STAMP)
	$(VENV)/bin/deri run --fake

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -n auto --dist loadgroup

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/sim_speed.py

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
	touch $(STAMP)

clean:
	rm -rf $(VENV) runs .pytest_cache
