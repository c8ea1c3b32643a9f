#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the demo loop: broker, simulated hexcopter,
# replayed targets and the tracker, as separate processes over real sockets.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/gcs-tracker demo --out out/demo "$@"
