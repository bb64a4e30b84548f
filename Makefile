# kneecosim: `make run` runs the main job, `make test` the test suite. Both set everything up.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FMU_DIR := build/fmus

# Every matrix in kneecosim is small (at most a few dozen rows), where OpenBLAS's worker threads only spin; with a
# process per core (pytest-xdist, the batch's workers) they oversubscribe the cores: one of the suite's numerical
# tests took 39 s with them and 10 s without on this 2-core machine under load.
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: run test check setup fmus lint bench clean actuator osl notebooks

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Reinstall only when the project's metadata changes; the package is editable, so code edits need none.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# The FMU build caches by a hash of its inputs, but computing that hash builds the models' CasADi expressions (about
# 1.5 s). So the build is asked only when a source file is newer than its last run, or an FMU is missing: an
# unchanged checkout starts its job at once.
FMU_STAMP := $(FMU_DIR)/.built
FMU_SOURCES := models fmus cosim kneecosim tuner pyproject.toml
fmus: setup
	@if [ ! -f $(FMU_STAMP) ] || [ ! -f $(FMU_DIR)/walker.fmu ] || [ ! -f $(FMU_DIR)/walker_feet.fmu ] || \
		[ ! -f $(FMU_DIR)/actuator.fmu ] || [ -n "$$(find $(FMU_SOURCES) -newer $(FMU_STAMP) \
		\( -name '*.py' -o -name '*.c' -o -name '*.h' -o -name '*.osim' -o -name '*.toml' \) -print -quit)" ]; then \
		$(BIN)/kneecosim build --out $(FMU_DIR) && touch $(FMU_STAMP); fi

POLICY := build/policy.json
STUDY := results/study
MODEL_FMUS := $(FMU_DIR)/walker.fmu $(FMU_DIR)/actuator.fmu

# The training session on the training subject (models/subjects/transfer.toml): redone only when an
# FMU changed (the build leaves an unchanged FMU untouched).
$(POLICY): fmus
	@if [ ! -f $@ ] || [ -n "$$(find $(MODEL_FMUS) -newer $@ 2>/dev/null)" ]; then \
		$(BIN)/kneecosim train-policy --out $@; fi

# The paper's 30-trial study. A batch folder made with other FMUs or another policy is set aside
# (renamed, never deleted); an unfinished one with the same inputs resumes.
run: fmus $(POLICY)
	@if [ -f $(STUDY)/config.json ] && [ -n "$$(find $(MODEL_FMUS) $(POLICY) -newer $(STUDY)/config.json)" ]; then \
		mv $(STUDY) $(STUDY).old-$$(date +%Y%m%d-%H%M%S); fi
	$(BIN)/kneecosim batch --trials 30 --policy $(POLICY) --out $(STUDY)
	$(BIN)/kneecosim report $(STUDY)

# The actuator alone over a normative gait (the main job before the study existed).
actuator: fmus
	$(BIN)/kneecosim run --fmus $(FMU_DIR) --out results/actuator

# The notebooks (notebooks/*.ipynb, stored without outputs) executed with their stored parameters into HTML pages
# with their figures, results/notebooks/<name>.html (a failing notebook writes none, and the target fails). The
# co-adaptation notebook runs the human mode and a small comparison unless their folders exist (about a minute);
# the tuning notebook reads the study's batch folder (`make run`, or `make notebooks STUDY=DIR`) and is skipped
# while there is none.
NOTEBOOK_OUT := results/notebooks
RENDER := $(BIN)/python -m kneecosim.tools.render_notebooks --out $(NOTEBOOK_OUT) --timeout 900
notebooks: fmus $(POLICY)
	$(RENDER) notebooks/actuator_saturation.ipynb notebooks/co_adaptation.ipynb
	@if [ -f $(STUDY)/summary.parquet ]; then \
		echo "$(RENDER) -p BATCH_DIR=$(STUDY) notebooks/tuning_results.ipynb"; \
		$(RENDER) -p BATCH_DIR=$(STUDY) notebooks/tuning_results.ipynb; \
	else echo "notebooks/tuning_results.ipynb: skipped, no batch folder $(STUDY) (make run)"; fi

# Two passes: the unit and integration suite on every core (pytest-xdist, a test file per worker at a time), then
# the real-time tests alone, because they are paced to the wall clock and a busy core would make them miss their
# deadlines. The acceptance tier (seed sweeps, statistical claims, long walks, comparisons, notebook runs) is
# left to `make check`.
# The suite runs a process per core already: a report's second process for its figures (kneecosim/report_figures.py)
# would find no idle core and only add its start (about 0.45 s of a core per report, some twenty reports a run).
test check: export KNEECOSIM_FIGURE_PROCESS = 0
test: fmus osl
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n auto --dist loadfile -m "not realtime and not acceptance"
	$(BIN)/python -m pytest -m "realtime and not acceptance"

# What CI runs: `make test`, then the acceptance tier on every core (none of its tests is paced to the wall clock).
# The acceptance tier likewise: its paced tests (a whole trial on the OSL bench) alone, after the rest in parallel.
check: test
	$(BIN)/python -m pytest -n auto --dist loadfile -m "acceptance and not realtime"
	$(BIN)/python -m pytest -m "acceptance and realtime"

lint: setup
	$(BIN)/ruff check .

bench: fmus
	$(BIN)/python benchmarks/master_overhead.py

clean:
	rm -rf build results

# The Open Source Leg SDK's environment (docs/osl.md): opensourceleg pins numpy < 2, kneecosim needs numpy 2, so the
# SDK gets a venv of its own; this repository's osl/ folder goes on its path (a .pth file, as an editable install
# would write), which brings kneecosim's wire protocol and nothing else of kneecosim.
VENV_OSL := .venv-osl
OSL_STAMP := $(VENV_OSL)/.installed

$(OSL_STAMP): osl/requirements.txt
	$(PYTHON) -m venv $(VENV_OSL)
	$(VENV_OSL)/bin/python -m pip install --quiet --upgrade pip
	$(VENV_OSL)/bin/python -m pip install --quiet -r osl/requirements.txt
	echo "$(CURDIR)/osl" > "$$($(VENV_OSL)/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')/kneecosim-osl.pth"
	touch $@

osl: $(OSL_STAMP)
