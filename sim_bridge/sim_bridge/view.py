"""`sim-bridge --foxglove [ADDR:]PORT`: the simulator's own view for Foxglove or Lichtblick, served with the Foxglove
SDK's server. `/sim/scene` is every vehicle the simulator has around the ego as a box (a foxglove.SceneUpdate in
the `map` frame, the odometry's; the ego green, the others blue), `/sim/camera` the frame the bridge publishes (a
foxglove.RawImage). The node's own server (`sf-rssm drive --foxglove`) shows the ego and the one vehicle its radar
reports; the bridge knows them all.

A message is built only while a client subscribes to its channel, and the SDK queues per client and drops a slow
client's oldest messages, so a viewer costs the lockstep loop nothing when none is connected and never blocks it.
"""
import math

import foxglove
from foxglove import messages as fg
from foxglove.channels import RawImageChannel, SceneUpdateChannel

from .config import ConfigError, parse_address

SCENE_TOPIC, CAMERA_TOPIC = "/sim/scene", "/sim/camera"
# Messages the SDK keeps per client before it drops that client's oldest.
CLIENT_BACKLOG = 256
EGO_COLOR, OTHER_COLOR = fg.Color(r=0.24, g=0.78, b=0.27, a=1.0), fg.Color(r=0.24, g=0.43, b=0.86, a=1.0)
CAR_HEIGHT_M = 1.5


def box_entity(name, box, color, timestamp):
    half = box.yaw / 2.0
    pose = fg.Pose(position=fg.Vector3(x=box.x, y=box.y, z=CAR_HEIGHT_M / 2),
                   orientation=fg.Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)))
    cube = fg.CubePrimitive(pose=pose, size=fg.Vector3(x=box.length, y=box.width, z=CAR_HEIGHT_M), color=color)
    return fg.SceneEntity(timestamp=timestamp, frame_id="map", id=name, cubes=[cube])


class SimView:
    """The bridge's Foxglove server and its two channels."""

    def __init__(self, address):
        host, port = parse_address(address)
        self.context = foxglove.Context()
        self.scene = SceneUpdateChannel(SCENE_TOPIC, context=self.context)
        self.camera = RawImageChannel(CAMERA_TOPIC, context=self.context)
        try:
            self.server = foxglove.start_server(name="sim_bridge", host=host, port=port, context=self.context,
                                                message_backlog_size=CLIENT_BACKLOG)
        except Exception as e:  # the SDK raises its own error types for a taken port or a bad address
            raise ConfigError(f"cannot serve Foxglove on {host}:{port}: {e}") from e
        self.host, self.port = host, self.server.port

    def tick(self, stamp, backend, frame, camera_frame_id):
        """Logs one tick: the backend's footprints (asked for only while the scene is watched) and the camera."""
        timestamp = fg.Timestamp(sec=stamp.sec, nsec=stamp.nanosec)
        log_time = stamp.sec * 1_000_000_000 + stamp.nanosec
        if self.scene.has_sinks():
            ego, others = backend.footprints()
            entities = [box_entity("ego", ego, EGO_COLOR, timestamp)]
            entities += [box_entity(f"vehicle{i}", box, OTHER_COLOR, timestamp) for i, box in enumerate(others)]
            # Each tick replaces the scene: vehicles that left it (or a finished episode's) disappear.
            clear = fg.SceneEntityDeletion(timestamp=timestamp, type=fg.SceneEntityDeletionType.All)
            self.scene.log(fg.SceneUpdate(deletions=[clear], entities=entities), log_time=log_time)
        if self.camera.has_sinks():
            height, width, _ = frame.shape
            self.camera.log(fg.RawImage(timestamp=timestamp, frame_id=camera_frame_id, width=width, height=height,
                                     encoding="rgb8", step=width * 3, data=frame.tobytes()), log_time=log_time)

    def close(self):
        self.server.stop()
