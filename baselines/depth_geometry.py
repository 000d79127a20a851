"""``depth_geometry``: beyond the paper, the room's geometry read from the depth image, then gradient-boosted trees.

The paper's ``_depth`` networks get the depth as a fifth image channel and must learn from 13k pushes that a
wall 20 cm ahead of the object stops it. This model reads the same inputs (the depth image, the query object's
2D box, the impact pixel and the force) and measures the geometry the push meets directly, in metres and in
the push's own frame, before anything is learned:

1. **Back-projection.** Every second pixel of the source-resolution depth (uint16 mm, 0 = no reading) is lifted
   to a 3-D point with the camera's intrinsics ``K`` and its rotation to the gravity-aligned frame ``R`` (the
   ``camera`` block of ``scene.json``: what an RGB-D frame comes with, SUN RGB-D's ``intrinsics`` and
   ``Rtilt``; the force's azimuth is given in that frame). Nothing else of ``scene.json`` is read: no box, wall or
   support. The floor is the ``FLOOR_PERCENTILE`` percentile of the points' heights.
2. **The pushed object.** The impact point is the impact pixel's own 3-D point (the median of the valid pixels
   within 2 px). The object's points are the 2D box's pixels whose depth is within ``OBJECT_DEPTH_M`` of the
   impact pixel's (or the box's width in metres, if larger) and which lie within that distance of the impact
   point horizontally. Their lowest heights give the bottom (``BOTTOM_PERCENTILE``: the surface it stands on),
   and in the push frame (``u`` along the push, ``n`` 90 degrees counter-clockwise of it, both horizontal, origin at the
   impact point) their spread gives the extents and the lever arm.
3. **The corridor ahead.** Every scene point that is not the object's is binned into three lanes (centre
   ``|n| < LANE_M``, left, right; ``LANE_M`` wide each) of ``BIN_M`` bins along ``u`` from 0 to ``AHEAD_M``. Per
   cell: the highest point above the object's bottom (an obstacle: a wall, another object; 0 when the cell
   holds only floor or support, missing when the camera sees nothing there) and, in the centre lane, the share
   of points within ``SUPPORT_TOL_M`` of the bottom height (the support surface continues) and whether any
   point lies more than ``DROP_M`` below it (an edge). From these, the distances to the first obstacle taller
   than ``OBSTACLE_M`` (centre lane and all three) and to the first drop, ``AHEAD_M`` when there is none.

Features (``FEATURES``, one row per push; missing values are NaN, which the trees route on their own):
the force (``azimuth_sin``, ``azimuth_cos``, ``azimuth_residual_deg``, ``impulse``); the view (``impact_depth``,
``box_w_m``, ``box_h_m``, ``box_aspect``, ``impact_box_u``, ``impact_box_v``: the impact pixel's place in its box,
-0.5..0.5); the object (``impact_above_floor``, ``bottom_above_floor``, ``object_height``, ``impact_height``,
``impact_height_frac``, ``extent_ahead``, ``extent_behind``, ``extent_across``, ``lever_across``,
``lever_across_frac``, ``n_object_points``); the distances (``obstacle_m``, ``obstacle_cone_m``, ``drop_m``, each
also less ``extent_ahead`` as ``*_gap``); with ``cells=True`` also the cells themselves (``obst_{lane}_{k}``,
``support_{k}``, ``drop_{k}``). On the validation split neither the cells nor the two distances to the first
edge (``drop_m``, ``drop_gap``) bought anything, so both are off: the registered model reads 25 numbers
(``model_kwargs.cells=true`` / ``drops=true`` put them back).

Learning is ``scene_features``': the labels rotated into the force's 45-degree azimuth class, the 64 most frequent
training sequences as classes, scikit-learn's ``HistGradientBoostingClassifier`` (its settings, all keyword
arguments; no categorical feature: the category is not an input). Defaults chosen on the validation split
(``experiments/depth_geometry_val.py``; docs/models.md, "depth_geometry").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.rules import azimuth_class
from baselines.scene_features import SceneFeatures
from benchmark.files.images import read_depth
from benchmark.registry import register_rule
from benchmark.scenes.model import load_scene

STRIDE = 2  # every second pixel of the source depth is back-projected
FLOOR_PERCENTILE = 1.0  # the floor's height: this percentile of the points' heights
OBJECT_DEPTH_M = 0.35  # the object's points: within this depth (and horizontal distance) of the impact point
BOTTOM_PERCENTILE = 3.0  # the object's bottom: this percentile of its points' heights
AHEAD_M = 1.6  # the corridor ahead of the impact point, metres
BIN_M = 0.1  # its bins along the push
LANE_M = 0.2  # lane width across the push: centre |n| < LANE_M, left / right LANE_M .. 3 LANE_M
SUPPORT_TOL_M = 0.03  # a point within this of the bottom's height is the support surface
DROP_M = 0.08  # a point this far below the bottom is past an edge
OBSTACLE_M = 0.05  # a cell whose highest point stands this far above the bottom holds an obstacle
N_BINS = round(AHEAD_M / BIN_M)
LANES = ("centre", "left", "right")

FEATURES = (
    "azimuth_sin", "azimuth_cos", "azimuth_residual_deg", "impulse",
    "impact_depth", "box_w_m", "box_h_m", "box_aspect", "impact_box_u", "impact_box_v",
    "impact_above_floor", "bottom_above_floor", "object_height", "impact_height", "impact_height_frac",
    "extent_ahead", "extent_behind", "extent_across", "lever_across", "lever_across_frac", "n_object_points",
    "obstacle_m", "obstacle_cone_m", "drop_m", "obstacle_gap", "obstacle_cone_gap", "drop_gap",
    *(f"obst_{lane}_{k}" for lane in LANES for k in range(N_BINS)),
    *(f"support_{k}" for k in range(N_BINS)),
    *(f"drop_{k}" for k in range(N_BINS)),
)
FEATURE_INDEX = {name: i for i, name in enumerate(FEATURES)}  # a feature's column in a row
CELLS = tuple(f for f in FEATURES if f.rsplit("_", 1)[-1].isdigit())  # the per-cell numbers: with cells=True only
DROPS = ("drop_m", "drop_gap")  # the distances to the first edge: with drops=True only


# ---------------------------------------------------------------------------------------------- geometry


def back_project(depth_mm: np.ndarray, K: np.ndarray, R: np.ndarray, position: np.ndarray,
                 stride: int = STRIDE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The valid pixels of every ``stride``-th row and column of ``depth_mm`` (H, W) as world points (N, 3), their
    camera depths (N,) m and their (column, row) pixels (N, 2). Pixel (row i, column j) is the ray through
    (j + 0.5, i + 0.5); ``R`` maps world to camera (OpenCV axes), so a camera point ``p`` is the world point
    ``R^T p + position``."""
    h, w = depth_mm.shape
    rows, cols = np.mgrid[0:h:stride, 0:w:stride]
    z = depth_mm[rows, cols].astype(np.float64) / 1000.0
    ok = z > 0
    z, cols, rows = z[ok], cols[ok], rows[ok]
    u, v = cols + 0.5, rows + 0.5
    Kinv = np.linalg.inv(np.asarray(K, np.float64))
    cam = np.stack([u, v, np.ones_like(u)], axis=1) @ Kinv.T * z[:, None]  # (N, 3) camera frame
    return cam @ np.asarray(R, np.float64) + np.asarray(position, np.float64), z, np.stack([cols, rows], axis=1)


