"""The rclpy bridge node: publishes each tick of the simulator and applies the drive command, in lockstep or not.

Lockstep (the default, like CARLA's synchronous mode): publish /clock, then status, odometry and camera, all
stamped with the tick's sim time; wait for the /ego/cmd_vel stamped with that time; apply it; next tick. A command
that does not arrive within the timeout is replaced by a safe brake, counted and warned about.

Free-running: ticks are due every 1 / (policy_hz x realtime_factor) s of wall time, from the first tick on; each
tick applies its own command if it comes before the next tick is due, else the latest one still fresh (within the
command timeout), else the brake. Both modes start the clock only once a node is there (`wait_for_node_s`; 0 lets
a free-running bridge run without one), and count the ticks braked before the first command apart. Tick 0 waits for
its command as long as the node was waited for, and a free-running grid starts from that answer: discovery reports
the bridge's side of the match first, and a node whose side matches later gets what was sent meanwhile only then,
all at once (seen: 9 ticks at 0.63 s).
"""
import gc
import json
import signal
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image

from . import messages
from .affinity import simulator_cpu
from .backends import SpawnError
from .conditions import Condition
from .contract import topic
from .rewards import CarlaReward, rewarder
from .vehicle import command_to_controls

# Reliable, so a lockstep step is never lost on loopback; volatile, so a late node never sees stale ticks.
CONTRACT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
# After discovery reports a match on our side, give the peer's side as long to match us.
MATCH_SETTLE_S = 0.5
# Every episode is also scored with the CARLA-style reward at its default weights, whatever the bridge's reward,
# so one run can be compared under both.
CARLA_DEFAULTS = CarlaReward()


@dataclass
class EpisodeRecord:
    episode: int
    seed: int
    length: int = 0
    episode_return: float = 0.0
    terminated: bool = False
    truncated: bool = False
    # Over the episode's steps: metres driven along the lane, the mean speed [m/s] and the CARLA-style return.
    distance_m: float = 0.0
    mean_speed: float = 0.0
    carla_return: float = 0.0
    # How it ended: in a collision, at the scenario's goal, or off the road (terminated otherwise).
    crashed: bool = False
    goal_reached: bool = False
    offroad: bool = False

    def add_step(self, state, steer):
        """Counts one applied step; `state` is the tick it led to, `steer` the applied steering in [-1, 1]."""
        self.length += 1
        self.episode_return += state.reward
        self.distance_m += state.progress
        self.mean_speed += (state.speed - self.mean_speed) / self.length
        self.carla_return += CARLA_DEFAULTS(state.progress, state.collision_impulse, steer)

    def end(self, state):
        """Records how the episode's last tick ended it."""
        self.terminated, self.truncated = state.terminated, state.truncated
        self.crashed = state.collision_impulse > 0
        self.goal_reached = state.goal_reached
        self.offroad = state.terminated and not (self.crashed or self.goal_reached)


@dataclass
class RunStats:
    ticks: int = 0
    timeouts: int = 0
    # Of those, the ticks before the first command ever arrived (start-up: discovery, the node's first step), and
    # the wall seconds from the first tick to that command.
    startup_timeouts: int = 0
    first_command_s: float | None = None
    stale_commands: int = 0
    sim_s: float = 0.0
    # Episode resets (SUMO warms its traffic up in each), apart from the steps.
    reset_s: float = 0.0
    render_s: float = 0.0
    publish_s: float = 0.0
    wait_s: float = 0.0
    wall_s: float = 0.0
    episodes: list = field(default_factory=list)
    # The (accel, steer) applied at each non-final tick, kept only for --controls-log (replay without ROS).
    controls: list = field(default_factory=list)


class StepDump:
    """Every published tick as the bridge saw it, saved as arrays: the ground truth for bag round trips."""

    def __init__(self):
        self.rows = []

    def tick(self, stamp_key, frame, state, episode, step):
        self.rows.append(dict(stamp=stamp_key, wall_ns=time.time_ns(), image=frame.copy(), x=state.x, y=state.y,
                              reward=state.reward,
                              terminated=state.terminated, truncated=state.truncated, episode=episode, step=step,
                              lane_offset=state.lane_offset, heading_error=state.heading_error,
                              expert_accel=np.nan if state.expert_accel is None else state.expert_accel,
                              expert_steer=np.nan if state.expert_steer is None else state.expert_steer,
                              accel=np.nan, steer=np.nan))

    def applied(self, accel, steer):
        self.rows[-1].update(accel=accel, steer=steer)

    def save(self, path):
        arrays = {key: np.array([row[key] for row in self.rows]) for key in self.rows[0]} if self.rows else {}
        np.savez(path, **arrays)


