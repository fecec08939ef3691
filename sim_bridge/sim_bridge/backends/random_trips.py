"""A long-lived randomTrips.py: SUMO's own random trip generator, run in this process on request, with each
network read once. randomTrips reads the network again on every run (about 2 s of a 57-junction network's 2.4 s);
a bridge asks for one trips file per episode.

    python -m sim_bridge.backends.random_trips    # then one JSON list of randomTrips arguments per stdin line

Answers one line per request on stdout: `ok`, or `error: MESSAGE`.
"""
import contextlib
import io
import json
import sys

from .sumo_networks import RANDOM_TRIPS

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


def main():
    randomTrips.sumolib.net.readNet = _read_net_once
    for line in sys.stdin:
        error = generate(json.loads(line))
        print("ok" if error is None else f"error: {' '.join(error.split())}", flush=True)


if __name__ == "__main__":
    main()
