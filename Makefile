# cablesus — every target that needs Python sets up .venv first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
export PYTHONHASHSEED := 0

.PHONY: venv regenerate test bench lint info simulate clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[derive,test,dev,sweep]'
	touch $(STAMP)

venv: $(STAMP)
$(VENV): $(STAMP)

regenerate: $(STAMP)
	$(PY) -m derive.generate

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m tests.bench

lint: $(STAMP)
	$(PY) -m ruff check .

# The paper's scenario: trajectory, CSV, the figures and an animation under out/.
simulate: $(STAMP)
	$(VENV)/bin/cablesus simulate --out out/paper.npz --csv out/paper.csv --plots out/plots --animate out/paper.gif

info: $(STAMP)
	$(VENV)/bin/cablesus info

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info out
