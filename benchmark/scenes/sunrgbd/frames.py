"""SUN RGB-D frames to ours: the upright world, the camera, a box from an annotation polygon, the layout.

A JSON point ``p = (X, Y, Z)`` is ``p_up = M p = (X, Z, -Y)`` in the world (the upright frame: x right,
y forward, z up; metres) and ``p_cam = E^T p`` in the OpenCV camera, so the camera sits at the world origin
with ``R = E^T M^T`` (world -> camera). ``K`` then projects exactly as the toolbox's ``project3dPtsTo2d``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from benchmark.scenes.model import Box, Camera, Layout
from benchmark.scenes.sunrgbd.files import SkipScene

# p_up = M @ p_json: SUN RGB-D annotation frame (X right, Y down, Z forward) -> upright world (x, y, z up).
M_UPRIGHT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def box_from_polygon(X, Z, ymin: float, ymax: float) -> Box:
    """The upright box of an annotation polygon (any winding): the minimum-area rectangle of its (X, Z) points.

    ``cv2.minAreaRect`` finds the rectangle (in float32); one of its sides lies along a hull edge, so the
    axis is then taken from the polygon edge nearest its angle and the extents measured in float64. The
    yaw is brought into [-45, 45) degrees."""
    import cv2

    pts = np.stack([np.asarray(X, float), np.asarray(Z, float)], axis=1)  # upright (x, y)
    pts32 = pts.astype(np.float32)
    hull = pts[cv2.convexHull(pts32, returnPoints=False).reshape(-1)]  # in order around the hull, float64
    edges = np.roll(hull, -1, axis=0) - hull
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    if not np.any(lengths > 1e-9):
        raise ValueError("all polygon points coincide")
    (_, _), (_, _), angle = cv2.minAreaRect(pts32)
    target = math.radians(angle)
    best, u = math.inf, None
    for e, length in zip(edges, lengths):
        if length <= 1e-9:
            continue
        off = abs(math.remainder(math.atan2(e[1], e[0]) - target, math.pi / 2))  # angle to the side, mod 90
        if off < best - 1e-12:
            best, u = off, e / length
    v = np.array([-u[1], u[0]])
    a, b = pts @ u, pts @ v
    centre_xy = u * (a.max() + a.min()) / 2 + v * (b.max() + b.min()) / 2
    hx, hy = (a.max() - a.min()) / 2, (b.max() - b.min()) / 2
    yaw = math.atan2(u[1], u[0])
    k = math.floor((yaw + math.pi / 4) / (math.pi / 2))  # bring yaw into [-45, 45) degrees
    yaw -= k * math.pi / 2
    if k % 2:
        hx, hy = hy, hx
    z0, z1 = -ymax, -ymin  # Y is down: Ymax is the bottom
    return Box(np.array([centre_xy[0], centre_xy[1], (z0 + z1) / 2]), np.array([hx, hy, (z1 - z0) / 2]), yaw)


def camera_from_extrinsics(K: np.ndarray, E: np.ndarray, width: int, height: int) -> Camera:
    """The camera at the world origin with R = E^T M^T (world -> OpenCV camera)."""
    return Camera(width, height, np.asarray(K, float), np.zeros(3), E.T @ M_UPRIGHT.T)


def orthonormalise(E: np.ndarray, path: Path) -> np.ndarray:
    """The rotation nearest to ``E`` (SVD); SkipScene if ``E`` is far from one."""
    U, _, Vt = np.linalg.svd(E)
    R = U @ Vt
    if np.linalg.det(R) < 0 or np.abs(R - E).max() > 0.05:
        raise SkipScene("bad extrinsics", f"{path}: the 3x3 part is not a rotation")
    return R


def kept_edges(poly: np.ndarray, camera_xy: np.ndarray, radius: float) -> set[int]:
    """Indices i of the polygon edges (i, i+1) that become walls: all but the two at the vertex at the camera
    (the vertex nearest the camera, if within ``radius``) and degenerate ones."""
    n = len(poly)
    dist = np.hypot(*(poly - camera_xy).T)
    cam_vertex = int(np.argmin(dist)) if dist.min() <= radius else -1
    return {i for i in range(n) if cam_vertex not in (i, (i + 1) % n)
            and np.hypot(*(poly[(i + 1) % n] - poly[i])) >= 1e-6}


def layout_from_room(room: dict, camera_xy: np.ndarray, radius: float, where: str) -> Layout:
    """Floor polygon, floor and ceiling heights and walls of a layout 'room' entry."""
    try:
        poly = room["polygon"][0]
        pts = np.stack([np.asarray(poly["X"], float), np.asarray(poly["Z"], float)], axis=1)
        floor_z, ceiling_z = -float(poly["Ymax"]), -float(poly["Ymin"])
    except (KeyError, IndexError, TypeError, ValueError):
        raise SkipScene("bad layout", f"{where}: the room entry has no polygon with X, Z, Ymin, Ymax") from None
    if len(pts) < 3 or not np.all(np.isfinite(pts)) or not (ceiling_z > floor_z):
        raise SkipScene("bad layout", f"{where}: the room needs >= 3 points and Ymin above Ymax")
    walls = [np.stack([pts[i], pts[(i + 1) % len(pts)]]) for i in sorted(kept_edges(pts, camera_xy, radius))]
    return Layout(floor_z, ceiling_z, pts, walls)
