# Two commands on a fresh machine: `make run` and `make test`. Both create .venv if needed.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Named on the same pip line as the project so pip resolves the CPU build where a local wheel exists.
TORCH_SPEC ?= torch>=2.11,<2.14
STAMP := $(VENV)/.installed

.PHONY: venv run test test-slow lint bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH_SPEC)" -e ".[test]"
	touch $(STAMP)

run: $(STAMP)
	$(PY) recipes/htse_point.py $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(ARGS)

test-slow: $(STAMP)
	$(PY) -m pytest -m slow $(ARGS)

lint: $(STAMP)
	$(PY) -m pip install --quiet ruff
	$(PY) -m ruff check torchrl_htse tests benchmarks recipes
	$(PY) -m ruff format --check torchrl_htse tests benchmarks recipes

bench: $(STAMP)
	$(PY) benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) runs .pytest_cache
