# QTG developer and CI entry points. See DEVELOPERS.md.
PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
# Every pip call goes through the constraints file, so torch can only ever be 2.13.0
# (the CPU build pip takes from local disk; anything else pulls a multi-GB CUDA build).
PIP    := $(VPY) -m pip
PIPC   := $(PIP) install -c constraints.txt
STAMP  := $(VENV)/.installed
TORCH  := torch==2.13.0

# Only pass test folders that exist (pytest errors on a missing path).
TEST_PATHS := $(wildcard tests benchmarks)
QUICK_BENCH := --benchmark-min-rounds=1 --benchmark-max-time=0.01 --benchmark-warmup=off

.PHONY: venv demo test bench clean-venv

venv: $(STAMP)

$(VPY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): setup.cfg pyproject.toml constraints.txt | $(VPY)
	$(PIPC) '$(TORCH)'
	$(PIPC) -e '.[all]'
	@$(VPY) -c "import torch, sys; v = torch.__version__.split('+')[0]; sys.exit(0 if v == '2.13.0' else 'torch %s installed, expected 2.13.0' % torch.__version__)"
	touch $@

demo: venv
	$(VENV)/bin/qtg demo

test: venv
	$(VPY) -m pytest $(TEST_PATHS) $(QUICK_BENCH) -q

bench: venv
	$(VPY) -m pytest benchmarks --benchmark-only --benchmark-warmup=on

clean-venv:
	rm -rf $(VENV)
