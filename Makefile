# vole-mvs — `make help` lists the targets.
VENV ?= .venv
PY := $(VENV)/bin/python
VOLE := $(VENV)/bin/vole-mvs
SCENE ?= data/demo/scene
OUT ?= out/$(notdir $(patsubst %/,%,$(patsubst %/scene,%,$(SCENE))))
ARGS ?=

.PHONY: help setup demo-scene demo reconstruct test lint bench bench-quick bench-openmvs openmvs docker clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-14s %s\n", $$1, $$2}'

setup:  ## install colmap (apt), a venv with the package, and render the demo scene
	bash tools/setup.sh
	$(MAKE) demo-scene

demo-scene:  ## render the bundled default scene into data/demo (deterministic)
	@[ -f data/demo/scene/scene.json ] || $(PY) -m tools.render_scene --preset demo --out data/demo

demo: setup  ## set up, then reconstruct the demo scene into out/demo
	$(VOLE) reconstruct data/demo/scene --out out/demo $(ARGS)

reconstruct:  ## reconstruct SCENE=path into OUT (default out/<name>); ARGS passes options
	$(VOLE) reconstruct $(SCENE) --out $(OUT) $(ARGS)

# one worker per CPU (at most 4): a module's tests stay on one worker (its fixtures are made
# once) and the modules start in conftest's order, the slowest first
test:  ## run the test suite (real colmap on rendered scenes)
	$(PY) -m pytest -q -n logical --maxprocesses 4 --dist loadfile --no-loadscope-reorder

lint:  ## ruff
	$(VENV)/bin/ruff check vole_mvs tools tests benchmarks

bench:  ## the standard benchmark suite; rewrites the tables in benchmarks/README.md
	$(PY) -m benchmarks.run --suite standard

bench-quick:  ## a 5-minute subset of the benchmarks
	$(PY) -m benchmarks.run --suite quick

openmvs:  ## build the optional OpenMVS tools into ~/.cache/vole-mvs/openmvs (reused; ~8 min)
	bash tools/build_openmvs.sh

bench-openmvs:  ## the OpenMVS chain vs built-in vs COLMAP+Poisson benchmark (needs make openmvs)
	$(PY) -m benchmarks.run --suite openmvs

docker:  ## build the Docker image vole-mvs (needs a Docker engine)
	docker build -f docker/Dockerfile -t vole-mvs .

clean:  ## remove outputs (not the venv)
	rm -rf out data/demo
