"""`python -m sim_bridge`: runs a simulator backend behind the sf-rssm ROS 2 contract."""
import argparse
import sys
from pathlib import Path

import yaml

from .config import BRIDGE_CONDITIONS, REWARDS, SCENARIOS, BridgeConfig, ConfigError


def parse_args(argv):
    d = BridgeConfig()
    p = argparse.ArgumentParser(prog="sim-bridge", description=__doc__, argument_default=argparse.SUPPRESS,
                                epilog="Values come from the built-in defaults, then --config, then the flags.")
    p.add_argument("--config", help="YAML file of bridge settings (configs/bridge/*.yaml)")
    p.add_argument("--backend", help=f"simulator: {' or '.join(SCENARIOS)} (default {d.backend})")
    p.add_argument("--scenario", help="; ".join(f"{b}: {', '.join(s)}" for b, s in SCENARIOS.items()) +
                   " (default: the backend's first); on highway, any other single-car environment highway-env "
                   "registers too; on sumo, your own network with --net or --sumocfg instead")
    p.add_argument("--net", help="SUMO: your own network (FILE.net.xml), traffic from SUMO's randomTrips.py seeded "
                                 "per episode (implies --backend sumo)")
    p.add_argument("--sumocfg", help="SUMO: your own FILE.sumocfg with the routes it names (implies --backend sumo)")
    p.add_argument("--condition", help=f"camera weather: {', '.join(BRIDGE_CONDITIONS)} (default {d.condition}; "
                                       "randomized: a new weather each episode, to train under)")
    p.add_argument("--reward", help=f"{' or '.join(REWARDS)} (default: highway on highway-env, carla on SUMO; "
                                    "the carla weights are settings of --config)")
    p.add_argument("--seed", type=int, help=f"seed of episode 0; episode i uses seed + i (default {d.seed})")
    p.add_argument("--episode-steps", type=int, help=f"time limit in ticks (default {d.episode_steps})")
    p.add_argument("--density", type=float, help=f"traffic density (default {d.density})")
    p.add_argument("--vehicles", type=int, help=f"number of other vehicles (default {d.vehicles})")
    p.add_argument("--policy-hz", type=float, help=f"ticks per sim second (default {d.policy_hz})")
    p.add_argument("--image-size", help=f"camera WIDTHxHEIGHT (default {d.image_width}x{d.image_height})")
    p.add_argument("--pixels-per-metre", type=float, help=f"camera zoom (default {d.pixels_per_metre})")
    p.add_argument("--birdseye", action="store_true", help="highway: the heading-up bird's-eye camera (the SUMO "
                   "backend's) instead of highway-env's north-up one")
    p.add_argument("--role", help=f"the ego's name in its topics, /ROLE/odom and so on (default {d.role})")
    p.add_argument("--namespace", help="ROS namespace of every topic, e.g. /c0, so several bridge + node pairs "
                                       "share a ROS domain (default: none)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true",
                      help="advance only when the command for the current tick arrives (the default)")
    mode.add_argument("--free-running", dest="lockstep", action="store_false",
                      help="tick at policy-hz x realtime-factor in wall time with the latest command")
    p.add_argument("--command-timeout", type=float, dest="command_timeout_s",
                   help=f"seconds to wait for a command before braking (default {d.command_timeout_s})")
    p.add_argument("--realtime-factor", type=float, help=f"free-running speed-up (default {d.realtime_factor})")
    p.add_argument("--max-steps", type=int, help="stop after this many ticks (default 0: never)")
    p.add_argument("--max-episodes", type=int, help="stop after this many episodes (default 0: never)")
    p.add_argument("--wait-for-node", type=float, dest="wait_for_node_s",
                   help=f"seconds to wait for the node to appear before the first tick (default "
                        f"{d.wait_for_node_s:.0f}; 0 runs free-running without one)")
    p.add_argument("--summary", help="write a JSON summary of the run here")
    p.add_argument("--controls-log", help="write the applied 'accel steer' of every tick here")
    p.add_argument("--foxglove", metavar="[ADDR:]PORT", help="serve the simulator's view (every vehicle as a box, "
                   "the camera) to Foxglove or Lichtblick; a port alone binds 127.0.0.1, 0 picks a free one")
    p.add_argument("--pin-cpu", help="the CPU the simulator's thread runs on, the bridge's DDS threads kept off it: "
                                     f"auto, off or a CPU number (default {d.pin_cpu}: a CPU no other bridge on "
                                     "this machine holds, given two or more)")
    p.add_argument("--dump-steps", help="save every published tick (image, reward, flags, controls) to this .npz")
    return p.parse_args(argv)


def load_yaml(path):
    try:
        values = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise ConfigError(f"cannot read config {path}: {e}") from None
    if not isinstance(values, dict) or not all(isinstance(key, str) for key in values):
        raise ConfigError(f"config {path} must be a mapping of setting: value")
    unknown = sorted(set(values) - set(BridgeConfig.field_names()))
    if unknown:
        raise ConfigError(f"config {path}: unknown settings {', '.join(unknown)}; known: "
                          f"{', '.join(BridgeConfig.field_names())}")
    return values


def config_from_args(args):
    given = vars(args)
    values = load_yaml(given.pop("config")) if "config" in given else {}
    if "image_size" in given:
        text = given.pop("image_size")
        try:
            values["image_width"], values["image_height"] = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--image-size {text!r} must look like 64x64") from None
    values.update(given)
    if (values.get("net") or values.get("sumocfg")) and "backend" not in values:
        values["backend"] = "sumo"
    return BridgeConfig(**values).validate()


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        config = config_from_args(args)
    except ConfigError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    from .backends import ScenarioError, SpawnError, make_backend
    from .bridge import run_bridge
    try:
        backend = make_backend(config)
    except ScenarioError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    try:
        summary = run_bridge(config, backend)
    except ConfigError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    except (TimeoutError, SpawnError) as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 3
    finally:
        backend.close()
    if summary["error"]:
        print(f"sim-bridge: error: {summary['error']}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
