#!/usr/bin/env bash
# Set up (if needed: .venv, Chromium for the browser tests, Slurm and MUNGE for the Slurm
# test), lint, type-check and run the whole test suite (slow tests included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/browser.sh
bash scripts/slurm.sh
.venv/bin/ruff check tomd_datasets model_zoo tests benchmarks hubconf.py
.venv/bin/ruff format --check tomd_datasets model_zoo tests benchmarks hubconf.py
.venv/bin/mypy
.venv/bin/python -m pytest -n 2 -q "$@"
