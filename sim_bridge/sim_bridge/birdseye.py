"""An ego-centred, heading-up bird's-eye RGB camera: road surface, lane markings and vehicles, in numpy.

The static road is rasterised once into a map at twice the camera's resolution; each frame samples that map
through the ego's pose (one gather of H x W pixels) and draws the vehicles near the ego as oriented boxes. So a
frame costs about the same whatever the network's size, and it is a pure function of the poses (deterministic).
"""
import hashlib
import inspect
import math
import os
import sys
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

BACKGROUND = (70, 96, 62)     # grass / off-road
ROAD = (92, 92, 92)
MARKING = (228, 228, 228)
EGO = (60, 200, 70)
OTHER = (60, 110, 220)
# Dashed lane lines: metres painted, metres gap (close to German motorway markings, 6 m / 12 m, halved to show
# in a 32 m view).
DASH_ON_M, DASH_OFF_M = 3.0, 6.0
# The ego sits this far down the image by default: more road ahead than behind.
EGO_ROW_FRACTION = 0.65
# The road map's resolution is twice the camera's, up to this [px/m] (a motorway at 8 px/m is about 100 MB).
MAX_MAP_PPM = 8.0


def map_resolution(pixels_per_metre):
    """(map_ppm, marking_width [m]) of the road map behind a camera of `pixels_per_metre`: twice its resolution (at
    most MAX_MAP_PPM), and lane markings a camera pixel wide, at least 0.3 m."""
    return min(MAX_MAP_PPM, 2 * pixels_per_metre), max(0.3, 1.0 / pixels_per_metre)


@dataclass(frozen=True)
class Lane:
    """A lane's centre line (N x 2, metres, in driving direction), width and which borders carry markings."""
    shape: np.ndarray
    width: float
    # "solid", "dashed" or "" (no marking) for the lane's left and right border.
    left: str
    right: str

    @cached_property
    def _segments(self):
        """(start x, start y, dx, dy, length, distance along the line at the start) of each segment, as floats: a
        lane has a few points, for which plain Python beats numpy's per-call overhead (the SUMO backend projects
        the ego on several lanes a tick)."""
        points = self.shape.tolist()
        segments, along = [], 0.0
        for (ax, ay), (bx, by) in zip(points, points[1:]):
            length = math.hypot(bx - ax, by - ay)
            segments.append((ax, ay, bx - ax, by - ay, length, along))
            along += length
        return segments

    @cached_property
    def _bounds(self):
        (x0, y0), (x1, y1) = self.shape.min(axis=0).tolist(), self.shape.max(axis=0).tolist()
        return x0, y0, x1, y1

    def near(self, x, y, distance):
        """Whether (x, y) may lie within `distance` of the centre line (its bounding box grown by `distance`): a
        cheap test before `project`, never false for a point that is that close."""
        x0, y0, x1, y1 = self._bounds
        return x0 - distance <= x <= x1 + distance and y0 - distance <= y <= y1 + distance

    def project(self, x, y):
        """(distance along the centre line, signed offset to its left, heading of the segment) of the nearest
        point; of the first such segment where several are as near."""
        best = None
        for ax, ay, dx, dy, length, start in self._segments:
            t = min(max(((x - ax) * dx + (y - ay) * dy) / max(length * length, 1e-12), 0.0), 1.0)
            squared = (x - (ax + t * dx)) ** 2 + (y - (ay + t * dy)) ** 2
            if best is None or squared < best[0]:
                best = squared, t, ax, ay, dx, dy, length, start
        squared, t, ax, ay, dx, dy, length, start = best
        cross = dx * (y - ay) - dy * (x - ax)
        return start + t * length, math.sqrt(squared) * (1.0 if cross >= 0 else -1.0), math.atan2(dy, dx)


@dataclass(frozen=True)
class Box:
    """A vehicle footprint: centre (x, y), yaw [rad, counter-clockwise from +x], length and width [m]."""
    x: float
    y: float
    yaw: float
    length: float
    width: float


