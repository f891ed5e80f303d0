# Set-up and the main jobs. `make demo` and `make test` create the local venv on first use.
VENV ?= .venv
PY := $(VENV)/bin/python
# On this project's machines torch 2.13.0 is a CPU build already on disk; an unpinned
# torch would pull a multi-GB CUDA build.
TORCH ?= torch==2.13.0

.PHONY: demo reproduce test test-slow lint format bench-env multi-evader-filters clean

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

# Several evaders: the shipped one-evader PMC applied per evader against a PMC fitted (same
# schedule, zoo_configs/filters.yml) on as many 2-evader heuristic episodes, both scored on
# the same 2-evader test episodes (seeds apart from every other dataset's and Table 3's);
# about 20 CPU-minutes. Writes results/multi_evader_filters/*.json (the data stay in runs/).
ME := runs/multi_evader_filters
multi-evader-filters: $(VENV)/.installed
	$(PY) -m sb3_pmc.collect --policy heuristic --episodes 300 --seed 20000 --out $(ME)/heuristic2_train --env-kwargs n_evaders:2 --overwrite
	$(PY) -m sb3_pmc.collect --policy heuristic --episodes 100 --seed 30000 --out $(ME)/heuristic2_test --env-kwargs n_evaders:2 --overwrite
	$(PY) -m sb3_pmc.fit_filter --model pmc --data $(ME)/heuristic2_train --out $(ME)/pmc_heuristic2.pt --seed 0 --overwrite --no-progress
	$(PY) -m sb3_pmc.score_filter --filter pretrained/pmc_heuristic.pt --data $(ME)/heuristic2_test --by-evader --out results/multi_evader_filters/one_evader_pmc_per_evader.json --overwrite
	$(PY) -m sb3_pmc.score_filter --filter $(ME)/pmc_heuristic2.pt --data $(ME)/heuristic2_test --by-evader --out results/multi_evader_filters/pmc_fitted_on_2_evaders.json --overwrite

clean:
	rm -rf $(VENV) *.egg-info demo_output
