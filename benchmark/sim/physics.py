"""The pybullet adapter: the only module that speaks pybullet for simulation.

It owns its client id (several simulators in one process work), sets every engine parameter in one place
(:class:`PhysicsConfig`, defaults from the released Blender/Bullet settings: docs/conventions.md, "Physics
defaults") and converts conventions at this boundary: pybullet quaternions are (x, y, z, w); our boxes carry a
yaw in radians.

Policy for annotated boxes that overlap or float (both occur in SUN RGB-D):
* pairs of boxes that interpenetrate by more than ``overlap_tolerance`` when the scene is built never
  collide with each other (books inside a bookshelf box stay put instead of exploding apart);
* every movable object is then settled for ``settle_ticks``; one that moves more than ``settle_tolerance``
  is *unstable*: it is not pushed, and the builder counts it. The pushes start from the settled state.

Results are checked (a :class:`benchmark.errors.PhysicsError` naming the scene, object and value, never a
NaN passed on): every box coordinate within ``MAX_COORDINATE`` of the origin, the impulse finite and at most
``MAX_IMPULSE``, the impact point at most ``IMPACT_TOLERANCE`` outside the pushed object's (annotated) box, and
every simulated state finite.

Static bodies (floor, walls, immovable objects) are plain static rigid bodies (maximal coordinates); movable
boxes are single-link multibodies, whose state ``restoreState`` brings back bit-exactly, so a push does not
depend on the pushes simulated before it. The static bodies never move: against all-multibody worlds
(``static_rigid_bodies=False``) every label we compared was the same and trajectories agreed to 5e-13 m
(tests/test_physics.py), and a tick is about 1.6x cheaper.

Events (format 3, :class:`PushEvents`), recorded when ``push(..., events=True)``:

* ``moved``: the centre of mass ends more than ``MOVED_M`` (1 cm) from where it started;
* ``touched_wall`` / ``touched_objects``: at the end of some tick the pushed box touched (within ``TOUCH_M``,
  1 mm) a wall slab / these other objects, either one it was not touching at rest, or one it was touching at
  rest that it now presses sideways (contact normal within 45 deg of horizontal, normal force above
  ``PRESS_N``); its support and what stands on it (vertical contacts) are not events;
* ``fell``: the box's lowest point ends more than ``FELL_M`` (2 cm) below where it started (it left the surface
  it stood on; the end, not the deepest tick: a box toppling onto the floor dips a few cm into it on impact);
* ``toppled``: the box's up axis tilted more than ``TOPPLE_DEG`` (45 deg) from vertical at the end of some tick.

:func:`free_space_scene` is the same object alone on an unbounded floor at the height of its bottom (no walls,
no other objects, no support edge): the push's *free-space label* is what the force and the object's own shape
decide.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from benchmark import arith
from benchmark.errors import PhysicsError
from benchmark.labels.directions import SAMPLE_TICKS
from benchmark.scenes.geometry import WALL_THICKNESS, wall_slabs, yaw_quaternion
from benchmark.scenes.model import Box, Scene

# Bounds of what a push may be (module constants, not PhysicsConfig fields: they decide no result, only refuse).
MAX_IMPULSE = 100.0  # N s; the generator's largest is 3 x 1.2 = 3.6 N s; 100 N s throws a 1 kg box at 100 m/s
IMPACT_TOLERANCE = 0.05  # metres the impact point may lie outside the pushed object's box (a hit is on its face)
MAX_COORDINATE = 1.0e4  # metres; a box centre or half-extent beyond this is not a room (float32 Bullet breaks)
# Event thresholds (format 3, recorded in the manifest's conventions).
MOVED_M = 0.01  # metres of centre displacement above which a push moved its object
TOUCH_M = 0.001  # metres: a contact point this close counts as touching
SIDE_NORMAL_Z = 0.7071  # a contact whose normal is within 45 deg of horizontal is a side contact ...
PRESS_N = 0.01  # ... and one carrying more than this normal force (N) presses
FELL_M = 0.02  # metres the box's lowest point must drop below its start to have fallen off its support
TOPPLE_DEG = 45.0  # degrees of tilt of the box's up axis from vertical above which it toppled


def event_conventions() -> dict:
    """The event rules in words, for the dataset manifest."""
    return {
        "moved": f"centre of mass ends more than {MOVED_M} m from its start",
        "touched": f"the pushed box within {TOUCH_M} m of a wall slab / another object at the end of a tick, "
                   f"not touching it at rest, or pressing it sideways (normal within 45 deg of horizontal, "
                   f"normal force > {PRESS_N} N)",
        "fell": f"the box's lowest point ends more than {FELL_M} m below its start",
        "toppled": f"the box's up axis tilts more than {TOPPLE_DEG} deg from vertical at the end of a tick",
        "free_space": "the same push with the object alone on an unbounded floor at its bottom's height",
        "scene_decided": "the label differs from the free-space label",
    }


def distance_to_box(box: Box, point) -> float:
    """Euclidean distance (m) of ``point`` from the upright oriented ``box``; 0 inside or on it."""
    local = arith.matmul(box.rotation().T, np.asarray(point, float) - box.center)
    return arith.norm(np.maximum(np.abs(local) - box.half_extents, 0.0))


@dataclass(frozen=True)
class PhysicsConfig:
    dt: float = 1.0 / 60.0  # seconds per tick (Blender game engine: 60 Hz)
    substeps: int = 1  # Bullet substeps inside one tick (released settings: 1)
    gravity: float = 9.8  # m/s^2 along -z
    mass: float = 1.0  # kg, every movable box whatever its size (the paper's uniform weights)
    friction: float = 0.5  # Bullet lateral friction of every body; Bullet multiplies pairs -> 0.25 box-on-floor
    restitution: float = 0.0  # no bounce (Blender default material)
    linear_damping: float = 0.04  # Blender game-engine defaults
    angular_damping: float = 0.87
    collision_margin: float = 0.0  # metres; boxes have no margin in the released scenes
    solver_iterations: int = 20  # Bullet solver iterations per tick (10, Bullet's default, lets stacked small objects creep)
    maximal_coordinates: bool = False  # True: plain btRigidBody (2.5x faster, but restoreState is not bit-exact)
    static_rigid_bodies: bool = True  # static bodies as plain rigid bodies (same labels, 1.6x faster; docstring)
    max_ticks: int = 100  # a push is simulated for at most this many ticks
    rest_linear: float = 0.01  # rest: L1 norm of linear velocity (m/s) under this ...
    rest_angular: float = 0.01  # ... and of angular velocity (rad/s) under this
    min_ticks: int = 1  # never stop before this tick (the first velocity sample is at the end of tick 1)
    settle_ticks: int = 30  # ticks of settling before any push (0.5 s)
    settle_tolerance: float = 0.02  # metres; an object that moves more while settling is unstable, not pushed
    overlap_tolerance: float = 0.01  # metres of interpenetration above which a pair never collides
    wall_thickness: float = WALL_THICKNESS  # metres; walls: benchmark.scenes.geometry.wall_slabs
    floor_size: float = 50.0  # metres; the floor is a static slab this wide

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Trajectory:
    """The pushed object's state at the end of every simulated tick (tick 1 ... n)."""

    position: np.ndarray  # (n, 3) centre of mass, metres
    orientation: np.ndarray  # (n, 4) quaternion (x, y, z, w)
    linear_velocity: np.ndarray  # (n, 3) m/s
    angular_velocity: np.ndarray  # (n, 3) rad/s
    rested: bool  # True if it came to rest before the tick cap
    events: "PushEvents | None" = None  # recorded with push(..., events=True)

    @property
    def ticks(self) -> int:
        return len(self.position)

    def sampled_velocities(self, ticks=SAMPLE_TICKS) -> np.ndarray:
        """Linear velocity at the end of each sample tick (6, 3); after the run ended at rest it is 0."""
        out = np.zeros((len(ticks), 3))
        for i, t in enumerate(ticks):
            if t <= self.ticks:
                out[i] = self.linear_velocity[t - 1]
            elif not self.rested:  # cut off by the tick cap before this sample: keep the last velocity
                out[i] = self.linear_velocity[-1]
        return out


