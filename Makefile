# Two commands a newcomer needs: `make demo` (the daemon against the SITL plant) and `make test`.
# Both create .venv and install the project into it when needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	# MAVProxy for the ground-station tests, without its GUI dependencies (~950 MB): it needs
	# only pymavlink and pyserial, which the project already installs
	$(BIN)/pip install --quiet --no-deps 'MAVProxy>=1.8,<1.9'
	@echo "compiling the planner's kernels into numba's cache (once per install, about 30 s)"
	$(BIN)/python -c "from algorithms.planner import warm_up; print(f'{warm_up():.0f} s')"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/usv sitl scenarios/eccbaw.toml --out out/sitl

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# the edit loop: ruff and the tests that run in seconds (no SITL daemon, no long statistics)
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache
