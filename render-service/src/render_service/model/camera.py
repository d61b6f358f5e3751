"""Cameras without OpenGL: the workstation's orbit camera, the Cardboard head-pose stereo camera, and the
per-eye views (position, orientation, frustum) both hand to the renderers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

Vec = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Eye:
    """One view of a frame: where the eye is, where it looks, and its frustum as tangents of the half-angles
    (left and bottom negative; asymmetric for stereo). ``viewport`` is (x, width) within the frame, in pixels."""

    position: Vec
    right: Vec
    up: Vec
    forward: Vec
    tan_left: float
    tan_right: float
    tan_bottom: float
    tan_top: float
    viewport: tuple[int, int]

    def rays(self, height: int) -> tuple[Vec, Vec]:
        """Origin (3,) and unit directions (height, width, 3) through this eye's pixel centres, row 0 at the top."""
        width = self.viewport[1]
        xs = self.tan_left + (np.arange(width) + 0.5) / width * (self.tan_right - self.tan_left)
        ys = self.tan_top - (np.arange(height) + 0.5) / height * (self.tan_top - self.tan_bottom)
        d = self.forward + xs[None, :, None] * self.right + ys[:, None, None] * self.up
        return self.position, d / np.linalg.norm(d, axis=-1, keepdims=True)

    def project(self, point: Sequence[float], height: int) -> tuple[float, float]:
        """Frame pixel coordinates (x, y from the top-left corner) where a world point appears."""
        v = np.asarray(point, dtype=np.float64) - self.position
        z = float(v @ self.forward)
        x, y = float(v @ self.right) / z, float(v @ self.up) / z
        x0, width = self.viewport
        return (x0 + (x - self.tan_left) / (self.tan_right - self.tan_left) * width,
                (self.tan_top - y) / (self.tan_top - self.tan_bottom) * height)  # fmt: skip


class Camera(Protocol):
    """Anything that lays out the eyes of a frame of a given size."""

    def eyes(self, width: int, height: int) -> list[Eye]: ...

    @property
    def focus(self) -> tuple[float, float, float]: ...


@dataclass(frozen=True)
class OrbitCamera:
    """Looks at ``target`` from ``distance`` mm; azimuth 0 looks from the patient's front (anterior),
    90 from their left; elevation 90 looks down from above. Superior is up on screen."""

    target: tuple[float, float, float]
    azimuth_deg: float = 0.0
    elevation_deg: float = 0.0
    distance_mm: float = 400.0
    fov_y_deg: float = 30.0

    @property
    def focus(self) -> tuple[float, float, float]:
        return self.target

    @classmethod
    def framing(cls, target: tuple[float, float, float], radius_mm: float, azimuth_deg: float, elevation_deg: float,
                scale: float = 1.0, fov_y_deg: float = 30.0) -> OrbitCamera:  # fmt: skip
        """A camera far enough that a sphere of ``radius_mm`` round the target fills the view with 5 % to spare
        (``scale`` < 1 zooms in)."""
        distance = scale * 1.05 * radius_mm / math.sin(math.radians(fov_y_deg / 2))
        return cls(target, azimuth_deg, elevation_deg, distance, fov_y_deg)

    def basis(self) -> tuple[Vec, Vec, Vec, Vec]:
        """Eye position, and the screen right, screen up and forward unit vectors (world)."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        # From the front (+y, anterior) turning towards the patient's left (-x) as azimuth grows.
        offset = np.array([-math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
        eye = np.asarray(self.target, dtype=np.float64) + self.distance_mm * offset
        forward = -offset
        world_up = np.array([0.0, 0.0, 1.0]) if abs(el) < math.radians(89.9) else np.array([0.0, 1.0, 0.0])
        right = np.cross(forward, world_up)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return eye, right, up, forward

    def eyes(self, width: int, height: int) -> list[Eye]:
        """One symmetric view filling the frame."""
        eye, right, up, forward = self.basis()
        tan_y = math.tan(math.radians(self.fov_y_deg) / 2)
        tan_x = tan_y * width / height
        return [Eye(eye, right, up, forward, -tan_x, tan_x, -tan_y, tan_y, (0, width))]

    def rays(self, width: int, height: int) -> tuple[Vec, Vec]:
        """Origin (3,) and unit directions (height, width, 3) through pixel centres, row 0 at the top."""
        return self.eyes(width, height)[0].rays(height)


# The head frame (as WebXR and DeviceOrientation-derived quaternions use it): x right, y up, z backwards.
# At the identity pose the viewer faces the patient from the front, as the orbit camera at azimuth 0:
# head right = patient's left (−x), head up = superior (+z), head backwards = anterior (+y).
HEAD_TO_WORLD = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def quaternion_matrix(q: Sequence[float]) -> Vec:
    """Rotation matrix of a unit quaternion (w, x, y, z); normalised first, refused when zero or not finite."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"orientation must be a non-zero unit quaternion (w, x, y, z), got {tuple(q)}")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """The rotation b followed by a (Hamilton product a·b), both (w, x, y, z)."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)  # fmt: skip


def relative_to(pose: Sequence[float], straight_ahead: Sequence[float]) -> tuple[float, float, float, float]:
    """The head orientation relative to a recentred straight-ahead orientation: conj(straight_ahead)·pose."""
    w, x, y, z = (float(v) for v in straight_ahead)
    n = w * w + x * x + y * y + z * z
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"straight-ahead orientation must be a non-zero quaternion, got {tuple(straight_ahead)}")
    return quaternion_multiply((w / n, -x / n, -y / n, -z / n), pose)


