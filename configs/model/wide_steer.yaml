# Tight curves: SUMO's urban grid (corners at 10-14 m/s) and highway-env's racetrack need up to about 0.5 rad of
# steering (a 5 m car at 0.1 rad turns on a 50 m radius), so the normalised steer spans 0.6 rad there.
# Combine with a size preset: --configs cpu,wide_steer.
action: {max_steer: 0.6}
