# Two commands on a fresh machine: `make run` and `make test`. Both create .venv if needed.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Named on the same pip line as the project so pip resolves the CPU build where a local wheel exists.
TORCH_SPEC ?= torch>=2.11,<2.14
STAMP := $(VENV)/.installed
# The main job: the HTSE recipe on POINT once it has landed, the environment tour until then.
RECIPE ?= $(if $(wildcard recipes/htse_point.py),recipes/htse_point.py,recipes/envs_demo.py)

.PHONY: venv run test test-slow lint bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH_SPEC)" -e ".[test]"
	touch $(STAMP)

run: $(STAMP)
	$(PY) $(RECIPE) $(ARGS)

# One pytest-xdist worker per usable core (at most 4: each holds its own torch), the ten slowest tests printed.
TEST_WORKERS ?= $(shell $(PYTHON) -c "import os; print(min(4, len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count() or 1))")

test: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup --durations=10 $(ARGS)

test-slow: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup --durations=10 -m slow $(ARGS)

lint: $(STAMP)
	$(PY) -m pip install --quiet "ruff==0.17.8"
	$(PY) -m ruff check torchrl_htse tests benchmarks recipes examples
	$(PY) -m ruff format --check torchrl_htse tests benchmarks recipes examples

bench: $(STAMP)
	for b in env_throughput locomotion_speed population_throughput collection_speed evaluation_speed ppo_speed dpp_speed embedding_speed novelty_coverage fresh_agents study_throughput ray_collection; do \
		$(PY) benchmarks/$$b.py || exit 1; done
	@echo "(the method comparison takes hours: python benchmarks/compare.py --env point --seeds 5)"

clean:
	rm -rf $(VENV) runs .pytest_cache