class Bridge(Node):
    def __init__(self, config, backend):
        super().__init__("sim_bridge")
        self.config, self.backend = config, backend
        role, ns = config.role, config.namespace
        self.camera_frame, self.child_frame = f"{role}/camera", role
        self.pub_clock = self.create_publisher(Clock, topic("clock", role, ns), CONTRACT_QOS)
        self.pub_status = self.create_publisher(DiagnosticArray, topic("sim_status", role, ns), CONTRACT_QOS)
        self.pub_odom = self.create_publisher(Odometry, topic("odometry", role, ns), CONTRACT_QOS)
        self.pub_camera = self.create_publisher(Image, topic("camera", role, ns), CONTRACT_QOS)
        self.sub_cmd = self.create_subscription(TwistStamped, topic("cmd_vel", role, ns), self._on_command,
                                                CONTRACT_QOS)
        # rclpy's C++ events executor: the command reaches _on_command sooner than through the Python
        # SingleThreadedExecutor, which rebuilds its wait set at every spin (wait 0.36 against 0.63 ms a tick in
        # benchmarks/lockstep.py).
        self.executor_ = EventsExecutor()
        self.executor_.add_node(self)
        # Every command ever received, counted by stamp: the lockstep check of the e2e test reads this.
        self.commands_by_stamp = Counter()
        self.latest_command = None
        self.latest_command_wall = 0.0
        self.stats = RunStats()
        self.stop_requested = False
        # Why the run ended early, if it did (a later episode's seed could not place the ego).
        self.error = ""
        self.dump = StepDump() if config.dump_steps else None
        self.condition = Condition(config.condition)
        self.reward = rewarder(config, backend.limits)
        self.view = None
        if config.foxglove:
            from .view import SimView  # the Foxglove SDK loads only when asked for
            self.view = SimView(config.foxglove)
            self.get_logger().info(f"serving Foxglove on ws://{self.view.host}:{self.view.port} (the simulator's view)")

    def _on_command(self, msg):
        key = messages.stamp_key(msg.header.stamp)
        self.commands_by_stamp[key] += 1
        self.latest_command = (key, msg.twist.linear.x, msg.twist.angular.z)
        self.latest_command_wall = time.monotonic()

    def wait_for_node(self):
        """Blocks until a driver subscribes to the camera and publishes commands; False on timeout."""
        deadline = time.monotonic() + self.config.wait_for_node_s
        while time.monotonic() < deadline and not self.stop_requested:
            if self.pub_camera.get_subscription_count() > 0 and self.sub_cmd.get_publisher_count() > 0:
                self._spin_for(MATCH_SETTLE_S)
                return True
            self.executor_.spin_once(timeout_sec=0.05)
        return False

    def _spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor_.spin_once(timeout_sec=max(0.0, end - time.monotonic()))

    def _publish_tick(self, tick, state, frame, episode, step):
        stamp = messages.stamp_of(tick, self.backend.dt)
        self.pub_clock.publish(messages.clock_msg(stamp))
        self.pub_status.publish(messages.status_msg(state, stamp, episode, step, self.backend.name,
                                                    self.condition.name, self.backend.dt))
        self.pub_odom.publish(messages.odometry_msg(state, stamp, self.child_frame))
        self.pub_camera.publish(messages.image_msg(frame, stamp, self.camera_frame))
        if self.view:
            self.view.tick(stamp, self.backend, frame, self.camera_frame)
        return messages.stamp_key(stamp)

    def _await_command(self, key, timeout_s=None):
        """The (speed, yaw rate) commanded for this stamp, or None after the timeout (the command timeout's)."""
        deadline = time.monotonic() + (self.config.command_timeout_s if timeout_s is None else timeout_s)
        while not self.stop_requested:
            if self.latest_command is not None and self.latest_command[0] == key:
                return self.latest_command[1:]
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.executor_.spin_once(timeout_sec=remaining)
        return None

    def _free_running_command(self, key, next_due):
        """This tick's command if it comes before the next tick is due, else the latest one still fresh, else None."""
        command = self._await_command(key, max(0.0, next_due - time.monotonic()))
        if command is not None:
            return command
        fresh = time.monotonic() - self.latest_command_wall < self.config.command_timeout_s
        return self.latest_command[1:] if (self.latest_command is not None and fresh) else None

    def _camera(self, episode_seed, step):
        """The backend's frame seen through the condition (its weather is seeded by the episode and the step)."""
        return self.condition.apply(self.backend.camera(), episode_seed, step)

    def run(self, state):
        """Runs from `state`, the backend's first reset (done before the node is awaited, so that a seed that
        cannot start fails at once)."""
        cfg, backend, stats = self.config, self.backend, self.stats
        # Everything loaded so far (highway-env or SUMO, rclpy, numpy) lives as long as the run: out of the
        # collector's sight, its full collections no longer walk that heap in the middle of a tick.
        gc.freeze()
        episode, step = 0, 0
        record = EpisodeRecord(episode=0, seed=cfg.seed)
        frame = self._camera(record.seed, step)
        started = grid = time.monotonic()
        period = 1.0 / (cfg.policy_hz * cfg.realtime_factor)
        while not self.stop_requested:
            if cfg.max_steps and stats.ticks >= cfg.max_steps:
                break
            if not cfg.lockstep:
                # On the tick grid; a tick that is late (a slow reset) is published at once, and the grid moves on.
                self._spin_for(max(0.0, grid + stats.ticks * period - time.monotonic()))
            tick_start = time.monotonic()
            key = self._publish_tick(stats.ticks, state, frame, episode, step)
            if self.dump:
                self.dump.tick(key, frame, state, episode, step)
            t_published = time.monotonic()
            stats.publish_s += t_published - tick_start
            if stats.ticks == 0 and cfg.wait_for_node_s > 0:
                # The handshake: tick 0 gets the node's whole start-up allowance, and a free-running grid starts
                # from its answer (tick 1 is due a period after tick 0, or at once if the answer took longer).
                command = self._await_command(key, max(cfg.wait_for_node_s, cfg.command_timeout_s))
                grid = max(t_published, time.monotonic() - period)
            elif cfg.lockstep:
                command = self._await_command(key)
            else:
                command = self._free_running_command(key, max(grid + (stats.ticks + 1) * period, t_published))
            stats.wait_s += time.monotonic() - t_published
            stats.ticks += 1
            if self.latest_command is not None and stats.first_command_s is None:
                stats.first_command_s = self.latest_command_wall - started
            if command is None and not self.stop_requested:
                stats.timeouts += 1
                stats.startup_timeouts += self.latest_command is None
                waited = f"within {cfg.command_timeout_s} s" if cfg.lockstep else "in time nor a fresh one"
                self.get_logger().warning(
                    f"no command for tick {stats.ticks - 1} {waited}: braking "
                    f"({stats.timeouts} timeouts so far, {stats.startup_timeouts} before the first command)",
                    throttle_duration_sec=5.0)
            if state.terminated or state.truncated:
                record.end(state)
                stats.episodes.append(record)
                self.get_logger().info(
                    f"episode {episode} ended after {record.length} steps "
                    f"({'terminated' if state.terminated else 'time limit'}), return {record.episode_return:.2f}")
                if cfg.max_episodes and len(stats.episodes) >= cfg.max_episodes:
                    break
                episode, step = episode + 1, 0
                record = EpisodeRecord(episode=episode, seed=cfg.seed + episode)
                t0 = time.monotonic()
                try:
                    state = backend.reset(record.seed)
                except SpawnError as e:
                    self.error = str(e)
                    self.get_logger().error(f"ending the run: {e}")
                    break
                stats.reset_s += time.monotonic() - t0
            else:
                speed_cmd, yaw_rate_cmd = command if command is not None else (0.0, 0.0)
                if command is None:
                    speed_cmd = -float("inf")  # command_to_controls turns non-finite input into the safe brake
                accel, steer = command_to_controls(speed_cmd, yaw_rate_cmd, state.speed, backend.dt)
                if cfg.controls_log:
                    stats.controls.append((accel, steer))
                if self.dump:
                    self.dump.applied(accel, steer)
                t0 = time.monotonic()
                state = self.reward(backend.step(accel, steer), steer)
                stats.sim_s += time.monotonic() - t0
                step += 1
                record.add_step(state, steer / backend.limits.max_steer)
            t0 = time.monotonic()
            frame = self._camera(record.seed, step)
            stats.render_s += time.monotonic() - t0
        stats.wall_s = time.monotonic() - started
        # Late duplicates of the last command would still show up in the count.
        self._spin_for(0.2)
        return stats

    def summary(self):
        stats, dt = self.stats, self.backend.dt
        expected = [messages.stamp_key(messages.stamp_of(t, dt)) for t in range(stats.ticks)]
        expected_set = set(expected)
        return {
            "ticks": stats.ticks,
            "steps_per_s": stats.ticks / stats.wall_s if stats.wall_s else 0.0,
            "timeouts": stats.timeouts,
            "startup_timeouts": stats.startup_timeouts,
            "steady_timeouts": stats.timeouts - stats.startup_timeouts,
            "first_command_s": stats.first_command_s,
            "commands_missing": sum(1 for k in expected if self.commands_by_stamp[k] == 0),
            "commands_duplicate": sum(1 for k in expected if self.commands_by_stamp[k] > 1),
            "commands_unknown_stamp": sum(n for k, n in self.commands_by_stamp.items() if k not in expected_set),
            "time_split_s": {"sim": stats.sim_s, "reset": stats.reset_s, "render": stats.render_s,
                             "publish": stats.publish_s,
                             "wait_command": stats.wait_s, "wall": stats.wall_s},
            "episodes": [vars(e) for e in stats.episodes],
            "config": {name: getattr(self.config, name) for name in self.config.field_names()},
            "error": self.error,
        }


