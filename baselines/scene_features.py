"""``scene_features``: a privileged ceiling, a small learned model on the scene's ground-truth geometry.

It never looks at the image: it reads each push's scene from the shard's ``scene.json`` (the exact 3-D boxes,
walls and supports the simulator was given) and the push (impact point, impulse, object id), turns them into
the features below, and fits scikit-learn's ``HistGradientBoostingClassifier`` on the training split. It reads
what no image-reading method may read (test scenes' 3-D boxes), so it is a **ceiling** (registered with a
``"ceiling: ..."`` description, as ``physics_oracle``; the leaderboard ranks neither): it says how much of the
label a small model can learn from perfect geometry without simulating, between ``force_lookup`` (the force
alone) and ``physics_oracle`` (re-simulation). ``docs/ceilings.md`` has the figures.

Frame: ``u`` is the push direction (the impulse's azimuth ``a``), ``n`` the horizontal direction 90 degrees
counter-clockwise of it; ``e_along`` / ``e_across`` are the pushed box's footprint half-widths along ``u`` /
``n``. Features (``FEATURES``, one row per push, metres unless said):

* ``azimuth_sin``, ``azimuth_cos``: the force's azimuth; ``azimuth_residual_deg``: azimuth minus its nearest
  45-degree class (the labels are learned in that class's frame, below); ``impulse``: |J|, N s;
* ``half_long``, ``half_short``, ``half_height``: the box's half extents (footprint's long and short axes);
  ``yaw_sin2``, ``yaw_cos2``: sin / cos of twice the long axis' yaw relative to ``a`` (a box is the same turned
  by 180 degrees); ``extent_along``, ``extent_across``: ``e_along``, ``e_across``;
* the mass-free lever arm (every movable box weighs 1 kg): ``lever_along``, ``lever_across`` (impact point minus
  the box centre, along ``u`` and ``n``), ``lever_across_frac`` (``lever_across / e_across``),
  ``impact_height`` (impact point above the box's bottom) and ``impact_height_frac`` (over its height);
* ``wall_m``: how far the footprint can slide along ``u`` before it meets a wall slab; ``wall_cone_m``: the
  least such distance over the directions ``a`` +- 15 and +- 30 degrees (``CONE_DEG``) and ``a``;
* ``object_m``: the same least distance over the cone to another object whose height range overlaps the box's
  by more than 1 cm (so neither its support nor what stands on it); ``object_static``: whether that object is
  immovable (1), movable (0), or there is none within ``FAR_M`` (-1);
* ``support_edge_m``: from the box's centre along ``u`` to the edge of the top it stands on (where its centre
  of mass leaves the support); ``support_height``: its bottom above the floor; ``on_furniture``: 1 when it stands
  on another object (``benchmark.scenes.procedural.supporter_of``, 1 cm tolerance), 0 on the floor;
  ``n_on_top``: how many objects stand on it;
* ``category``: the index of its category in ``PUSHED_CATEGORIES`` (another name: 50), a categorical feature;
  ``aspect``: ``half_height / half_short`` (tall and thin above 1); ``tip_ratio``: ``half_height / e_along``.

A distance is clipped to ``FAR_M`` (2 m: farther than the generator's largest impulse, 3.6 N s on 1 kg, carries a
box in the label's 31 ticks), and ``FAR_M`` is also the sentinel for "nothing within range" (no wall or object ahead; the
floor has no edge). Slide distances are exact 2-D sweeps of the footprint rectangle (:func:`sweep_distance`),
less 1 mm (``EPS_M``, so that a box flush beside a wall slides along it); an obstacle already overlapping the
footprint is at 0.

Labels (``frame="push"``, the default): every step's direction is rotated into the frame of the force's azimuth
class ``k`` (horizontal and down-slanted directions ``d`` become ``(d - k) mod 8`` in their group; down and stop
stay), so "along the push, then stop" is one class whatever the azimuth (``frame="world"`` keeps the labels as
they are). The ``classes`` (64) most frequent training sequences with at least ``min_count`` pushes each (ties
to the lexicographically smaller) are the classes; any other training sequence is mapped to the class that
differs from it at the fewest steps (ties to the more frequent). The classifier predicts one class per push,
the whole sequence (``decode="joint"``; ``decode="per_step"`` fits one classifier per step instead, cut at the
first stop), rotated back by ``k``. ``mirror=True`` also trains on every push reflected across its push
direction. Learner: ``HistGradientBoostingClassifier`` with ``max_iter`` (30) iterations of ``max_leaf_nodes``
(31) leaves at ``learning_rate`` 0.1 and ``l2_regularization`` 1.0 (without it the boosting diverged on the
validation split), ``category`` as a categorical feature, ``random_state`` the run's seed; ``early_stopping=True``
stops on 10 % of the training pushes instead. Every default was chosen on the validation split
(``experiments/scene_features_val.py``; docs/ceilings.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from baselines.rules import azimuth_class
from benchmark.labels.directions import SEQUENCE_LENGTH, terminate
from benchmark.registry import register_rule
from benchmark.scenes.categories import PUSHED_CATEGORIES
from benchmark.scenes.geometry import wall_slabs
from benchmark.scenes.model import Box, load_scene
from benchmark.scenes.procedural import supporter_of

FAR_M = 2.0  # metres: distances are clipped here; also "nothing within range"
CONE_DEG = 30.0  # the half-angle of the cone searched for walls / objects ahead
CONE_STEPS_DEG = (-30.0, -15.0, 0.0, 15.0, 30.0)  # the directions swept within it
EPS_M = 1e-3  # metres the swept footprint is shrunk by (a box flush beside a wall slides along it)
OVERLAP_M = 0.01  # metres of height overlap above which another object is an obstacle (not support, not on top)
SUPPORT_TOL_M = 0.01  # metres between a top and a bottom for one box to stand on the other
N_HORIZONTAL = 8  # horizontal directions 0..7; 8..15 the same azimuths slanting down; 16 down; 17 stop

FEATURES = (
    "azimuth_sin", "azimuth_cos", "azimuth_residual_deg", "impulse",
    "half_long", "half_short", "half_height", "yaw_sin2", "yaw_cos2", "extent_along", "extent_across",
    "lever_along", "lever_across", "lever_across_frac", "impact_height", "impact_height_frac",
    "wall_m", "wall_cone_m", "object_m", "object_static",
    "support_edge_m", "support_height", "on_furniture", "n_on_top",
    "category", "aspect", "tip_ratio",
)
CATEGORY = FEATURES.index("category")
MIRRORED = ("azimuth_residual_deg", "yaw_sin2", "lever_across", "lever_across_frac")  # sign flips in a mirror


# ---------------------------------------------------------------------------------------------- geometry


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _ray_hits(origins: np.ndarray, direction: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Distances ``t >= 0`` along the unit ``direction`` (..., 2) from ``origins`` to the segments ``starts`` ->
    ``ends`` (all broadcast together), ``inf`` where a ray misses its segment or runs parallel to it."""
    edge = ends - starts
    den = _cross(direction, edge)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(starts - origins, edge) / den
        s = _cross(starts - origins, direction) / den
    ok = (np.abs(den) > 1e-12) & (t >= -1e-9) & (s >= -1e-9) & (s <= 1 + 1e-9)
    return np.where(ok, np.maximum(t, 0.0), np.inf)


