# Every target that needs Python runs `setup` first, so each works alone on a fresh clone.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# torch==2.13.0 (CPU build) lies on this machine's disk; pip finds it there.
export PIP_FIND_LINKS ?= /opt/wheels
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: setup test test-blas-kernel demo bench figures lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	@touch $(STAMP)

test: setup
	$(BIN)/python -m pytest -q

# CI runs this after `make test`: the calibration and primordial tests under a second OpenBLAS
# kernel, so a tolerance that holds on one CPU's rounding only fails here first.
test-blas-kernel: setup
	bash .ci/blas-kernel

demo: setup
	MPLBACKEND=Agg $(BIN)/python -m demos.main

bench: setup
	$(BIN)/python benchmarks/calibration_accuracy.py

# The results the docs quote that take minutes, each saved to benchmarks/results/NAME.json with
# its provenance, then the figures check (docs/figures.md: what each step costs). FULL=1 adds
# the long ones: primordial_puma (the bench extra; 15-40 min) and the GUI frame rate (Xvfb; a
# quiet machine, or it measures the other jobs).
figures: setup
	nice $(BIN)/python benchmarks/calibration_accuracy.py
	nice $(BIN)/python benchmarks/insitu.py
	MPLBACKEND=Agg nice $(BIN)/python -m demos.calibrate_wrist --out out/wrist
	cp out/wrist/report.json benchmarks/results/calibrate_wrist.json
ifdef FULL
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[bench]"
	nice $(BIN)/python -m benchmarks.primordial_puma
	nice $(BIN)/python benchmarks/gui_frame_rate.py --repeats 3
endif
	$(BIN)/python -m pytest -q tests/test_doc_figures.py

lint: setup
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
