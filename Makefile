# Two commands do the whole set-up on a fresh machine with Python >= 3.11 and pip:
#   make demo   install into .venv and run the main job
#   make test   install into .venv and run the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test check lint bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(BIN)/roomhear demo --room 6x5x3 --mic-height 0.5 --start 2.0,1.5 --heading 20 --seed 1 --snr 40 --out out

# The tests through a real-time audio server first, alone on a quiet machine: beside a busy worker its
# stream glitches (a 0.98 correlation with the room's RIRs fell to 0.979; right after the suite, while
# its processes wound down, three xruns in a row), which is the load's doing, not the contract's. Then
# two workers, one per core, each taking whole files (a module's fixtures start once).
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -m audio_server --durations=5
	$(BIN)/python -m pytest -n 2 --dist loadfile -m "not audio_server" --durations=15

# the fast tier, for the inner loop: no whole missions, no services (markers in pyproject.toml)
check: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow and not services and not audio_server"

bench: $(STAMP)
	$(BIN)/python bench/render_speed.py
	$(BIN)/python bench/toa_accuracy.py
	$(BIN)/python bench/services_overhead.py

clean:
	rm -rf $(VENV) out
