# The critic also learns the replayed sequences' recorded returns (DreamerV3 2024's repval, at its weight 0.3): they
# hold the real collisions, which imagination's continuation may miss. Over reward_only it drove worse on held-out
# seeds (BENCHMARKS.md driving-reward-replay: 258 against 322, overlapping), so it is a preset, not a default:
# --configs cpu,reward_only,replay_value.
behavior: {replay_value: 0.3}