def _inside(points: np.ndarray, polygons: np.ndarray) -> np.ndarray:
    """(M,) whether any of ``points`` (P, 2) lies strictly inside polygon m of ``polygons`` (M, 4, 2), each
    convex and counter-clockwise."""
    edge = np.roll(polygons, -1, axis=1) - polygons  # (M, 4, 2)
    rel = points[None, :, None, :] - polygons[:, None, :, :]  # (M, P, 4, 2)
    return (_cross(edge[:, None], rel) > 1e-9).all(axis=2).any(axis=1)


def sweep_distance(footprint: np.ndarray, directions: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """How far the convex polygon ``footprint`` (4, 2) can translate along each unit direction (D, 2) before it
    touches each convex polygon of ``obstacles`` (M, 4, 2): (D, M) metres, ``inf`` where it never does. Exact in
    2-D: the least hit of a footprint corner's ray on an obstacle edge, or of an obstacle corner's reverse ray on a
    footprint edge. An obstacle that already overlaps the footprint (a corner of one inside the other) is at 0
    (every direction)."""
    directions = np.atleast_2d(np.asarray(directions, float))
    if len(obstacles) == 0:
        return np.full((len(directions), 0), np.inf)
    a, b = np.asarray(footprint, float), np.asarray(obstacles, float)
    d = directions[:, None, None, None, :]  # (D, 1, 1, 1, 2)
    forward = _ray_hits(a[None, None, :, None, :], d, b[None, :, None, :, :],
                        np.roll(b, -1, axis=1)[None, :, None, :, :])  # (D, M, 4 corners, 4 edges)
    backward = _ray_hits(b[None, :, :, None, :], -d, a[None, None, None, :, :],
                         np.roll(a, -1, axis=0)[None, None, None, :, :])
    out = np.minimum(forward.min(axis=(2, 3)), backward.min(axis=(2, 3)))
    edge = np.roll(a, -1, axis=0) - a  # (4, 2): an obstacle corner strictly inside the footprint
    corner_in = (_cross(edge, b[:, :, None, :] - a) > 1e-9).all(axis=2).any(axis=1)  # (M,)
    overlap = _inside(a, b) | corner_in
    out[:, overlap] = 0.0
    return out


def exit_distance(point, direction, polygon: np.ndarray) -> float:
    """How far from ``point`` (inside the convex ``polygon`` (4, 2)) along the unit ``direction`` its boundary is;
    0 when the point is outside it."""
    p = np.asarray(point, float)[:2]
    if not _inside(p[None], np.asarray(polygon, float)[None])[0]:
        return 0.0
    hits = _ray_hits(p, np.asarray(direction, float), polygon, np.roll(polygon, -1, axis=0))
    return float(hits.min())


def _footprint(box, shrink: float = 0.0) -> np.ndarray:
    """The box's footprint corners (4, 2), counter-clockwise, its half sizes less ``shrink`` (never below 0.1 mm)."""
    half = np.maximum(np.asarray(box.half_extents, float)[:2] - shrink, 1e-4)
    return Box(box.center, np.array([half[0], half[1], box.half_extents[2]]), box.yaw).footprint()


@dataclass
class SceneGeometry:
    """What the features read from one scene, computed once: footprints, wall slabs, supports."""

    scene: object  # benchmark.scenes.model.Scene
    walls: np.ndarray  # (W, 4, 2) the wall slabs' footprints
    footprints: dict  # object id -> (4, 2)
    supporter: dict  # object id -> the SceneObject it stands on, or None (the floor)
    on_top: dict  # object id -> how many objects stand on it
    floor_z: float


def scene_geometry(scene) -> SceneGeometry:
    """The :class:`SceneGeometry` of a :class:`benchmark.scenes.model.Scene`."""
    walls = (np.stack([s.footprint() for s in wall_slabs(scene.layout, scene.camera.position)])
             if scene.layout is not None and scene.layout.walls else np.zeros((0, 4, 2)))
    supporter = {o.id: supporter_of(scene, o, tol=SUPPORT_TOL_M) for o in scene.objects}
    on_top = {o.id: 0 for o in scene.objects}
    for s in supporter.values():
        if s is not None:
            on_top[s.id] += 1
    return SceneGeometry(scene, walls, {o.id: o.box.footprint() for o in scene.objects}, supporter, on_top,
                         float(scene.layout.floor_z) if scene.layout is not None else 0.0)


def _nearest(distances: np.ndarray) -> tuple[float, int]:
    """(the least of ``distances`` (D, M) clipped to FAR_M, the obstacle index or -1 when none is within it)."""
    if distances.size == 0:
        return FAR_M, -1
    per = distances.min(axis=0)
    m = int(np.argmin(per))
    return (float(per[m]), m) if per[m] < FAR_M else (FAR_M, -1)


def push_features(geom: SceneGeometry, object_id: int, impact, impulse) -> np.ndarray:
    """The ``FEATURES`` row (float64) of one push: object ``object_id`` of ``geom``'s scene hit at ``impact``
    (3,) with the horizontal ``impulse`` (3,) N s. SceneError when the scene has no such object."""
    obj = geom.scene.object(int(object_id))
    box = obj.box
    jx, jy = float(impulse[0]), float(impulse[1])
    a = math.atan2(jy, jx)
    u, n = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    hx, hy, hz = (float(v) for v in box.half_extents)
    long_yaw = box.yaw if hx >= hy else box.yaw + math.pi / 2
    rel = long_yaw - a
    c, s = math.cos(box.yaw - a), math.sin(box.yaw - a)
    e_along, e_across = hx * abs(c) + hy * abs(s), hx * abs(s) + hy * abs(c)
    arm = np.asarray(impact, float) - box.center
    lever_along, lever_across = float(arm[:2] @ u), float(arm[:2] @ n)
    height = float(impact[2]) - box.bottom

    cone = np.deg2rad(np.asarray(CONE_STEPS_DEG)) + a
    dirs = np.stack([np.cos(cone), np.sin(cone)], axis=1)  # (5, 2), the middle one is u
    moving = _footprint(box, EPS_M)
    walls = np.maximum(sweep_distance(moving, dirs, geom.walls) - EPS_M, 0.0)
    wall_m, _ = _nearest(walls[2:3])
    wall_cone_m, _ = _nearest(walls)
    others = [o for o in geom.scene.objects if o.id != obj.id
              and min(o.box.top, box.top) - max(o.box.bottom, box.bottom) > OVERLAP_M]
    if others:
        obstacles = np.stack([geom.footprints[o.id] for o in others])
        object_m, m = _nearest(np.maximum(sweep_distance(moving, dirs, obstacles) - EPS_M, 0.0))
    else:
        object_m, m = FAR_M, -1
    object_static = -1.0 if m < 0 else float(others[m].immovable)

    support = geom.supporter[obj.id]
    edge = FAR_M if support is None else min(exit_distance(box.center, u, geom.footprints[support.id]), FAR_M)
    category = PUSHED_CATEGORIES.index(obj.category) if obj.category in PUSHED_CATEGORIES else len(PUSHED_CATEGORIES)
    residual = (math.degrees(a) - 45.0 * round(math.degrees(a) / 45.0))
    return np.array([
        math.sin(a), math.cos(a), residual, math.hypot(jx, jy),
        max(hx, hy), min(hx, hy), hz, math.sin(2 * rel), math.cos(2 * rel), e_along, e_across,
        lever_along, lever_across, lever_across / e_across, height, height / (2 * hz),
        wall_m, wall_cone_m, object_m, object_static,
        edge, box.bottom - geom.floor_z, float(support is not None), float(geom.on_top[obj.id]),
        float(category), hz / min(hx, hy), hz / e_along,
    ], dtype=np.float64)


def features_of(table, data_dir, cache: dict | None = None) -> np.ndarray:
    """(N, len(FEATURES)) features of the pushes of a push table, their scenes read from
    ``data_dir/scenes/<scene_id>/scene.json`` (``cache``: scene id -> SceneGeometry, filled as read)."""
    cache = {} if cache is None else cache
    out = np.empty((len(table), len(FEATURES)), np.float64)
    impact = table[["impact_x", "impact_y", "impact_z"]].to_numpy(np.float64)
    impulse = table[["force_x", "force_y", "force_z"]].to_numpy(np.float64)
    for i, (scene_id, oid) in enumerate(zip(table["scene_id"].astype(str), table["object_id"].to_numpy(np.int64))):
        if scene_id not in cache:
            cache[scene_id] = scene_geometry(load_scene(Path(data_dir) / "scenes" / scene_id / "scene.json"))
        out[i] = push_features(cache[scene_id], int(oid), impact[i], impulse[i])
    return out


# ----------------------------------------------------------------------------------------------- labels


def rotate_labels(labels, k) -> np.ndarray:
    """(N, 6) labels turned by ``-k`` (N,) azimuth classes: direction ``d`` of 0..7 becomes ``(d - k) mod 8``,
    8..15 ``8 + (d - 8 - k) mod 8``; down and stop stay. ``rotate_labels(x, -k)`` turns them back."""
    labels = np.asarray(labels, np.int64)
    k = np.asarray(k, np.int64)[:, None]
    out = labels.copy()
    flat = labels < N_HORIZONTAL
    down = (labels >= N_HORIZONTAL) & (labels < 2 * N_HORIZONTAL)
    out[flat] = np.mod(labels - k, N_HORIZONTAL)[flat]
    out[down] = (N_HORIZONTAL + np.mod(labels - N_HORIZONTAL - k, N_HORIZONTAL))[down]
    return out


def mirror_labels(labels) -> np.ndarray:
    """Rotated labels reflected across the push direction: relative direction ``r`` becomes ``(-r) mod 8``."""
    labels = np.asarray(labels, np.int64)
    out = labels.copy()
    flat = labels < N_HORIZONTAL
    down = (labels >= N_HORIZONTAL) & (labels < 2 * N_HORIZONTAL)
    out[flat] = np.mod(-labels, N_HORIZONTAL)[flat]
    out[down] = (N_HORIZONTAL + np.mod(-(labels - N_HORIZONTAL), N_HORIZONTAL))[down]
    return out


def mirror_features(x: np.ndarray) -> np.ndarray:
    """Features of the same pushes reflected across their push directions (``MIRRORED`` change sign; the cone
    minima, sizes and heights do not change; the absolute azimuth is kept)."""
    out = x.copy()
    for name in MIRRORED:
        out[:, FEATURES.index(name)] *= -1.0
    return out


def sequence_classes(labels: np.ndarray, classes: int, min_count: int) -> np.ndarray:
    """(C, 6) the ``classes`` most frequent sequences of ``labels`` with at least ``min_count`` rows (ties to the
    lexicographically smaller); at least the most frequent one."""
    seqs, counts = np.unique(labels, axis=0, return_counts=True)  # lexicographic order
    order = np.lexsort((np.arange(len(seqs)), -counts))  # count descending, then lexicographic
    keep = [i for i in order[:classes] if counts[i] >= min_count] or [order[0]]
    return seqs[keep]


def nearest_class(labels: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """(N,) for each sequence the class (row of ``classes``, most frequent first) it differs from at the fewest
    steps (ties to the more frequent)."""
    diff = (labels[:, None, :] != classes[None, :, :]).sum(axis=2)  # (N, C)
    return np.argmin(diff, axis=1)


# ------------------------------------------------------------------------------------------------- rule


class SceneFeatures:
    """Gradient-boosted trees on ground-truth scene geometry; see the module docstring."""

    needs_data_dir = True

    def __init__(self, seed: int = 0, data_dir: str | None = None, classes: int = 64, min_count: int = 3,
                 decode: str = "joint", frame: str = "push", mirror: bool = False, max_iter: int = 30,
                 learning_rate: float = 0.1, max_leaf_nodes: int = 31, l2_regularization: float = 1.0,
                 early_stopping: bool = False):
        if data_dir is None:
            raise ValueError("scene_features needs the dataset folder (data_dir)")
        if decode not in ("joint", "per_step"):
            raise ValueError(f"decode must be 'joint' or 'per_step', got {decode!r}")
        if frame not in ("push", "world"):
            raise ValueError(f"frame must be 'push' or 'world', got {frame!r}")
        if mirror and frame != "push":
            raise ValueError("mirror=True needs frame='push' (a reflection across the push direction)")
        if classes < 1 or min_count < 1 or max_iter < 1 or max_leaf_nodes < 2 or learning_rate <= 0:
            raise ValueError("classes, min_count and max_iter must be >= 1, max_leaf_nodes >= 2, learning_rate > 0")
        self.seed, self.data_dir = int(seed), Path(data_dir)
        self.classes, self.min_count, self.decode, self.mirror = int(classes), int(min_count), decode, bool(mirror)
        self.frame = frame
        self.params = {"max_iter": int(max_iter), "learning_rate": float(learning_rate),
                       "max_leaf_nodes": int(max_leaf_nodes), "l2_regularization": float(l2_regularization),
                       "early_stopping": bool(early_stopping)}
        self._scenes: dict = {}
        self.sequences: np.ndarray | None = None  # (C, 6) the classes' sequences (joint; rotated in frame "push")
        self.models: list = []  # one classifier (joint) or six (per step); None where a target is constant
        self.constants: list = []  # the constant class of a target whose training pushes all share it
        self.n_iter: list[int] = []

    def features(self, table) -> np.ndarray:
        return features_of(table, self.data_dir, self._scenes)

    def _classifier(self):
        from sklearn.ensemble import HistGradientBoostingClassifier

        return HistGradientBoostingClassifier(**self.params, categorical_features=[CATEGORY], validation_fraction=0.1,
                                              n_iter_no_change=10, random_state=self.seed)

    def _fit_target(self, x: np.ndarray, y: np.ndarray) -> None:
        values = np.unique(y)
        if len(values) == 1:
            self.models.append(None)
            self.constants.append(int(values[0]))
            self.n_iter.append(0)
            return
        model = self._classifier().fit(x, y)
        self.models.append(model)
        self.constants.append(None)
        self.n_iter.append(int(model.n_iter_))

    def _predict_target(self, j: int, x: np.ndarray) -> np.ndarray:
        if self.models[j] is None:
            return np.full(len(x), self.constants[j], np.int64)
        return np.asarray(self.models[j].predict(x), np.int64)

    def fit(self, train) -> SceneFeatures:
        return self.fit_arrays(self.features(train), train[[f"label_{t}" for t in range(SEQUENCE_LENGTH)]].to_numpy(
            np.int64), train["azimuth_deg"].to_numpy(np.float64))

    def predict(self, table) -> np.ndarray:
        if len(table) == 0:
            return np.zeros((0, SEQUENCE_LENGTH), np.int64)
        return self.predict_arrays(self.features(table), table["azimuth_deg"].to_numpy(np.float64))

    def fit_arrays(self, x: np.ndarray, labels: np.ndarray, azimuth_deg: np.ndarray) -> SceneFeatures:
        """Fit on features ``x`` (N, F) of pushes with ``labels`` (N, 6) and force azimuths (N,) degrees."""
        y = terminate(np.asarray(labels, np.int64))
        if self.frame == "push":
            y = rotate_labels(y, azimuth_class(azimuth_deg))
        if self.mirror:
            x, y = np.concatenate([x, mirror_features(x)]), np.concatenate([y, mirror_labels(y)])
        self.models, self.constants, self.n_iter = [], [], []
        if self.decode == "joint":
            self.sequences = sequence_classes(y, self.classes, self.min_count)
            self._fit_target(x, nearest_class(y, self.sequences))
        else:
            for t in range(SEQUENCE_LENGTH):
                self._fit_target(x, y[:, t])
        return self

    def predict_arrays(self, x: np.ndarray, azimuth_deg: np.ndarray) -> np.ndarray:
        """(N, 6) predicted labels of pushes with features ``x`` (N, F) and force azimuths (N,) degrees."""
        if self.decode == "joint":
            out = self.sequences[self._predict_target(0, x)]
        else:
            out = terminate(np.stack([self._predict_target(t, x) for t in range(SEQUENCE_LENGTH)], axis=1))
        if self.frame == "push":
            out = rotate_labels(out, -azimuth_class(azimuth_deg))
        return terminate(out)

    def state(self) -> dict:
        return {"seed": self.seed, "classes": self.classes, "min_count": self.min_count, "decode": self.decode,
                "frame": self.frame, "mirror": self.mirror, **self.params, "features": list(FEATURES), "far_m": FAR_M,
                "cone_deg": CONE_DEG, "n_iter": self.n_iter,
                "sequences": [] if self.sequences is None else [[int(v) for v in s] for s in self.sequences]}


register_rule("scene_features", SceneFeatures,
              "ceiling: gradient-boosted trees on ground-truth scene geometry (walls, objects, edges ahead) and the push",
              reads="scene boxes (scene.json), force, impact point")
