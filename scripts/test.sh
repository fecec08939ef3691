#!/usr/bin/env bash
# Sets everything up and runs every test: formatting and lints (rustfmt, clippy, ruff), the Rust workspace's unit
# and integration tests, then the Python suite (bridge unit tests and the end-to-end tests that start the real
# bridge and node).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
export PATH="$root/.venv/bin:$PATH" LIBTORCH_USE_PYTORCH=1
cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets --quiet -- -D warnings
.venv/bin/ruff check --quiet .
cargo test --release --workspace
.venv/bin/python -m pytest -q "$@"
