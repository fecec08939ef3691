#!/usr/bin/env bash
# Sets up everything, idempotently: the Python venv (.venv, pinned by requirements.txt), the sim_bridge
# package, and the Rust workspace in release mode. A second run with everything in place takes seconds.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
log() { printf '[setup] %s\n' "$*" >&2; }

python=${PYTHON:-python3.11}
command -v "$python" >/dev/null || python=python3
"$python" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null \
  || { echo "[setup] error: Python 3.11 is needed (the ros-kilted wheels are built for it); set PYTHON=" >&2; exit 1; }

if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  "$python" -m venv .venv
fi
stamp=.venv/.requirements.sha256
want=$(cat requirements.txt sim_bridge/pyproject.toml | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  log "installing pinned Python packages (first time: about 2 minutes, 6 GB)"
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -r requirements.txt
  # setuptools warns about the editable install at length; show its output only if it fails.
  out=$(.venv/bin/python -m pip install --quiet --no-deps -e sim_bridge 2>&1) || { echo "$out" >&2; exit 1; }
  echo "$want" > "$stamp"
else
  log "Python packages up to date"
fi

# tch (later issues) builds against the venv's torch; keeping the venv first on PATH makes that one setting.
export PATH="$root/.venv/bin:$PATH"
export LIBTORCH_USE_PYTORCH=1
log "building the Rust workspace (release)"
cargo build --release --quiet --workspace
log "ready: target/release/sf-rssm, .venv/bin/python -m sim_bridge"
