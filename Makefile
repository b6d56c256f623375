# One-command set-up: every target builds .venv/ in the repo root first if it is missing.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e '.[test]'
	bash scripts/install-system-deps.sh
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/mirrax demo

# Foxglove's own MCAP decoders, which the tests read missions with, run in Node.js >= 20 (newer than
# Debian 12's nodejs, so it is checked, not installed). npm ci writes the hidden lockfile last.
VIEWERS := tests/viewers/node_modules/.package-lock.json
$(VIEWERS): tests/viewers/package-lock.json
	@node -e 'process.exit(Number(process.versions.node.split(".")[0]) >= 20 ? 0 : 1)' 2>/dev/null || \
	  { echo "the tests need Node.js 20 or newer, with npm (nodejs.org)" >&2; exit 1; }
	npm ci --prefix tests/viewers --ignore-scripts --no-audit --no-fund

test: $(STAMP) $(VIEWERS)
	$(BIN)/python -m pytest

bench: $(STAMP)
	for b in bench/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV)
