#!/usr/bin/env bash
# The main job on the embedded default: sets everything up, starts the highway-env bridge and the node, and
# drives in lockstep for a while with the scripted baseline, printing progress and a summary.
#   scripts/run.sh [--steps N] [--policy scripted|random] [--config configs/bridge/FILE.yaml]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
steps=1500 policy=scripted config=configs/bridge/highway-fast.yaml
while [ $# -gt 0 ]; do
  case "$1" in
    --steps) steps=$2; shift 2 ;;
    --policy) policy=$2; shift 2 ;;
    --config) config=$2; shift 2 ;;
    *) echo "usage: scripts/run.sh [--steps N] [--policy scripted|random] [--config FILE]" >&2; exit 2 ;;
  esac
done
bash scripts/setup.sh
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}
# Bridge and node share this machine: keep DDS on loopback unless the user chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
out=$(mktemp -d)
echo "[run] ROS_DOMAIN_ID=$ROS_DOMAIN_ID, $steps lockstep steps, policy $policy, bridge config $config; logs in $out"
target/release/sf-rssm drive --policy "$policy" --summary "$out/node.json" &
node_pid=$!
trap 'kill -INT $node_pid 2>/dev/null || true' EXIT
.venv/bin/sim-bridge --config "$config" --max-steps "$steps" --summary "$out/bridge.json"
kill -INT $node_pid
wait $node_pid
trap - EXIT
.venv/bin/python - "$out/bridge.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
eps = s["episodes"]
crashes = sum(e["terminated"] for e in eps)
mean = lambda xs: sum(xs) / len(xs) if xs else float("nan")
print(f"[run] summary: {s['ticks']} ticks at {s['steps_per_s']:.1f} steps/s, {len(eps)} episodes ended "
      f"({crashes} crashed or left the road, {len(eps) - crashes} reached the time limit), "
      f"mean length {mean([e['length'] for e in eps]):.1f} steps, mean return {mean([e['episode_return'] for e in eps]):.2f}, "
      f"{s['timeouts']} command timeouts, {s['commands_missing']} ticks unanswered")
PY
