"""A long-lived randomTrips.py: SUMO's own random trip generator, run in this process on request, with each
network read once, and the traffic's warm-up run by the sumo binary beside it. randomTrips reads the network again
on every run (about 2 s of a 57-junction network's 2.4 s); a bridge asks for one episode's traffic at a time, and
the next one's while it drives.

    python -m sim_bridge.backends.random_trips    # then one JSON request per stdin line

A request is `{"trips": [randomTrips arguments], "warm": [sumo arguments]}`: the trips are drawn, then sumo runs
`warm` (which saves the warmed-up state). Answers one line per request on stdout: `ok`, or `error: MESSAGE`.
"""
import contextlib
import io
import json
import subprocess
import sys

from .sumo_networks import RANDOM_TRIPS, SUMO_BIN

sys.path.insert(0, str(RANDOM_TRIPS.parent))
import randomTrips  # noqa: E402  (SUMO's tools folder, put on the path above)
import sumolib  # noqa: E402

_read_net = sumolib.net.readNet
_networks = {}


def _read_net_once(path, **kwargs):
    key = (path, tuple(sorted(kwargs.items())))
    if key not in _networks:
        _networks[key] = _read_net(path, **kwargs)
    return _networks[key]


def generate(args):
    """Runs randomTrips with `args`; None, or why it failed."""
    chatter = io.StringIO()
    try:
        with contextlib.redirect_stdout(chatter), contextlib.redirect_stderr(chatter):
            ok = randomTrips.main(randomTrips.get_options(args))
    except (ValueError, OSError, SystemExit) as e:
        return f"{e} {chatter.getvalue().strip()[-300:]}".strip()
    return None if ok else f"randomTrips generated nothing: {chatter.getvalue().strip()[-300:]}"


def warm_up(args):
    """Runs the sumo binary with `args`; None, or its first error line."""
    result = subprocess.run([str(SUMO_BIN / "sumo"), *args], capture_output=True, text=True)
    if result.returncode == 0:
        return None
    errors = [line for line in result.stderr.splitlines() if line.startswith("Error:")] or [result.stderr.strip()]
    return f"sumo's warm-up failed: {errors[0]}"


def main():
    randomTrips.sumolib.net.readNet = _read_net_once
    for line in sys.stdin:
        request = json.loads(line)
        error = generate(request["trips"]) or warm_up(request["warm"])
        print("ok" if error is None else f"error: {' '.join(error.split())}", flush=True)


if __name__ == "__main__":
    main()
