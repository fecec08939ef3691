"""`python -m sim_bridge`: runs a simulator backend behind the sf-rssm ROS 2 contract."""
import argparse
import sys

from .config import BridgeConfig, ConfigError


def parse_args(argv):
    defaults = BridgeConfig()
    p = argparse.ArgumentParser(prog="sim-bridge", description=__doc__,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--backend", default=defaults.backend, help="simulator: highway")
    p.add_argument("--scenario", default=defaults.scenario, help="highway-v0, highway-fast-v0 or merge-v0")
    p.add_argument("--seed", type=int, default=defaults.seed, help="seed of episode 0; episode i uses seed + i")
    p.add_argument("--episode-steps", type=int, default=defaults.episode_steps, help="time limit in ticks")
    p.add_argument("--density", type=float, default=defaults.density, help="traffic density")
    p.add_argument("--vehicles", type=int, default=defaults.vehicles, help="number of other vehicles")
    p.add_argument("--policy-hz", type=float, default=defaults.policy_hz, help="ticks per sim second")
    p.add_argument("--image-size", default=f"{defaults.image_width}x{defaults.image_height}",
                   help="camera WIDTHxHEIGHT in pixels")
    p.add_argument("--pixels-per-metre", type=float, default=defaults.pixels_per_metre, help="camera zoom")
    p.add_argument("--role", default=defaults.role, help="topic namespace of the ego")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="advance only when the command for the current tick arrives")
    mode.add_argument("--free-running", dest="lockstep", action="store_false",
                      help="tick at policy-hz x realtime-factor in wall time with the latest command")
    p.add_argument("--command-timeout", type=float, default=defaults.command_timeout_s, dest="command_timeout_s",
                   help="seconds to wait for a command before braking")
    p.add_argument("--realtime-factor", type=float, default=defaults.realtime_factor)
    p.add_argument("--max-steps", type=int, default=defaults.max_steps, help="stop after this many ticks (0: never)")
    p.add_argument("--max-episodes", type=int, default=defaults.max_episodes, help="stop after this many episodes")
    p.add_argument("--wait-for-node", type=float, default=defaults.wait_for_node_s, dest="wait_for_node_s",
                   help="lockstep: seconds to wait for the node to appear")
    p.add_argument("--summary", default="", help="write a JSON summary of the run here")
    return p.parse_args(argv)


def config_from_args(args):
    try:
        width, height = (int(v) for v in args.image_size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--image-size {args.image_size!r} must look like 64x64") from None
    values = {k: v for k, v in vars(args).items() if k in BridgeConfig.field_names()}
    return BridgeConfig(image_width=width, image_height=height, **values).validate()


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        config = config_from_args(args)
    except ConfigError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    from .backends import make_backend
    from .bridge import run_bridge
    try:
        run_bridge(config, make_backend(config))
    except TimeoutError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