def inside_polygon(polygon, px, py):
    """Even-odd rule: which of the points (arrays or scalars px, py) lie inside the polygon (N x 2)."""
    inside = np.zeros(np.shape(px), bool)
    for (xa, ya), (xb, yb) in zip(polygon, np.roll(polygon, -1, axis=0)):
        crosses = (ya > py) != (yb > py)
        x_at = xa + (py - ya) * (xb - xa) / np.where(yb == ya, 1e-12, yb - ya)
        inside ^= crosses & (px < x_at)
    return inside


def _offset_polyline(shape, distance):
    """The polyline moved `distance` to its left, segment by segment (the corners do not matter at map scale)."""
    d = np.diff(shape, axis=0)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    return [(a + n * distance, b + n * distance) for a, b, n in zip(shape[:-1], shape[1:], normal)]


class RoadMap:
    """The static road raster of a network, `map_ppm` pixels per metre, row 0 at the largest y."""

    def __init__(self, lanes, polygons, bounds, map_ppm, marking_width):
        (x0, y0), (x1, y1) = bounds
        self.origin, self.ppm = (x0, y1), map_ppm
        self.height = int(np.ceil((y1 - y0) * map_ppm)) + 1
        self.width = int(np.ceil((x1 - x0) * map_ppm)) + 1
        self.pixels = np.empty((self.height, self.width, 3), np.uint8)
        self.pixels[:] = BACKGROUND
        for polygon in polygons:
            self._fill_polygon(np.asarray(polygon, float), ROAD)
        for lane in lanes:
            for a, b in zip(lane.shape[:-1], lane.shape[1:]):
                self._fill_capsule(a, b, lane.width / 2, ROAD)
        for lane in lanes:
            for side, style in ((1.0, lane.left), (-1.0, lane.right)):
                if style:
                    self._draw_line(_offset_polyline(lane.shape, side * lane.width / 2), marking_width / 2, style)

    @classmethod
    def from_pixels(cls, pixels, origin, ppm):
        """A map rasterised before (see cached_road_map)."""
        road_map = cls.__new__(cls)
        road_map.pixels, road_map.origin, road_map.ppm = pixels, origin, ppm
        road_map.height, road_map.width = pixels.shape[:2]
        return road_map

    def _window(self, xs, ys, margin):
        """Pixel index ranges and centre coordinates [m] of the pixels covering the box around the points."""
        c0 = max(0, int((min(xs) - margin - self.origin[0]) * self.ppm))
        c1 = min(self.width, int((max(xs) + margin - self.origin[0]) * self.ppm) + 2)
        r0 = max(0, int((self.origin[1] - max(ys) - margin) * self.ppm))
        r1 = min(self.height, int((self.origin[1] - min(ys) + margin) * self.ppm) + 2)
        cols = self.origin[0] + (np.arange(c0, c1) + 0.5) / self.ppm
        rows = self.origin[1] - (np.arange(r0, r1) + 0.5) / self.ppm
        px, py = np.meshgrid(cols, rows)
        return (slice(r0, r1), slice(c0, c1)), px, py

    def _fill_capsule(self, a, b, radius, colour, mask_fn=None):
        window, px, py = self._window((a[0], b[0]), (a[1], b[1]), radius)
        d = b - a
        t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / max(float(d @ d), 1e-12), 0.0, 1.0)
        inside = (px - a[0] - t * d[0]) ** 2 + (py - a[1] - t * d[1]) ** 2 <= radius ** 2
        if mask_fn is not None:
            inside &= mask_fn(t)
        self.pixels[window][inside] = colour

    def _draw_line(self, segments, half_width, style):
        travelled = 0.0
        for a, b in segments:
            length = float(np.hypot(*(b - a)))
            if style == "dashed":
                start = travelled
                self._fill_capsule(a, b, half_width, MARKING,
                                   lambda t, s=start, n=length: (s + t * n) % (DASH_ON_M + DASH_OFF_M) < DASH_ON_M)
            else:
                self._fill_capsule(a, b, half_width, MARKING)
            travelled += length

    def _fill_polygon(self, polygon, colour):
        """Fills the polygon, vectorised over its bounding box."""
        window, px, py = self._window(polygon[:, 0], polygon[:, 1], 0.0)
        self.pixels[window][inside_polygon(polygon, px, py)] = colour


