# Set-up and the main jobs. `make demo` and `make test` create the local venv on first use.
VENV ?= .venv
PY := $(VENV)/bin/python
# On this project's machines torch 2.13.0 is a CPU build already on disk; an unpinned
# torch would pull a multi-GB CUDA build.
TORCH ?= torch==2.13.0

.PHONY: demo reproduce test test-slow lint format bench-env clean

$(VENV)/.installed: setup.cfg pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[test]"
	touch $@

demo: $(VENV)/.installed
	$(PY) -m sb3_pmc.demo

# Table 3 end to end (hours at BUDGET=1; BUDGET=0.01 is a few minutes)
BUDGET ?= 1
reproduce: $(VENV)/.installed
	$(PY) -m sb3_pmc.reproduce --budget $(BUDGET)

test: $(VENV)/.installed
	$(PY) -m pytest -q

test-slow: $(VENV)/.installed
	$(PY) -m pytest -q -m slow

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(VENV)/.installed
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench-env: $(VENV)/.installed
	$(PY) -m sb3_pmc.bench env

clean:
	rm -rf $(VENV) *.egg-info demo_output
