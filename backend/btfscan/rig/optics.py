"""What a fixed camera sees of the sample plate: the lens (OpenCV's pinhole model with distortion), where the
camera stands relative to the stage, and the plate's layout (the sample, a frame of ArUco markers and a white
reference); plus the ChArUco board and the colour chart a lab mounts for calibration.

Contract: `plate_to_camera(kinematics, camera_pose, axes, mount)` is the rigid transform from plate coordinates to the
camera frame for a stage position. Plate coordinates: u along the sample's x axis, v along its y axis, in mm,
from the sample's centre; texel (row r, column c) of an N x N texture lies at u = (c + 0.5 - N/2) p,
v = (N/2 - r - 0.5) p with p the texel pitch, so a texture array is seen as the sample, not its mirror.

World frame as in `kinematics`: the camera looks from +X at the stage's centre, Z up. The camera frame is
OpenCV's: x to the image's right, y down, z along the optical axis.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from btfscan.rig.kinematics import Axes, Kinematics

Mat = NDArray[np.float64]

# the camera frame's axes (rows) in world coordinates, for a camera on +X looking at the origin, Z up
WORLD_TO_CAMERA = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
MARKER_DICT = cv2.aruco.DICT_4X4_50  # the plate's frame
BOARD_DICT = cv2.aruco.DICT_5X5_100  # the calibration board: another dictionary, so neither is taken for the other


@dataclass(frozen=True)
class Lens:
    """Intrinsics of a camera: focal lengths and principal point in pixels, OpenCV's distortion (k1, k2, p1, p2,
    k3) and the sensor's size. Defaults: a 10 mm lens on the Blackfly S BFS-U3-23S3C-C (1920 x 1200, 3.45 um)."""

    fx: float = 2900.0
    fy: float = 2900.0
    cx: float = 959.5
    cy: float = 599.5
    dist: tuple[float, float, float, float, float] = (-0.08, 0.05, 0.0, 0.0, 0.0)
    width: int = 1920
    height: int = 1200

    @property
    def matrix(self) -> Mat:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def coefficients(self) -> Mat:
        return np.array(self.dist, dtype=np.float64)

    def cropped(self, box: tuple[int, int, int, int]) -> Lens:
        """The same lens seen through the part (x0, y0, x1, y1) of the frame (the principal point moves)."""
        x0, y0, x1, y1 = box
        return replace(self, cx=self.cx - x0, cy=self.cy - y0, width=x1 - x0, height=y1 - y0)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "dist": list(self.dist)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Lens:
        return cls(**{**d, "dist": tuple(float(x) for x in d["dist"])})


