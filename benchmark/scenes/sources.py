"""Scene sources: where scenes come from. Each yields scene ids and, per id, a scene with its images.

A source is anything with ``name``, ``params()``, ``scene_ids()``, ``load(scene_id, rng)`` and
``split_of(scene_id, seed)``. The builder (``benchmark.data.build``) never needs to know which one it has.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from benchmark.scenes.model import Scene

# The paper's split proportions (SUN RGB-D images): train : val : test = 2666 : 2619 : 5050.
SPLIT_COUNTS = {"train": 2666, "val": 2619, "test": 5050}
# Procedural rooms (format 2): 60 : 15 : 25. SUN RGB-D keeps 26 % for training because its official split does;
# a generated dataset need not, and the paper itself trained on train + val (30,655 of 65k sequences).
PROCEDURAL_SPLIT_SHARES = {"train": 0.60, "val": 0.15, "test": 0.25}


@dataclass
class SceneImages:
    scene: Scene
    rgb: np.ndarray  # (H, W, 3) uint8, the image the models see
    depth: np.ndarray  # (H, W) float32 metres along the camera axis, 0 = invalid
    instances: np.ndarray  # (H, W) uint16, object id per pixel, 0 = none
    rgb_bytes: bytes | None = None  # the source's encoded image (e.g. a real JPEG), stored as is if given
    rgb_suffix: str = ".png"


class SceneSource(Protocol):
    name: str

    def params(self) -> dict: ...

    def scene_ids(self) -> list[str]: ...

    def load(self, scene_id: str, rng: np.random.Generator) -> SceneImages: ...

    def split_of(self, scene_id: str, seed: int) -> str: ...


def stable_hash(text: str) -> int:
    """A 63-bit integer from a string, the same on every machine and Python run (unlike ``hash``)."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def hash_split(scene_id: str, seed: int, shares: dict | None = None) -> str:
    """train / val / test in the proportions ``shares`` (default: the paper's, ``SPLIT_COUNTS``), a pure
    function of the scene id and the seed. Re-generating or extending a dataset never moves a scene between
    splits."""
    shares = SPLIT_COUNTS if shares is None else shares
    total = float(sum(shares.values()))
    u = stable_hash(f"split:{seed}:{scene_id}") / float(1 << 63)
    if u < shares["train"] / total:
        return "train"
    if u < (shares["train"] + shares["val"]) / total:
        return "val"
    return "test"


class ProceduralSource:
    """The built-in default: procedural furnished rooms rendered with pybullet's TinyRenderer."""

    name = "procedural"

    def __init__(self, scenes: int, config=None, split_shares: dict | None = None):
        from benchmark.scenes.procedural import ProceduralConfig

        self.scenes = scenes
        self.config = config or ProceduralConfig()
        self.split_shares = dict(PROCEDURAL_SPLIT_SHARES if split_shares is None else split_shares)
        self._renderer = None

    def params(self) -> dict:
        return {"scenes": self.scenes, "split_shares": self.split_shares, "procedural": asdict(self.config)}

    def scene_ids(self) -> list[str]:
        return [f"proc-{i:06d}" for i in range(self.scenes)]

    def load(self, scene_id: str, rng: np.random.Generator) -> SceneImages:
        from benchmark.scenes.procedural import generate_scene
        from benchmark.sim.render import Renderer

        if self._renderer is None:  # one renderer (and its textures) per worker process
            self._renderer = Renderer()
        scene_rng, render_rng = rng.spawn(2)
        scene = generate_scene(scene_id, scene_rng, self.config)
        out = self._renderer.render(scene, render_rng)
        return SceneImages(scene, out.rgb, out.depth, out.instances)

    def split_of(self, scene_id: str, seed: int) -> str:
        return hash_split(scene_id, seed, self.split_shares)

    def __getstate__(self):  # the renderer holds a pybullet client: never ship it to a worker
        d = dict(self.__dict__)
        d["_renderer"] = None
        return d
