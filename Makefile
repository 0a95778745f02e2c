# cupflow: `make` prints this help.  `make install test` and `make install demo`
# are the README's two commands.

SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
CUPFLOW := $(BIN)/cupflow
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
APT_PACKAGES := freefem++ libfreefem++ libfreefem++-dev libmumps-seq-dev libopenblas0-pthread \
	libglu1-mesa libxcursor1 libxinerama1 libxft2 libxrender1 python3-venv
JOBS ?= $(shell nproc)
OUT ?= results

.PHONY: help install system-deps venv test test-all lint demo paper-sample paper-two-stage paper-best paper-check paper-rigid paper-soft envelopes pulls figures benchmarks clean

help:  ## show this help
	@grep -hE '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | expand -t 16

install: system-deps venv  ## install FreeFEM (apt) and cupflow with its dev tools (pip, in .venv)

system-deps:  ## apt packages: FreeFEM, its plugins, OpenBLAS, gmsh's runtime libraries
	$(SUDO) apt-get update -qq
	DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $(APT_PACKAGES)

venv:  ## the Python environment in .venv with cupflow installed (editable) and the dev extras
	[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'

test:  ## the default test suite (real FreeFEM on coarse meshes, < 10 min), one pytest worker a core
	$(BIN)/python -m pytest -q -n $(JOBS)

test-all:  ## every test, the slow ones too
	$(BIN)/python -m pytest -q -n $(JOBS) -m ''

lint:  ## ruff and mypy
	$(BIN)/ruff check cupflow tests benchmarks
	$(BIN)/ruff format --check cupflow tests benchmarks
	$(BIN)/mypy cupflow

# `|| [ $$? -eq 3 ]`: a sweep that finished with failed cases (exit 3) stored them with their
# reasons; the targets go on to rank and plot what is there.
OK3 := || [ $$? -eq 3 ]

demo:  ## a small default job: check the install, design1's large-deformation answer, a 6-design screening ranked
	$(CUPFLOW) doctor
	$(CUPFLOW) solve --preset design1 --loads 2,9,16
	mkdir -p $(OUT)
	$(CUPFLOW) sweep workflows/paper.toml -o $(OUT)/demo.h5 --sample 6 --seed 1 --fidelity linear --mesh-size 1.0 \
	  -j $(JOBS) $(OK3)
	$(CUPFLOW) rank $(OUT)/demo.h5 --load 16 --top 5

paper-sample:  ## 24-design stratified sample, linear on a uniform 1 mm screening mesh; top 3 on soft; ranking, plots
	mkdir -p $(OUT)
	$(CUPFLOW) sweep workflows/paper.toml -o $(OUT)/paper-sample.h5 --sample 24 --seed 0 --fidelity linear --mesh-size 1.0 \
	  -j $(JOBS) $(OK3)
	$(CUPFLOW) sweep workflows/paper.toml -o $(OUT)/paper-sample-soft.h5 --substrate soft --fidelity linear \
	  --mesh-size 1.0 --best-of $(OUT)/paper-sample.h5 --best 3 -j $(JOBS) $(OK3)
	$(CUPFLOW) rank $(OUT)/paper-sample.h5 --load 16 --top 10
	$(CUPFLOW) trends $(OUT)/paper-sample.h5
	$(CUPFLOW) plot parallel $(OUT)/paper-sample.h5 -o $(OUT)/paper-sample-parallel.png
	$(CUPFLOW) plot loads $(OUT)/paper-sample.h5 --top 3 -o $(OUT)/paper-sample-loads.png
	$(CUPFLOW) plot substrates $(OUT)/paper-sample.h5 $(OUT)/paper-sample-soft.h5 -o $(OUT)/paper-sample-substrates.png

paper-two-stage:  ## all 1008 designs screened (about 20 min), then the top 20 + 48 stratified at the hyperelastic fidelity on 2/1/0.5 mm (about 40 min); agreement
	mkdir -p $(OUT)
	$(CUPFLOW) sweep workflows/paper.toml -o $(OUT)/paper-two-stage.h5 --refine-top 20 --agreement-sample 48 \
	  --refine-sizes 2:1:0.5 -j $(JOBS) --timeout 1800 $(OK3)
	$(CUPFLOW) results agreement $(OUT)/paper-two-stage.h5
	$(CUPFLOW) rank $(OUT)/paper-two-stage.h5 --load 16 --top 10 --fidelity hyperelastic

paper-best:  ## the designer's study: all 1008 designs screened, the best 150 shortlisted (hyperelastic, 2 mm), their best 12 at production
	mkdir -p $(OUT)
	$(CUPFLOW) sweep workflows/paper.toml -o $(OUT)/paper-best.h5 -j $(JOBS) --timeout 3600 $(OK3)
	$(CUPFLOW) rank $(OUT)/paper-best.h5 --load 16 --top 10 --fidelity hyperelastic

paper-check:  ## the designer's study checked: every design at the shortlist's fidelity (about 32 min), its best 24 at production (about 54 min), the stages' depths
	mkdir -p $(OUT)
	[ -f $(OUT)/check-screen.h5 ] || $(BIN)/python benchmarks/screening_sweep.py --results $(OUT)/check-screen.h5
	$(CUPFLOW) sweep workflows/paper.toml --fidelity hyperelastic --mesh-size 2 -o $(OUT)/check-ref.h5 -j $(JOBS) $(OK3)
	$(CUPFLOW) sweep workflows/paper.toml --fidelity hyperelastic --best-of $(OUT)/check-ref.h5 --best 24 \
	  -o $(OUT)/check-prod24.h5 -j $(JOBS) --timeout 3600 $(OK3)
	rm -f $(OUT)/check-replay.h5 $(OUT)/check-replay.h5.journal.jsonl
	PYTHONPATH=. $(BIN)/python benchmarks/designers_study.py --screening $(OUT)/check-screen.h5 \
	  --reference $(OUT)/check-ref.h5 --production $(OUT)/check-prod24.h5 --replay $(OUT)/check-replay.h5

paper-rigid:  ## all 1008 designs x 2, 9, 16 kPa, rigid, linear at the production mesh (about 12-15 h, under 2 GB a worker)
	mkdir -p $(OUT)
	$(CUPFLOW) sweep workflows/paper.toml -o $(OUT)/paper-rigid.h5 --fidelity linear -j $(JOBS) --timeout 1800 $(OK3)
	$(CUPFLOW) rank $(OUT)/paper-rigid.h5 --load 16 --top 10
	$(CUPFLOW) trends $(OUT)/paper-rigid.h5

paper-soft:  ## the top 10 designs of paper-rigid on the soft substrate (the same linear production mesh)
	mkdir -p $(OUT)
	$(CUPFLOW) sweep workflows/paper.toml --substrate soft -o $(OUT)/paper-soft.h5 --best-of $(OUT)/paper-rigid.h5 \
	  --best 10 --fidelity linear -j $(JOBS) --timeout 3600 $(OK3)
	$(CUPFLOW) rank $(OUT)/paper-soft.h5 --load 16 --top 10

envelopes:  ## design1's ballooning envelope on both substrates (hyperelastic, uniform 2 mm), figures in docs/img
	$(CUPFLOW) envelope --preset design1 --mesh-size 2 --plot docs/img/envelope_design1_rigid.png --dpi 110
	$(CUPFLOW) envelope --preset design1 --mesh-size 2 --substrate soft --plot docs/img/envelope_design1_soft.png --dpi 110

pulls:  ## design1 at 16 kPa pulled off, normal and shear, rigid and soft (mu 10); the study's best pressed on (mu 0.5); figures in docs/img
	$(CUPFLOW) pull --preset design1 --mesh-size 2 --load 16 --mu 10 --direction normal --plot docs/img/pull_design1_normal.png --dpi 110
	$(CUPFLOW) pull --preset design1 --mesh-size 2 --load 16 --mu 10 --direction shear --plot docs/img/pull_design1_shear.png --dpi 110
	$(CUPFLOW) pull --preset design1 --mesh-size 2 --load 16 --mu 10 --direction normal --substrate soft --plot docs/img/pull_design1_soft_normal.png --dpi 110
	$(CUPFLOW) pull --preset design1 --mesh-size 2 --load 16 --mu 10 --direction shear --substrate soft --plot docs/img/pull_design1_soft_shear.png --dpi 110
	$(CUPFLOW) pull --R 2.5 --W 1.3 --H1 1 --H2 3 --H3 2 --H4 1 --mesh-size 2 --load 16 --mu 0.5 --press 0.5 --direction normal --plot docs/img/pull_best_pressed_normal.png --dpi 110

figures:  ## the plots of the stored studies
	$(CUPFLOW) plot parallel $(OUT)/paper-rigid.h5 -o $(OUT)/paper-rigid-parallel.png
	$(CUPFLOW) plot loads $(OUT)/paper-rigid.h5 --designs design1,design2,design3 -o $(OUT)/paper-rigid-loads.png
	if [ -f $(OUT)/paper-soft.h5 ]; then $(CUPFLOW) plot substrates $(OUT)/paper-rigid.h5 $(OUT)/paper-soft.h5 \
	  -o $(OUT)/paper-substrates.png; else echo "no $(OUT)/paper-soft.h5: substrates plot skipped"; fi

benchmarks:  ## speed and error figures (minutes)
	$(BIN)/python benchmarks/solve_one.py
	$(BIN)/python benchmarks/solvers.py

clean:  ## remove build products and results
	rm -rf build dist *.egg-info $(OUT) .pytest_cache .mypy_cache .ruff_cache