def start_frame_to_world(straight_ahead: Sequence[float]) -> Vec:
    """The rotation from a headset's start frame (its reference space: x right, y up, z backwards) to world axes,
    with ``straight_ahead`` (the recentred orientation) facing the patient from the front."""
    w, x, y, z = (float(v) for v in straight_ahead)
    return HEAD_TO_WORLD @ quaternion_matrix((w, -x, -y, -z))


def head_offset(position_mm: Sequence[float], straight_ahead: Sequence[float]) -> tuple[float, float, float]:
    """A 6-DoF head offset given in the viewing frame (x right, y up, z backwards, at the recentred straight-ahead
    pose), in world mm: where the head moved, for ``HeadPoseCamera.position``."""
    world = start_frame_to_world(straight_ahead) @ np.asarray(position_mm, dtype=np.float64)
    return (float(world[0]), float(world[1]), float(world[2]))


def placement_in_world(rotation: Sequence[float], offset_mm: Sequence[float], straight_ahead: Sequence[float]
                       ) -> tuple[tuple[float, ...], tuple[float, float, float]]:  # fmt: skip
    """A headset's placement (a rigid motion of the head's start frame: x right, y up, z backwards, turned by
    ``straight_ahead``, as ``head_offset`` takes positions) in world terms: the rotation (row-major 3×3) about the
    head's start and the shift (mm), for ``HeadPoseCamera.placement``."""
    to_world = start_frame_to_world(straight_ahead)
    turn = to_world @ quaternion_matrix(rotation) @ to_world.T
    shift = to_world @ np.asarray(offset_mm, dtype=np.float64)
    return tuple(float(v) for v in turn.ravel()), (float(shift[0]), float(shift[1]), float(shift[2]))


@dataclass(frozen=True)
class HeadPoseCamera:
    """Cardboard stereo: a head at ``anchor`` + ``position`` (world mm; the anchor sits ``distance_mm`` in front
    of the patient's ``target``, as the orbit camera at azimuth 0), turned by ``orientation`` (a unit quaternion
    w, x, y, z from the head frame — x right, y up, z backwards — to the viewing frame). Two eyes ``ipd_mm``
    apart, each with its own asymmetric frustum, side by side in one frame (left eye on the left).

    ``fov_deg`` is the left eye's (outer, inner, down, up) half-angles; the right eye mirrors it. The default
    is a typical Cardboard v2 on a 6-inch phone; clients send their own viewer's values.
    """

    target: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance_mm: float = 400.0
    ipd_mm: float = 63.0
    fov_deg: tuple[float, float, float, float] = (50.0, 40.0, 45.0, 45.0)
    seq: int = 0  # the client's pose sequence number, returned with the frame
    # A headset's own eyes (WebXR views): each its offset in the head frame (mm) and its frustum tangents (left,
    # right, bottom, top); they replace ipd_mm and fov_deg.
    views: tuple[tuple[tuple[float, float, float], tuple[float, float, float, float]], ...] | None = None
    # Where a headset's hands moved the volume: a rotation (row-major 3×3) about the anchor and a shift (world mm),
    # from ``placement_in_world``; the volume stays put and the head moves the other way.
    placement: tuple[tuple[float, ...], tuple[float, float, float]] | None = None

    @property
    def focus(self) -> tuple[float, float, float]:
        return self.target

    def head(self) -> tuple[Vec, Vec]:
        """Head centre (world) and head→world rotation (columns: right, up, backwards)."""
        rot = HEAD_TO_WORLD @ quaternion_matrix(self.orientation)
        anchor = np.asarray(self.target, dtype=np.float64) + np.array([0.0, self.distance_mm, 0.0])
        centre = anchor + np.asarray(self.position, dtype=np.float64)
        if self.placement is None:
            return centre, rot
        turn = np.asarray(self.placement[0], dtype=np.float64).reshape(3, 3)
        shift = np.asarray(self.placement[1], dtype=np.float64)
        # The volume moved by x -> anchor + turn (x - anchor) + shift: the head moves by its inverse.
        return anchor + turn.T @ (centre - anchor - shift), turn.T @ rot

    def eyes(self, width: int, height: int) -> list[Eye]:
        """Left and right eye, each half the frame wide."""
        centre, rot = self.head()
        right, up, forward = rot[:, 0], rot[:, 1], -rot[:, 2]
        half = width // 2
        if self.views is not None:
            places = ((0, half), (half, width - half))
            return [Eye(centre + rot @ np.asarray(offset, dtype=np.float64), right, up, forward, *tans, place)
                    for (offset, tans), place in zip(self.views, places, strict=True)]  # fmt: skip
        outer, inner, down, top = (math.tan(math.radians(a)) for a in self.fov_deg)
        left_eye = Eye(centre - right * self.ipd_mm / 2, right, up, forward, -outer, inner, -down, top, (0, half))
        right_eye = Eye(
            centre + right * self.ipd_mm / 2, right, up, forward, -inner, outer, -down, top, (half, width - half)
        )
        return [left_eye, right_eye]


def frame_rays(camera: Camera, width: int, height: int) -> list[tuple[Eye, Vec, Vec]]:
    """Every eye of a frame with its rays (origin, directions (height, eye width, 3))."""
    return [(eye, *eye.rays(height)) for eye in camera.eyes(width, height)]
