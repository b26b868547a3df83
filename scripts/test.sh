#!/usr/bin/env bash
# The README's test command: installs what the tests need (idempotent, cached), then runs them all:
# every target (`--all-targets` leaves out doctests), then the doctests, then the Python package's
# tests (scripts/test_python.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
cargo test --workspace --all-targets "$@"
cargo test --workspace --doc "$@"
scripts/test_python.sh
