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
# two workers; the slow tests share one of them (tests/conftest.py), the rest spread out
pytest -q -n 2 --dist loadgroup --durations=25 "$@"