def run_bridge(config, backend):
    """Runs the bridge until max steps, max episodes, a signal or an episode that cannot start; writes the outputs
    and returns the summary dict (its "error" says why it ended early)."""
    # Before any DDS: a first seed that cannot place the ego fails without touching the network.
    state = backend.reset(config.seed)
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    bridge = Bridge(config, backend)

    def request_stop(signum, _frame):
        bridge.stop_requested = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    try:
        log = bridge.get_logger()
        if config.lockstep or config.wait_for_node_s > 0:
            cmd_vel, camera = (topic(key, config.role, config.namespace) for key in ("cmd_vel", "camera"))
            log.info(f"waiting up to {config.wait_for_node_s:.0f} s for a node on {cmd_vel}")
            if not bridge.wait_for_node():
                raise TimeoutError(
                    f"no node subscribed to {camera} and publishing {cmd_vel} "
                    f"within {config.wait_for_node_s:.0f} s: is `sf-rssm drive` running with the same ROS_DOMAIN_ID?")
        with simulator_cpu(config.pin_cpu) as cpu:
            log.info(f"running {config.scenario} ({'lockstep' if config.lockstep else 'free-running'}), seed "
                     f"{config.seed}, the simulator on {'any CPU' if cpu is None else f'CPU {cpu}'}")
            bridge.run(state)
        summary = dict(bridge.summary(), sim_cpu=cpu)
        if config.summary:
            with open(config.summary, "w") as f:
                json.dump(summary, f, indent=1)
        if bridge.dump:
            bridge.dump.save(config.dump_steps)
        if config.controls_log:
            with open(config.controls_log, "w") as f:
                f.writelines(f"{accel!r} {steer!r}\n" for accel, steer in bridge.stats.controls)
        log.info(f"{summary['ticks']} ticks, {len(summary['episodes'])} episodes, {summary['timeouts']} timeouts, "
                 f"{summary['steps_per_s']:.1f} steps/s")
        return summary
    finally:
        if bridge.view:
            bridge.view.close()
        bridge.destroy_node()
        rclpy.try_shutdown()
