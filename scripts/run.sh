#!/usr/bin/env bash
# The main job on the embedded default (highway-env, local bags): sets everything up, records the privileged
# expert driving with exploration noise, pretrains the world model (CPU preset) on those bags, learns behaviour
# (cloning the recordings and improving in imagination), evaluates, then drives with the learned model while its
# curiosity is printed. About ten minutes on a 2-core CPU; a second run continues the campaign where it stopped.
#   scripts/run.sh [--out runs/quickstart] [--rounds 3] [--collect-steps 1500] [--pretrain-updates 300]
#                  [--train-updates 300]
#   scripts/run.sh --baseline [--steps 1500]    # the scripted lane keeper in lockstep, no learning
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
out=runs/quickstart rounds=3 collect=1500 pretrain=300 updates=300 baseline=0 steps=1500
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift 2 ;;
    --rounds) rounds=$2; shift 2 ;;
    --collect-steps) collect=$2; shift 2 ;;
    --pretrain-updates) pretrain=$2; shift 2 ;;
    --train-updates) updates=$2; shift 2 ;;
    --baseline) baseline=1; shift ;;
    --steps) steps=$2; shift 2 ;;
    *) echo "usage: scripts/run.sh [--out DIR] [--rounds R] [--collect-steps N] [--pretrain-updates P] [--train-updates M] | --baseline [--steps N]" >&2; exit 2 ;;
  esac
done
bash scripts/setup.sh
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}
# Bridge and node share this machine: keep DDS on loopback unless the user chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
node=target/release/sf-rssm
logs=$(mktemp -d)

drive_against_bridge() { # drive ARGS... ; the bridge runs $steps lockstep ticks
  "$node" drive --summary "$logs/node.json" "$@" &
  local pid=$!
  trap 'kill -INT $pid 2>/dev/null || true' EXIT
  .venv/bin/sim-bridge --config configs/bridge/highway-fast.yaml --reward carla --max-steps "$steps" --summary "$logs/bridge.json"
  kill -INT $pid
  wait $pid
  trap - EXIT
}

if [ "$baseline" = 1 ]; then
  echo "[run] ROS_DOMAIN_ID=$ROS_DOMAIN_ID: $steps lockstep steps with the scripted baseline; logs in $logs"
  drive_against_bridge --policy scripted
else
  echo "[run] campaign in $out: $collect steps of the noisy expert, $pretrain world-model updates, then $rounds" \
    "round(s) of $updates updates with behaviour learning (cpu preset, CARLA-style reward)"
  "$node" campaign --out "$out" --rounds "$rounds" --collect-steps "$collect" --train-updates "$updates" \
    --prefill-policy expert --prefill-noise 0.2 --pretrain-updates "$pretrain" \
    --bridge-config configs/bridge/highway-fast.yaml --reward carla --eval-episodes 5 --configs cpu
  steps=300
  echo "[run] driving $steps steps with the learned model ($out/run); curiosity from /sf_rssm/curiosity:"
  "$node" echo /sf_rssm/curiosity --count "$steps" --timeout 60 | awk '/^data:/ { n++; if (n % 25 == 1) printf "[run]   step %d curiosity %s\n", n, $2 }' &
  echo_pid=$!
  drive_against_bridge --checkpoint "$out/run" --greedy
  wait $echo_pid || true
fi
.venv/bin/python - "$logs/bridge.json" <<'PY'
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