@dataclass(frozen=True)
class PushEvents:
    """What happened in one push (module docstring: the rules)."""

    moved: bool
    displacement_m: float  # final distance of the centre of mass from its start
    touched_wall: bool
    touched_objects: tuple[int, ...]  # object ids, sorted
    fell: bool
    max_tilt_deg: float  # largest tilt of the box's up axis from vertical
    toppled: bool


def _tilt_deg(orientation: np.ndarray) -> np.ndarray:
    """(n,) degrees between each quaternion's (x, y, z, w) body z axis and world up."""
    x, y = orientation[:, 0], orientation[:, 1]
    return arith.arccos_deg(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


def _lowest_z(position: np.ndarray, orientation: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """(n,) height of the lowest corner of a box at each pose."""
    x, y, z, w = orientation.T
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    h = np.asarray(half_extents, float)
    return position[:, 2] - (np.abs(r20) * h[0] + np.abs(r21) * h[1] + np.abs(r22) * h[2])


def free_space_scene(scene: Scene, object_id: int) -> tuple[Scene, np.ndarray]:
    """(the object alone on an unbounded floor at z = 0, the (3,) offset added to its coordinates).

    The object keeps its size and yaw; it is made movable; the scene has no layout (no walls) and no other
    object. Add the offset to an impact point to push the free-space copy at the same place."""
    from dataclasses import replace

    obj = scene.object(object_id)
    offset = np.array([0.0, 0.0, -obj.box.bottom])
    box = Box(obj.box.center + offset, obj.box.half_extents, obj.box.yaw)
    alone = replace(obj, box=box, static=False)
    return replace(scene, objects=[alone], layout=None), offset


def import_pybullet():
    """The pybullet module, its import-time banner ("pybullet build time: ...", which its C code writes to the
    process's stderr) silenced: every worker of a build would otherwise print it across the progress bar."""
    import sys

    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    import os

    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


class Simulator:
    """One scene rebuilt in its own pybullet DIRECT client: settle once, then push any object many times."""

    def __init__(self, scene: Scene, config: PhysicsConfig = PhysicsConfig()):
        pybullet = import_pybullet()
        self.p = pybullet
        self.config = config
        self.scene = scene
        self.client = pybullet.connect(pybullet.DIRECT)
        self.body_of: dict[int, int] = {}  # object id -> pybullet body id
        self.unstable: set[int] = set()  # object ids that moved while settling
        self.ignored_pairs: list[tuple[int, int]] = []  # object id pairs that overlap at rest
        self._state: int | None = None
        self._dynamics: dict[int, tuple[float, np.ndarray]] = {}  # body id -> (mass, local inertia diagonal)
        self._build()

    # ---- construction ---------------------------------------------------------------------------------------
    def _call(self, fn, *args, **kwargs):
        return fn(*args, physicsClientId=self.client, **kwargs)

    def _build(self) -> None:
        p, c = self.p, self.config
        self._call(p.resetSimulation)
        self._call(p.setGravity, 0.0, 0.0, -c.gravity)
        self._call(
            p.setPhysicsEngineParameter,
            fixedTimeStep=c.dt,
            numSubSteps=c.substeps if c.substeps > 1 else 0,
            numSolverIterations=c.solver_iterations,
            deterministicOverlappingPairs=1,
        )
        layout = self.scene.layout
        floor_z = layout.floor_z if layout is not None else 0.0
        self.floor = self._box([0.0, 0.0, floor_z - 0.5], [c.floor_size, c.floor_size, 0.5], 0.0, mass=0.0)
        self.walls = []
        if layout is not None:
            for slab in wall_slabs(layout, self.scene.camera.position[:2], c.wall_thickness):
                self.walls.append(self._box(slab.center, slab.half_extents, slab.yaw, mass=0.0))
        for obj in self.scene.objects:
            for name, value in (("center", obj.box.center), ("half_extents", obj.box.half_extents)):
                if not (np.all(np.isfinite(value)) and np.all(np.abs(value) <= MAX_COORDINATE)):
                    raise PhysicsError(f"scene {self.scene.scene_id!r}, object {obj.id}: {name} "
                                       f"{np.asarray(value).tolist()} lies beyond {MAX_COORDINATE:g} m "
                                       "(sim.physics.MAX_COORDINATE): not simulable")
            mass = 0.0 if obj.immovable else c.mass
            self.body_of[obj.id] = self._box(obj.box.center, obj.box.half_extents, obj.box.yaw, mass=mass)
        self._ignore_overlapping_pairs()
        self._settle()

    def _box(self, centre, half_extents, yaw: float, mass: float) -> int:
        p, c = self.p, self.config
        shape = self._call(p.createCollisionShape, p.GEOM_BOX, halfExtents=[float(h) for h in half_extents])
        body = self._call(
            p.createMultiBody,
            baseMass=mass,
            baseCollisionShapeIndex=shape,
            basePosition=[float(x) for x in centre],
            baseOrientation=yaw_quaternion(yaw),
            useMaximalCoordinates=c.maximal_coordinates or (mass == 0.0 and c.static_rigid_bodies),
        )
        self._call(
            p.changeDynamics,
            body,
            -1,
            lateralFriction=c.friction,
            restitution=c.restitution,
            linearDamping=c.linear_damping,
            angularDamping=c.angular_damping,
            collisionMargin=c.collision_margin,
        )
        info = self._call(p.getDynamicsInfo, body, -1)
        self._dynamics[body] = (info[0], np.array(info[2]))  # mass, local inertia diagonal: fixed once built
        return body

    def _ignore_overlapping_pairs(self) -> None:
        p, tol = self.p, self.config.overlap_tolerance
        self._call(p.performCollisionDetection)
        id_of = {b: o for o, b in self.body_of.items()}
        pairs = set()
        for contact in self._call(p.getContactPoints):
            a, b, distance = contact[1], contact[2], contact[8]
            if a in id_of and b in id_of and distance < -tol:
                pairs.add((min(id_of[a], id_of[b]), max(id_of[a], id_of[b])))
        for oa, ob in sorted(pairs):
            self._call(p.setCollisionFilterPair, self.body_of[oa], self.body_of[ob], -1, -1, 0)
        self.ignored_pairs = sorted(pairs)

    def _settle(self) -> None:
        p, c = self.p, self.config
        movable = [o.id for o in self.scene.objects if not o.immovable]
        start = {o: np.array(self._call(p.getBasePositionAndOrientation, self.body_of[o])[0]) for o in movable}
        for _ in range(c.settle_ticks):
            self._call(p.stepSimulation)
        for o in movable:
            body = self.body_of[o]
            pos = np.array(self._call(p.getBasePositionAndOrientation, body)[0])
            if arith.norm(pos - start[o]) > c.settle_tolerance:
                self.unstable.add(o)
            self._call(p.resetBaseVelocity, body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        self._state = self._call(p.saveState)
        self._resting: dict[int, set[int]] = {}  # body -> bodies it touches at rest (not events)
        self._call(p.performCollisionDetection)
        for contact in self._call(p.getContactPoints):
            a, b, distance = contact[1], contact[2], contact[8]
            if distance <= TOUCH_M:
                self._resting.setdefault(a, set()).add(b)
                self._resting.setdefault(b, set()).add(a)

    # ---- queries --------------------------------------------------------------------------------------------
    def pose(self, object_id: int) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = self._call(self.p.getBasePositionAndOrientation, self.body_of[object_id])
        return np.array(pos), np.array(orn)

    # ---- pushing --------------------------------------------------------------------------------------------
    def push(self, object_id: int, point, impulse, events: bool = False) -> Trajectory:
        """Apply ``impulse`` (N s, world frame) at world ``point`` of the object, from the settled state.

        The impulse is applied before tick 1 as an instantaneous change of momentum (dv = J / m,
        dw = I^-1 (r x J)); the run ends when the object rests (both L1 norms under the thresholds) or at the
        tick cap. ``events``: also record :class:`PushEvents` (contacts are read at every tick).
        """
        p, c = self.p, self.config
        obj = self.scene.object(object_id)  # a SceneError naming the known ids if there is no such object
        point, impulse = self._check_push(obj, point, impulse)
        self._call(p.restoreState, self._state)
        body = self.body_of[object_id]
        start_pos, start_orn = self._call(p.getBasePositionAndOrientation, body)
        touched: set[int] = set()
        resting = self._resting.get(body, set())
        contacts = p.getContactPoints
        position = np.zeros((c.max_ticks, 3))
        orientation = np.zeros((c.max_ticks, 4))
        linear = np.zeros((c.max_ticks, 3))
        angular = np.zeros((c.max_ticks, 3))
        if self._dynamics[body][0] > 0:  # an immovable body (mass 0) takes no impulse
            lin, ang = self.velocities_after_impulse(body, np.asarray(point, float), np.asarray(impulse, float))
            self._call(p.resetBaseVelocity, body, lin, ang)
        rested = False
        n = 0
        step, get_pose, get_velocity = p.stepSimulation, p.getBasePositionAndOrientation, p.getBaseVelocity
        cid = self.client
        while n < c.max_ticks:
            step(physicsClientId=cid)
            pos, orn = get_pose(body, physicsClientId=cid)
            lin, ang = get_velocity(body, physicsClientId=cid)
            position[n], orientation[n], linear[n], angular[n] = pos, orn, lin, ang
            n += 1
            if events:
                for contact in contacts(bodyA=body, physicsClientId=cid):
                    other = contact[2]
                    if contact[8] <= TOUCH_M and (other not in resting or (abs(contact[7][2]) < SIDE_NORMAL_Z
                                                                           and contact[9] > PRESS_N)):
                        touched.add(other)
            if n >= c.min_ticks and (
                abs(lin[0]) + abs(lin[1]) + abs(lin[2]) < c.rest_linear
                and abs(ang[0]) + abs(ang[1]) + abs(ang[2]) < c.rest_angular
            ):
                rested = True
                break
        traj = Trajectory(position[:n], orientation[:n], linear[:n], angular[:n], rested)
        if events:
            traj.events = self._events(obj, body, np.array(start_pos), np.array(start_orn), traj, touched)
        finite = np.isfinite(np.concatenate([traj.position, traj.orientation, traj.linear_velocity,
                                             traj.angular_velocity], axis=1)).all(axis=1)
        if not finite.all():
            raise PhysicsError(f"scene {self.scene.scene_id!r}, object {object_id}: the simulated state is not finite "
                               f"from tick {int(np.argmin(finite)) + 1} (impulse {impulse.tolist()} N s at "
                               f"{point.tolist()})")
        return traj

    def _events(self, obj, body: int, start_pos, start_orn, traj: Trajectory, new_contacts: set[int]) -> PushEvents:
        id_of = {b: o for o, b in self.body_of.items()}
        walls = set(self.walls)
        displacement = arith.norm(traj.position[-1] - start_pos) if traj.ticks else 0.0
        start_low = float(_lowest_z(start_pos[None], start_orn[None], obj.box.half_extents)[0])
        # where it ends, not its deepest point: a box that topples onto the floor dips into it for a few ticks
        lowest = float(_lowest_z(traj.position[-1:], traj.orientation[-1:], obj.box.half_extents)[0]) \
            if traj.ticks else start_low
        tilt = float(_tilt_deg(traj.orientation).max()) if traj.ticks else 0.0
        return PushEvents(
            moved=displacement > MOVED_M, displacement_m=displacement,
            touched_wall=bool(new_contacts & walls),
            touched_objects=tuple(sorted(id_of[b] for b in new_contacts if b in id_of and b != body)),
            fell=lowest < start_low - FELL_M, max_tilt_deg=tilt, toppled=tilt > TOPPLE_DEG)

    def _check_push(self, obj, point, impulse) -> tuple[np.ndarray, np.ndarray]:
        """(point, impulse) as float arrays; PhysicsError if either is out of the module's bounds."""
        where = f"scene {self.scene.scene_id!r}, object {obj.id}"
        point, impulse = np.asarray(point, float), np.asarray(impulse, float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise PhysicsError(f"{where}: impact point must be 3 finite numbers, got {point.tolist()}")
        if impulse.shape != (3,) or not np.all(np.isfinite(impulse)):
            raise PhysicsError(f"{where}: impulse must be 3 finite numbers, got {impulse.tolist()}")
        scale = float(np.abs(impulse).max())
        magnitude = scale * arith.norm(impulse / scale) if scale > 0 else 0.0  # no overflow at 1e300
        if not magnitude <= MAX_IMPULSE:
            raise PhysicsError(f"{where}: impulse {impulse.tolist()} (|J| = {magnitude:.4g} N s) exceeds the bound "
                               f"{MAX_IMPULSE:g} N s (sim.physics.MAX_IMPULSE)")
        distance = distance_to_box(obj.box, point)
        if distance > IMPACT_TOLERANCE:
            raise PhysicsError(f"{where}: impact point {point.tolist()} lies {distance:.3g} m from the object's box, "
                               f"more than the tolerance {IMPACT_TOLERANCE:g} m (sim.physics.IMPACT_TOLERANCE)")
        return point, impulse

    def velocities_after_impulse(self, body: int, point: np.ndarray, impulse: np.ndarray):
        """Linear and angular velocity of ``body`` right after ``impulse`` at ``point`` (lists, world frame)."""
        p = self.p
        mass, inertia_local = self._dynamics[body]
        pos, orn = self._call(p.getBasePositionAndOrientation, body)
        lin, ang = self._call(p.getBaseVelocity, body)
        R = np.array(self._call(p.getMatrixFromQuaternion, orn)).reshape(3, 3)
        with np.errstate(divide="ignore", invalid="ignore"):  # a degenerate box: non-finite, refused by push()
            inertia_world_inv = arith.matmul(arith.matmul(R, np.diag(1.0 / inertia_local)), R.T)
            r = point - np.array(pos)
            new_lin = np.array(lin) + impulse / mass
            new_ang = np.array(ang) + arith.matmul(inertia_world_inv, np.cross(r, impulse))
        return new_lin.tolist(), new_ang.tolist()

    def close(self) -> None:
        if self.client is not None:
            self.p.disconnect(physicsClientId=self.client)
            self.client = None

    def __enter__(self) -> "Simulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
