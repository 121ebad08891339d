# Two commands do all set-up on a fresh machine:
#   make demo   - create .venv, install epsnode, run `epsnode demo`
#   make test   - create .venv, install epsnode[dev], run the whole test suite
PYTHON ?= python3
# Where torch comes from. Empty: pip's own index - a CPU wheel on this project's machines, but on a
# Linux x86-64 box with PyPI the CUDA build (several GB). For CPU only there, give PyTorch's CPU
# wheel index: `make demo TORCH_INDEX=URL` (the URL is on PyTorch's install page).
TORCH_INDEX ?=
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first (see TORCH_INDEX); installing the project first could pull another build.
	$(BIN)/pip install -q torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(BIN)/pip install -q -e '.[dev,ray]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/epsnode demo --out demo-output

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest; rc=$$?; if [ $$rc -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$rc

bench: $(STAMP)
	$(BIN)/python -m benchmarks --out benchmarks/results.json

clean:
	rm -rf $(VENV) demo-output .pytest_cache
