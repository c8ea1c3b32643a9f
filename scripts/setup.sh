#!/usr/bin/env bash
# Set up a fresh machine: Mosquitto (Debian) if missing, a venv in .venv with the project.
# `bash scripts/setup.sh --locked` installs at the versions of constraints.txt (as the
# Docker image does); without it pip takes the newest versions pyproject.toml allows.
set -euo pipefail
constraints=()
if [ "${1:-}" = "--locked" ]; then
  constraints=(--constraint constraints.txt)
fi
cd "$(dirname "$0")/.."
# Debian packages: the real broker (tests, demo), docker-compose (to validate compose.yaml) and
# chromium (the operator's page is tested in it, headless; playwright drives it, no download).
missing=()
{ command -v mosquitto >/dev/null 2>&1 || [ -x /usr/sbin/mosquitto ]; } || missing+=(mosquitto)
command -v docker-compose >/dev/null 2>&1 || missing+=(docker-compose)
[ -x /usr/bin/chromium ] || missing+=(chromium)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "note: not root, cannot install ${missing[*]}; the demo falls back to the embedded broker" >&2
  fi
fi
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q "${constraints[@]}" -e '.[dev,ui,browser]'
