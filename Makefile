# Set-up and the two quick-start targets. Everything installs itself on a fresh
# Debian machine with Python 3.11: Debian's libusb-1.0-0 (open3d needs it) and a
# virtual environment in .venv with the project and its test extra.

PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-stamp
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup tables demo test perf clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@dpkg -s libusb-1.0-0 >/dev/null 2>&1 || { \
	  echo "installing Debian's libusb-1.0-0 (needed by open3d)"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq libusb-1.0-0; }
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

# The main job: the paper's tables on the default preset, into out/tables/default.
tables: setup
	$(PY) -m bench.tables --all

demo: setup
	$(PY) -m pz.sim demo --out out/demo

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest -q

perf: setup
	$(PY) -m bench.perf all

clean:
	rm -rf $(VENV) out .pytest_cache
