# ballcal — the README's two commands: `make demo` and `make test`.
# Each creates .venv and installs the project (with dev tools) when needed.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.ballcal-installed

.PHONY: demo test lint typecheck unit proto bench clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,ray]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/ballcal demo

test: $(STAMP) lint typecheck unit

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/pytest

# Regenerate schemas/gen from schemas/proto (tests/test_proto_sync.py fails on drift).
proto: $(STAMP)
	$(BIN)/python -m grpc_tools.protoc -I schemas/proto --python_out=schemas/gen \
		--pyi_out=schemas/gen schemas/proto/ballcal.proto

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
