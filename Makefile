# Two entry points, each bootstrapping the pinned virtual environment in .venv by itself:
#   make demo   generate a small demo dataset with render_configs/default.yaml into demo_output/
#   make test   run the test suite (what CI runs)
PYTHON ?= python3.11
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip==24.3.1
	$(VENV)/bin/pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/python -m generator generate --config render_configs/default.yaml --out demo_output --overwrite

test: $(STAMP)
	$(VENV)/bin/python -m pytest

bench: $(STAMP)
	$(VENV)/bin/python bench/bench_generate.py

clean:
	rm -rf $(VENV) demo_output
