#!/usr/bin/env bash
# Set up (if needed: .venv, and Chromium for the browser tests), lint, type-check and
# run the whole test suite (slow tests included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/browser.sh
.venv/bin/ruff check tomd_datasets model_zoo tests benchmarks hubconf.py
.venv/bin/ruff format --check tomd_datasets model_zoo tests benchmarks hubconf.py
.venv/bin/mypy
.venv/bin/python -m pytest -n 2 -q "$@"
