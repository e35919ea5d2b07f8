# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
MISSION ?= missions/paper_obstacle.toml

.PHONY: demo test test-sitl lint bench reproduce clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@# tmux drives the terminal-UI test in a real terminal (Debian package; root on CI machines)
	command -v tmux >/dev/null || (apt-get update -qq && apt-get install -y -qq tmux) \
		|| echo "warning: tmux missing and not installable: tests/test_tui_tmux.py will fail"
	@# Debian's chromium drives the web view's browser test through Playwright (no browser download)
	command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium) \
		|| echo "warning: chromium missing and not installable: tests/gcs/test_web_browser.py is skipped"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev,bench,campaign]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gcs fly $(MISSION)

lint: $(STAMP)
	$(BIN)/ruff check .

# the suite in two parts, one after the other (docs/testing.md): the CPU-paced tests (lockstep
# flights, unit tests) on three workers, then the wall-clock tests on two, the heavy ones of
# those one at a time. (Side by side was faster, ~11 min, but a wall-clock take-off lost its
# OFFBOARD to the load once in two fresh-clone runs: docs/testing.md.)
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -p no:cacheprovider -q -ra -n 3 --dist loadgroup -m "not wallclock" --durations=10
	$(BIN)/python -m pytest -q -ra -n 2 --dist loadgroup -m wallclock --durations=10

# opt-in: real SITL builds (PX4_SITL_DIR; ARDUPILOT_SITL + ARDUPILOT_DEFAULTS), docs/sitl.md
test-sitl: $(STAMP)
	$(BIN)/python -m pytest -q -ra -m sitl -p no:cacheprovider tests/sitl $(SITL_ARGS)

bench: $(STAMP)
	$(BIN)/gcs bench

reproduce: $(STAMP)
	$(BIN)/gcs reproduce --out results

clean:
	rm -rf $(VENV) build *.egg-info
