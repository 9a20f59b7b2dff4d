# Two entry points, each bootstrapping the pinned virtual environments by itself:
#   make demo   generate a small demo dataset with render_configs/default.yaml into demo_output/
#   make test   run the test suite on Blender 5.0 and on Blender 4.5 LTS side by side (what CI runs)
# and: make addon (the Blender extension zip in dist/), make bench.
PYTHON ?= python3.11
VENV := .venv
VENV45 := .venv-blender45
STAMP := $(VENV)/.installed
STAMP45 := $(VENV45)/.installed
TEST_TMP ?= $(or $(TMPDIR),/tmp)/binsynth-tests-$(shell id -u)

.PHONY: setup demo test test50 test45 addon bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip==24.3.1
	$(VENV)/bin/pip install --quiet -e '.[test,blender50]'
	touch $(STAMP)

$(STAMP45): pyproject.toml
	$(PYTHON) -m venv $(VENV45)
	$(VENV45)/bin/pip install --quiet --upgrade pip==24.3.1
	$(VENV45)/bin/pip install --quiet -e '.[test,blender45]'
	touch $(STAMP45)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/python -m generator generate --config render_configs/default.yaml --out demo_output --overwrite

# Both wheels' suites at once: most of a test is one busy core (Bullet, numpy, process start-up),
# so two suites share two cores well. Each has its own pytest folder, so neither cleans the other's.
# The environments are built one after the other: both editable installs write into this folder.
test: $(STAMP) $(STAMP45)
	$(MAKE) --no-print-directory --jobs=2 --output-sync=target test50 test45

# The tests marked pure use no Blender (tests/test_architecture.py checks it), and those marked one_wheel
# check what no Blender version changes: one run of them is enough. Most run with the 5.0 suite; the
# superquadric fits (pure, a third of the pure tests' time) with the 4.5 one, so the suites take about as long.
PURE_ON_45 := tests/test_superquadrics.py

test50: $(STAMP)
	$(VENV)/bin/python -m pytest --basetemp=$(TEST_TMP)-blender50 --ignore=$(PURE_ON_45)

test45: $(STAMP45)
	$(VENV45)/bin/python -m pytest --basetemp=$(TEST_TMP)-blender45 -m "not pure and not one_wheel" --ignore=$(PURE_ON_45)
	$(VENV45)/bin/python -m pytest --basetemp=$(TEST_TMP)-blender45-pure $(PURE_ON_45)

addon: $(STAMP)
	$(VENV)/bin/python scripts/build_extension.py

bench: $(STAMP)
	$(VENV)/bin/python bench/bench_generate.py

# BlenderProc 2.8's bin recipe on the pip bpy 4.2, for issue 30's per-view ratio: its own environment,
# which no test and no CI job uses.
.PHONY: bench-blenderproc
.venv-blenderproc/.installed: bench/requirements-blenderproc.txt
	$(PYTHON) -m venv .venv-blenderproc
	.venv-blenderproc/bin/pip install --quiet --upgrade pip==24.3.1
	.venv-blenderproc/bin/pip install --quiet -r bench/requirements-blenderproc.txt
	touch $@

bench-blenderproc: .venv-blenderproc/.installed
	.venv-blenderproc/bin/python bench/bench_blenderproc.py

clean:
	rm -rf $(VENV) $(VENV45) demo_output dist