def cached_road_map(folder, lanes, polygons, bounds, map_ppm, marking_width):
    """The RoadMap of these inputs, from `folder` when an earlier start saved it there (a large network takes
    seconds to rasterise), else rasterised and saved. The file is named by a digest of every input and of this
    module's code, so a changed network or renderer never reads a stale map."""
    digest = hashlib.sha256(inspect.getsource(sys.modules[__name__]).encode())
    for lane in lanes:
        digest.update(np.ascontiguousarray(lane.shape, float).tobytes())
        digest.update(f"{lane.width}|{lane.left}|{lane.right}".encode())
    for polygon in polygons:
        digest.update(np.ascontiguousarray(polygon, float).tobytes())
    digest.update(repr((bounds, map_ppm, marking_width)).encode())
    path = Path(folder) / f"road-map-{digest.hexdigest()[:16]}.npz"
    try:
        with np.load(path) as saved:
            return RoadMap.from_pixels(saved["pixels"], tuple(saved["origin"]), float(saved["ppm"]))
    except (OSError, KeyError, ValueError):
        pass
    road_map = RoadMap(lanes, polygons, bounds, map_ppm, marking_width)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.stem}.partial-{os.getpid()}.npz")
        np.savez_compressed(partial, pixels=road_map.pixels, origin=np.array(road_map.origin), ppm=road_map.ppm)
        os.replace(partial, path)  # atomic: two bridges saving at once both leave a whole file
    except OSError:
        pass  # a read-only cache costs the next start the rasterising, nothing else
    return road_map


class BirdsEyeCamera:
    """Samples a RoadMap around the ego, heading up, and draws vehicles; frames are (height, width, 3) uint8."""

    def __init__(self, road_map, width, height, pixels_per_metre, forward_ppm=None, ego_row=EGO_ROW_FRACTION):
        """`forward_ppm` (default `pixels_per_metre`) scales the image's rows alone: a car that follows at 1.5 s
        needs 30 m and more ahead in view, lane keeping needs the lateral resolution. `ego_row` is where the ego
        sits, as a fraction of the height from the top."""
        self.road_map = road_map
        rows, cols = np.mgrid[0:height, 0:width]
        # Pixel centres in the ego frame: forward (up the image) and left (toward column 0).
        self.forward = ((ego_row * height - 0.5 - rows) / (forward_ppm or pixels_per_metre)).ravel()
        self.left = ((width / 2 - 0.5 - cols) / pixels_per_metre).ravel()
        self.shape = (height, width, 3)
        self.radius = float(np.hypot(self.forward, self.left).max())

    def render(self, ego, others):
        """`ego` and `others` are Boxes in map coordinates; the ego is drawn last, on top."""
        c, s = np.cos(ego.yaw), np.sin(ego.yaw)
        wx = ego.x + self.forward * c - self.left * s
        wy = ego.y + self.forward * s + self.left * c
        m = self.road_map
        col = np.floor((wx - m.origin[0]) * m.ppm).astype(np.int64)
        row = np.floor((m.origin[1] - wy) * m.ppm).astype(np.int64)
        inside = (col >= 0) & (col < m.width) & (row >= 0) & (row < m.height)
        frame = np.empty((wx.size, 3), np.uint8)
        frame[:] = BACKGROUND
        frame[inside] = m.pixels[row[inside], col[inside]]
        reach = self.radius + 5.0
        for box, colour in [*((b, OTHER) for b in others), (ego, EGO)]:
            if abs(box.x - ego.x) > reach or abs(box.y - ego.y) > reach:
                continue
            bc, bs = np.cos(box.yaw), np.sin(box.yaw)
            dx, dy = wx - box.x, wy - box.y
            frame[(np.abs(dx * bc + dy * bs) <= box.length / 2) & (np.abs(dy * bc - dx * bs) <= box.width / 2)] = colour
        return frame.reshape(self.shape)


def birdseye_camera(road_map, config):
    """The camera a bridge config asks for over `road_map`: its size, zoom and framing."""
    return BirdsEyeCamera(road_map, config.image_width, config.image_height, config.pixels_per_metre,
                          config.birdseye_forward_ppm, config.birdseye_ego_row)
