#!/usr/bin/env bash
# Set up (if needed), lint, type-check and run the whole test suite (slow tests included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check tomd_datasets model_zoo tests benchmarks
.venv/bin/ruff format --check tomd_datasets model_zoo tests benchmarks
.venv/bin/mypy
.venv/bin/python -m pytest -n 2 -q "$@"
