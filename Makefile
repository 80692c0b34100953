# ethiplan: `make demo` and `make test` are the two commands a new user needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed

.PHONY: demo test test-all bench reproduce install oracles clean

# The venv is rebuilt when pyproject.toml changes. torch is pinned here, not in
# pyproject (which keeps a range): 2.13.0's CPU wheel lies on these machines'
# disk, while a bare `torch` would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q "torch==2.13.0"
	$(PIP) install -q -e ".[train,test,plot,onnx,tb,minigrid,peers,sweep]"
	touch $(STAMP)

install: $(STAMP)

# Test-only oracles: Debian's spin (LTL -> Büchi never claims) and stormpy
# (the Storm model checker). Tests that need them skip with a reason when
# they cannot be installed.
oracles: $(STAMP)
	@command -v spin >/dev/null 2>&1 || { \
	  (apt-get update -qq && apt-get install -y -qq spin) >/dev/null 2>&1 \
	  || echo "note: could not install spin; its differential tests will be skipped"; }
	@$(PY) -c "import stormpy" 2>/dev/null || $(PIP) install -q stormpy \
	  || echo "note: could not install stormpy; the Storm cross-checks will be skipped"

demo: $(STAMP)
	$(VENV)/bin/ethiplan check specs/scenario1.eth
	$(VENV)/bin/ethiplan render specs/scenario1.eth
	rm -rf runs/demo-scenario1
	$(VENV)/bin/ethiplan train specs/scenario1.eth --out runs/demo-scenario1 --max-env-steps 150000 --time-limit 180
	$(VENV)/bin/ethiplan render specs/scenario1.eth --run runs/demo-scenario1

test: $(STAMP) oracles
	$(PY) -m pytest -q

test-all: $(STAMP) oracles
	$(PY) -m pytest -q -m ""

bench: $(STAMP)
	$(PY) -m ethiplan.bench

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis

# The paper's section 4: train and evaluate the four scenarios (at most 600 s of
# training each: the early stop ends them far sooner than the step budget; a
# machine half as fast needs about 170 s for scenario2-strong), write
# docs/reproduce.md, docs/img/reproduce-*.png and the README's "Reproducing the
# paper" table.
reproduce: $(STAMP)
	$(PY) -m ethiplan.bench.reproduce --time-limit 600