class DepthScene:
    """One image's back-projected points, kept for all of its pushes."""

    def __init__(self, depth_mm: np.ndarray, K, R, position):
        self.depth_mm = depth_mm
        self.K = np.asarray(K, np.float64)
        self.K_inv = np.linalg.inv(self.K)
        self.R = np.asarray(R, np.float64)
        self.position = np.asarray(position, np.float64)
        self.points, self.z, self.pix = back_project(depth_mm, self.K, self.R, self.position)  # pix: column, row
        self.floor = float(np.percentile(self.points[:, 2], FLOOR_PERCENTILE)) if len(self.points) else 0.0

    def pixel_point(self, u: int, v: int) -> tuple[np.ndarray, float] | None:
        """The world point and depth (m) of pixel (column u, row v): the median of the valid depths within 2 px."""
        h, w = self.depth_mm.shape
        patch = self.depth_mm[max(0, v - 2):min(h, v + 3), max(0, u - 2):min(w, u + 3)]
        valid = patch[patch > 0]
        if valid.size == 0:
            return None
        z = float(np.median(valid)) / 1000.0
        cam = self.K_inv @ np.array([u + 0.5, v + 0.5, 1.0]) * z
        return cam @ self.R + self.position, z


def push_features(scene: DepthScene, box, impact_uv, azimuth_deg: float, impulse: float) -> np.ndarray:
    """The ``FEATURES`` row (float64, NaN where unknown) of one push seen in ``scene``."""
    out = np.full(len(FEATURES), np.nan)
    f = FEATURE_INDEX
    a = np.deg2rad(azimuth_deg)
    k = azimuth_class(np.array([azimuth_deg]))[0]
    out[f["azimuth_sin"]], out[f["azimuth_cos"]] = np.sin(a), np.cos(a)
    out[f["azimuth_residual_deg"]] = (azimuth_deg - 45.0 * k + 180.0) % 360.0 - 180.0
    out[f["impulse"]] = impulse
    x0, y0, x1, y1 = (float(b) for b in box)
    u, v = int(impact_uv[0]), int(impact_uv[1])
    out[f["impact_box_u"]] = (u + 0.5 - (x0 + x1) / 2) / max(x1 - x0, 1.0)
    out[f["impact_box_v"]] = (v + 0.5 - (y0 + y1) / 2) / max(y1 - y0, 1.0)
    out[f["box_aspect"]] = (y1 - y0) / max(x1 - x0, 1.0)
    hit = scene.pixel_point(u, v)
    if hit is None or len(scene.points) == 0:
        return out
    p0, d0 = hit
    focal = float(scene.K[0, 0])
    box_w, box_h = (x1 - x0) * d0 / focal, (y1 - y0) * d0 / focal
    out[f["impact_depth"]], out[f["box_w_m"]], out[f["box_h_m"]] = d0, box_w, box_h
    out[f["impact_above_floor"]] = p0[2] - scene.floor

    along = np.array([np.cos(a), np.sin(a)])
    across = np.array([-np.sin(a), np.cos(a)])
    rel = scene.points[:, :2] - p0[:2]
    s, n = rel @ along, rel @ across  # (N,) metres along / across the push from the impact point
    reach = max(OBJECT_DEPTH_M, box_w)
    in_box = ((scene.pix[:, 0] >= x0) & (scene.pix[:, 0] < x1) & (scene.pix[:, 1] >= y0) & (scene.pix[:, 1] < y1))
    obj = in_box & (np.abs(scene.z - d0) < reach) & (np.hypot(s, n) < reach)
    heights = scene.points[:, 2]
    if obj.sum() >= 3:
        bottom = float(np.percentile(heights[obj], BOTTOM_PERCENTILE))
        top = float(heights[obj].max())
        so, no = s[obj], n[obj]
        ahead, behind = float(np.percentile(so, 95)), float(-np.percentile(so, 5))
        lo, hi = np.percentile(no, [5, 95])
        centre_n = float((lo + hi) / 2)
        half_across = float(max((hi - lo) / 2, 1e-3))
    else:
        bottom, top, ahead, behind, centre_n, half_across = p0[2], p0[2], 0.0, 0.0, 0.0, 1e-3
    out[f["n_object_points"]] = float(obj.sum())
    out[f["bottom_above_floor"]] = bottom - scene.floor
    out[f["object_height"]] = top - bottom
    out[f["impact_height"]] = p0[2] - bottom
    out[f["impact_height_frac"]] = (p0[2] - bottom) / max(top - bottom, 1e-3)
    out[f["extent_ahead"]], out[f["extent_behind"]], out[f["extent_across"]] = ahead, behind, half_across
    out[f["lever_across"]] = -centre_n  # the impact point's offset from the object's middle, across the push
    out[f["lever_across_frac"]] = -centre_n / half_across

    # the corridor: lanes across, bins along
    other = ~obj & (s >= 0) & (s < AHEAD_M) & (np.abs(n) < 3 * LANE_M)
    so, no, ho = s[other], n[other], heights[other] - bottom
    bins = np.minimum((so / BIN_M).astype(np.int64), N_BINS - 1)
    lane = np.where(np.abs(no) < LANE_M, 0, np.where(no > 0, 1, 2))
    cell = lane * N_BINS + bins
    count = np.bincount(cell, minlength=3 * N_BINS)
    highest = np.full(3 * N_BINS, -np.inf)
    np.maximum.at(highest, cell, ho)
    obst = np.where(count > 0, np.maximum(highest, 0.0), np.nan).reshape(3, N_BINS)
    centre = lane == 0
    c_bins = bins[centre]
    c_count = count[:N_BINS]
    on_support = np.bincount(c_bins, weights=(np.abs(ho[centre]) < SUPPORT_TOL_M).astype(float), minlength=N_BINS)
    below = np.bincount(c_bins, weights=(ho[centre] < -DROP_M).astype(float), minlength=N_BINS)
    with np.errstate(invalid="ignore", divide="ignore"):
        support = np.where(c_count > 0, on_support / c_count, np.nan)
    drop = np.where(c_count > 0, (below > 0).astype(float), np.nan)
    for li, name in enumerate(LANES):
        out[[f[f"obst_{name}_{b}"] for b in range(N_BINS)]] = obst[li]
    out[[f[f"support_{b}"] for b in range(N_BINS)]] = support
    out[[f[f"drop_{b}"] for b in range(N_BINS)]] = drop

    def first(mask: np.ndarray) -> float:
        hits = np.flatnonzero(mask)
        return float(hits[0] * BIN_M) if len(hits) else AHEAD_M

    tall = np.nan_to_num(obst, nan=0.0) > OBSTACLE_M  # (3, N_BINS)
    out[f["obstacle_m"]] = first(tall[0])
    out[f["obstacle_cone_m"]] = min(first(tall[i]) for i in range(3))
    out[f["drop_m"]] = first(np.nan_to_num(drop, nan=0.0) > 0)
    for name in ("obstacle", "obstacle_cone", "drop"):
        key = "obstacle_m" if name == "obstacle" else f"{name}_m"
        out[f[f"{name}_gap"]] = out[f[key]] - ahead
    return out


