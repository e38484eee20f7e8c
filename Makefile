# nerfpose: `make dataset` builds the default dataset, `make test` runs the test suite.
# Both create .venv (Python 3.11) and install the pinned stack first when it is missing
# or pyproject.toml changed.

PYTHON_311 ?= python3.11
VENV      := .venv
PY        := $(VENV)/bin/python
STAMP     := $(VENV)/.installed
MANIFEST  ?= manifests/default.yaml
OUT       ?=
# farm jobs at once; unset: 2 for `make dataset` (two Blender processes on 2 cores, the README's
# measured build), 1 for `make experiment`
WORKERS   ?=
PYTEST_ARGS ?=
# pytest-xdist processes for `make test`; each test file stays on one (module fixtures), handed out
# longest first (tests/conftest.py's FILE_SECONDS)
TEST_WORKERS ?= 2
EXPERIMENT ?= manifests/experiment.yaml
EXPERIMENT_OUT ?= build/experiment

.PHONY: venv dataset smoke test bench experiment clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON_311) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[blender,train,dist,dev]"
	@touch $(STAMP)

dataset: $(STAMP)
	$(VENV)/bin/nerfpose dataset build $(MANIFEST) $(if $(OUT),--out $(OUT)) --workers $(or $(WORKERS),2)

smoke: $(STAMP)
	$(VENV)/bin/nerfpose dataset build manifests/smoke.yaml

experiment: $(STAMP)
	$(VENV)/bin/nerfpose experiment $(EXPERIMENT) --out $(EXPERIMENT_OUT) --workers $(or $(WORKERS),1)

test: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

bench: $(STAMP)
	$(PY) benchmarks/capture_speed.py
	$(PY) benchmarks/render_quality.py
	$(PY) benchmarks/farm.py
	$(PY) -m nerfpose.eval.bench
	$(PY) benchmarks/scene_speed.py
	@if [ -f build/default/dataset.json ]; then $(PY) benchmarks/nerf.py --dataset build/default; \
	else echo "benchmarks/nerf.py skipped: run 'make dataset' first (it trains on build/default)"; fi
	@if [ -f build/default/dataset.json ]; then $(PY) benchmarks/pose.py --dataset build/default; \
	else echo "benchmarks/pose.py skipped: run 'make dataset' first (it estimates poses on build/default)"; fi

clean:
	rm -rf build benchmarks/out
