# cablesus — every target that needs Python sets up .venv first, from the
# pinned set: constraints.txt holds every package make installs, exactly, and
# pip applies it to the isolated build of cablesus too (docs/toolchain.md).
# CPython 3.11 is the one the pins (and generated/manifest.json) are for.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || echo python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
export PYTHONHASHSEED := 0
export PIP_CONSTRAINT := $(CURDIR)/constraints.txt
export PIP_BUILD_CONSTRAINT := $(CURDIR)/constraints.txt
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: venv regenerate test bench lint info simulate clean browser

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet pip setuptools wheel
	$(PY) -m pip install --quiet -e '.[derive,test,dev,sweep]'
	touch $(STAMP)

venv: $(STAMP)
$(VENV): $(STAMP)

# Refuses (one line) with a CasADi/SymPy/Python other than the pins;
# `make regenerate TOOLCHAIN_CHANGE=1` regenerates with them anyway (docs/toolchain.md).
# It rewrites everything generated: generated/, docs/interface.md and the driver's contract header.
regenerate: $(STAMP)
	$(PY) -m derive.generate $(if $(TOOLCHAIN_CHANGE),--toolchain-change)
	$(PY) -m cablesus.interface_doc > docs/interface.md.tmp && mv docs/interface.md.tmp docs/interface.md
	$(PY) -m cablesus.driver_contract

# The viewer's tests drive Debian's Chromium (docs/viewer.md); installed here where it is missing and we may.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && (apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || \
	  echo "make: chromium is not installed and this is not root: the viewer tests will be skipped (docs/viewer.md)"; }

test: $(STAMP) browser
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m tests.bench

lint: $(STAMP)
	$(PY) -m ruff check .

# The paper's scenario: trajectory, CSV, the figures and an animation under out/.
simulate: $(STAMP)
	$(VENV)/bin/cablesus simulate --out out/paper.npz --csv out/paper.csv --plots out/plots --animate out/paper.gif --html out/paper.html

info: $(STAMP)
	$(VENV)/bin/cablesus info

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info out