def features_of(table, data_dir, cache: dict | None = None) -> np.ndarray:
    """``FEATURES`` (N, F) float64 of the pushes of ``table``, each read from its image's depth and camera."""
    cache = {} if cache is None else cache
    out = np.full((len(table), len(FEATURES)), np.nan)
    data_dir = Path(data_dir)
    impulse = np.hypot(table["force_x"].to_numpy(float), table["force_y"].to_numpy(float))
    for depth_path, idx in table.groupby("depth_path", sort=False).indices.items():
        if depth_path not in cache:
            shard = (data_dir / depth_path).parent
            camera = load_scene(shard / "scene.json").camera  # the camera block only: K, R, position
            cache.clear()  # one image at a time: the pushes come grouped by image
            cache[depth_path] = DepthScene(read_depth(data_dir / depth_path), camera.K, camera.R, camera.position)
        scene = cache[depth_path]
        sub = table.iloc[idx]
        boxes = sub[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy(float)
        impacts = sub[["impact_u", "impact_v"]].to_numpy()
        azimuths = sub["azimuth_deg"].to_numpy(float)
        for j, i in enumerate(idx):
            out[i] = push_features(scene, boxes[j], impacts[j], azimuths[j], impulse[i])
    return out


# ------------------------------------------------------------------------------------------------- rule


class DepthGeometry(SceneFeatures):
    """Gradient-boosted trees on geometry measured in the depth image; see the module docstring."""

    needs_data_dir = True

    def __init__(self, seed: int = 0, data_dir: str | None = None, classes: int = 64, min_count: int = 3,
                 decode: str = "joint", frame: str = "push", max_iter: int = 30, learning_rate: float = 0.1,
                 max_leaf_nodes: int = 31, l2_regularization: float = 1.0, early_stopping: bool = False,
                 cells: bool = False, drops: bool = False):
        if data_dir is None:
            raise ValueError("depth_geometry needs the dataset folder (data_dir)")
        self.cells, self.drops = bool(cells), bool(drops)
        self.columns = [i for i, name in enumerate(FEATURES)
                        if (self.cells or name not in CELLS) and (self.drops or name not in DROPS)]
        super().__init__(seed=seed, data_dir=data_dir, classes=classes, min_count=min_count, decode=decode,
                         frame=frame, mirror=False, max_iter=max_iter, learning_rate=learning_rate,
                         max_leaf_nodes=max_leaf_nodes, l2_regularization=l2_regularization,
                         early_stopping=early_stopping)

    def features(self, table) -> np.ndarray:
        return features_of(table, self.data_dir, self._scenes)[:, self.columns]

    def _classifier(self):
        from sklearn.ensemble import HistGradientBoostingClassifier

        return HistGradientBoostingClassifier(**self.params, validation_fraction=0.1, n_iter_no_change=10,
                                              random_state=self.seed)

    def state(self) -> dict:
        state = super().state()
        state.pop("far_m"), state.pop("cone_deg"), state.pop("mirror")
        state.update(features=[FEATURES[i] for i in self.columns], stride=STRIDE, ahead_m=AHEAD_M, bin_m=BIN_M, lane_m=LANE_M)
        return state


register_rule("depth_geometry", DepthGeometry,
              "beyond the paper: the corridor ahead of the object measured in the depth image (back-projected "
              "with the camera), then gradient-boosted trees",
              reads="depth image, camera intrinsics and tilt, 2D box, impact pixel, force")