@dataclass(frozen=True)
class Pose:
    """A rigid transform x' = R x + t (rotation as a Rodrigues vector, translation in mm)."""

    rvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tvec: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def rotation(self) -> Mat:
        r, _ = cv2.Rodrigues(np.asarray(self.rvec, dtype=np.float64))
        return np.asarray(r, dtype=np.float64)

    @classmethod
    def of(cls, rotation: Mat, translation: NDArray[np.floating]) -> Pose:
        r, _ = cv2.Rodrigues(np.asarray(rotation, dtype=np.float64))
        rv, tv = r.ravel(), np.asarray(translation, dtype=np.float64).ravel()
        return cls((float(rv[0]), float(rv[1]), float(rv[2])), (float(tv[0]), float(tv[1]), float(tv[2])))

    def to_dict(self) -> dict[str, list[float]]:
        return {"rvec": list(self.rvec), "tvec": list(self.tvec)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Pose:
        rv, tv = d["rvec"], d["tvec"]
        return cls((float(rv[0]), float(rv[1]), float(rv[2])), (float(tv[0]), float(tv[1]), float(tv[2])))


def nominal_camera_pose(distance_mm: float) -> Pose:
    """World -> camera for a camera `distance_mm` out on +X, looking at the stage's centre."""
    centre = np.array([distance_mm, 0.0, 0.0])
    return Pose.of(WORLD_TO_CAMERA, -WORLD_TO_CAMERA @ centre)


def plate_to_camera(kinematics: Kinematics, camera: Pose, axes: Axes, mount: Pose | None = None) -> Pose:
    """Plate -> camera at a stage position: the plate sits on the stage (offset by `mount`, in the sample frame),
    the stage turns it (`kinematics.orientation`), and `camera` maps the world into the camera frame."""
    stage = kinematics.orientation(axes)
    m = mount or Pose()
    rotation = camera.rotation @ stage @ m.rotation
    translation = camera.rotation @ (stage @ np.asarray(m.tvec)) + np.asarray(camera.tvec)
    return Pose.of(rotation, translation)


PRINT_MM = 0.1  # the plate's print is rastered at least this finely (about a camera pixel at the default lens)


@dataclass(frozen=True)
class Marker:
    id: int
    corners: Mat  # (4, 2) plate (u, v) of its corners, in ArUco's order (as printed: top left, then clockwise)


@dataclass(frozen=True)
class Plate:
    """The sample holder: a square sample of `sample_mm` in a frame of ArUco markers (DICT_4X4_50) printed
    on paper of reflectance `paper`, one frame slot holding a white reference of reflectance `white`."""

    texels: int = 512  # the texture grid's side
    sample_mm: float = 80.0
    paper: float = 0.80
    ink: float = 0.04
    white: float = 0.95

    @property
    def pitch(self) -> float:
        """mm per texel."""
        return self.sample_mm / self.texels

    @property
    def marker_texels(self) -> int:
        return self.texels // 8

    @property
    def gap_texels(self) -> int:
        return self.texels // 32

    @property
    def fine(self) -> int:
        """Print raster pixels per texel: a multiple of 3, so the 6 cells of a marker of texels/8 (an even number
        of) texels are whole pixels, and at least PRINT_MM fine so its edges stay sharp when drawn."""
        return 3 * math.ceil(self.pitch / (3 * PRINT_MM))

    @property
    def side_texels(self) -> int:
        """The plate raster's side: the sample, then a gap, a band of markers and a gap on every side."""
        return self.texels + 2 * (2 * self.gap_texels + self.marker_texels)

    @cached_property
    def slots(self) -> list[tuple[int, int]]:
        """Top-left (row, col) of every frame slot in the plate raster, clockwise from the top-left corner."""
        m, g, side = self.marker_texels, self.gap_texels, self.side_texels
        per_side = (side - g) // (m + g)
        start = (side - (per_side * (m + g) - g)) // 2
        far = side - g - m
        edge = [start + k * (m + g) for k in range(per_side)]
        top = [(g, c) for c in edge]
        right = [(r, far) for r in edge[1:]]
        bottom = [(far, c) for c in reversed(edge[:-1])]
        left = [(r, g) for r in reversed(edge[1:-1])]
        return top + right + bottom + left

    @property
    def white_index(self) -> int:
        """The white reference's slot: the middle of the top side, which stays in view at any roll."""
        m, g = self.marker_texels, self.gap_texels
        return ((self.side_texels - g) // (m + g)) // 2

    @property
    def white_slot(self) -> tuple[int, int]:
        return self.slots[self.white_index]

    @property
    def marker_slots(self) -> list[tuple[int, int]]:
        return [s for k, s in enumerate(self.slots) if k != self.white_index]

    def raster_uv(self, rows: NDArray[np.floating], cols: NDArray[np.floating]) -> tuple[Mat, Mat]:
        """Plate (u, v) of plate-raster positions (row, col measured in texels from the raster's top-left corner)."""
        half = self.side_texels / 2
        return (np.asarray(cols, dtype=np.float64) - half) * self.pitch, (half - np.asarray(rows)) * self.pitch

    @cached_property
    def markers(self) -> list[Marker]:
        out = []
        m = self.marker_texels
        for k, (r, c) in enumerate(self.marker_slots):
            rows = np.array([r, r, r + m, r + m], dtype=np.float64)
            cols = np.array([c, c + m, c + m, c], dtype=np.float64)
            u, v = self.raster_uv(rows, cols)
            out.append(Marker(k, np.stack([u, v], axis=1)))
        return out

    @cached_property
    def albedo(self) -> NDArray[np.float32]:
        """Reflectance of the plate outside the sample, `fine` raster pixels per texel; the sample's area is 0."""
        k, side, m, n = self.fine, self.side_texels, self.marker_texels, self.texels
        a = np.full((side * k, side * k), self.paper, np.float32)
        dictionary = cv2.aruco.getPredefinedDictionary(MARKER_DICT)
        for marker, (r, c) in zip(self.markers, self.marker_slots, strict=True):
            img = cv2.aruco.generateImageMarker(dictionary, marker.id, m * k)
            a[r * k : (r + m) * k, c * k : (c + m) * k] = np.where(img > 127, self.paper, self.ink)
        r, c = self.white_slot
        a[r * k : (r + m) * k, c * k : (c + m) * k] = self.white
        lo = (side - n) // 2
        a[lo * k : (lo + n) * k, lo * k : (lo + n) * k] = 0.0
        return a

    def white_box(self, margin: float = 0.2) -> tuple[float, float, float, float]:
        """(u0, u1, v0, v1) of the white reference's inner part (a `margin` fraction trimmed on every side)."""
        r, c = self.white_slot
        m = self.marker_texels
        rows = np.array([r + margin * m, r + (1 - margin) * m])
        cols = np.array([c + margin * m, c + (1 - margin) * m])
        u, v = self.raster_uv(rows, cols)
        return float(u.min()), float(u.max()), float(v.min()), float(v.max())

    def texel_uv(self, size: int | None = None, supersample: int = 1) -> tuple[Mat, Mat]:
        """Plate (u, v) of the sample's texel grid (size x size over the sample; `supersample` points per texel
        along each axis, at the centres of its sub-texels)."""
        n = (size or self.texels) * supersample
        step = self.sample_mm / n
        centres = (np.arange(n) + 0.5) * step - self.sample_mm / 2
        u, v = np.meshgrid(centres, -centres)
        return u, v


@dataclass(frozen=True)
class Board:
    """A ChArUco calibration board (DICT_5X5_100), mounted on the stage where the plate goes, centred."""

    squares: tuple[int, int] = (11, 8)
    square_mm: float = 14.0
    marker_mm: float = 10.5
    paper: float = 0.80
    ink: float = 0.04
    pitch: float = 0.05  # mm per raster pixel (every square and marker cell a whole number of them)

    @cached_property
    def charuco(self) -> Any:
        dictionary = cv2.aruco.getPredefinedDictionary(BOARD_DICT)
        return cv2.aruco.CharucoBoard(self.squares, self.square_mm, self.marker_mm, dictionary)

    @property
    def size_mm(self) -> tuple[float, float]:
        return self.squares[0] * self.square_mm, self.squares[1] * self.square_mm

    @cached_property
    def albedo(self) -> NDArray[np.float32]:
        w, h = (round(s / self.pitch) for s in self.size_mm)
        img = self.charuco.generateImage((w, h), marginSize=0, borderBits=1)
        return np.where(img > 127, self.paper, self.ink).astype(np.float32)


@dataclass(frozen=True)
class Chart:
    """A colour chart of 4 x 6 patches of known linear Rec. 709 reflectance, mounted like the plate."""

    patch_mm: float = 14.0
    reflectances: tuple[tuple[float, float, float], ...] = field(
        default=(
            (0.17, 0.09, 0.06), (0.55, 0.33, 0.26), (0.11, 0.19, 0.33), (0.10, 0.14, 0.06),
            (0.24, 0.22, 0.43), (0.13, 0.51, 0.41), (0.68, 0.20, 0.03), (0.06, 0.10, 0.39),
            (0.52, 0.09, 0.12), (0.10, 0.04, 0.14), (0.34, 0.50, 0.05), (0.74, 0.36, 0.02),
            (0.02, 0.05, 0.29), (0.05, 0.29, 0.07), (0.43, 0.03, 0.04), (0.78, 0.58, 0.01),
            (0.49, 0.09, 0.29), (0.00, 0.24, 0.38), (0.88, 0.88, 0.86), (0.58, 0.59, 0.59),
            (0.36, 0.36, 0.36), (0.19, 0.19, 0.19), (0.09, 0.09, 0.09), (0.03, 0.03, 0.03),
        )
    )  # fmt: skip
    rows: int = 4
    cols: int = 6

    def patch_centres(self) -> Mat:
        """Plate (u, v) of every patch's centre, row by row from the top left."""
        r, c = np.mgrid[0 : self.rows, 0 : self.cols]
        u = (c.ravel() + 0.5 - self.cols / 2) * self.patch_mm
        v = (self.rows / 2 - r.ravel() - 0.5) * self.patch_mm
        return np.stack([u, v], axis=1)
