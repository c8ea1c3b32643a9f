#!/usr/bin/env bash
# Set up (scripts/setup.sh), then lint, type-check, check the layers and run the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PATH="$PWD/.venv/bin:$PATH"
ruff check .
ruff format --check .
mypy
lint-imports
pytest -q --durations=25 "$@"
