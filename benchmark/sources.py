"""Scene sources: where scenes and their images come from (after the scene model and the renderer, before the
builder). A source is anything with ``name``, ``params()``, ``scene_ids()``, ``load(scene_id, rng)`` ->
:class:`benchmark.scenes.model.SceneImages` and ``split_of(scene_id, seed)``; the builder
(``benchmark.data.build``) never needs to know which one it has. Two ship: :class:`ProceduralSource` (the
built-in default, rendered here) and ``benchmark.scenes.sunrgbd.SunRgbdSource`` (real images read from disk).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Protocol

import numpy as np

from benchmark.scenes.model import SceneImages
from benchmark.scenes.procedural import ProceduralConfig, generate_scene
from benchmark.scenes.splits import PROCEDURAL_BLOCK, block_split
from benchmark.sim.render import Renderer


class SceneSource(Protocol):
    name: str

    def params(self) -> dict: ...

    def scene_ids(self) -> list[str]: ...

    def load(self, scene_id: str, rng: np.random.Generator) -> SceneImages: ...

    def split_of(self, scene_id: str, seed: int) -> str: ...


class ProceduralSource:
    """The built-in default: procedural furnished rooms rendered with pybullet's TinyRenderer."""

    name = "procedural"

    def __init__(self, scenes: int, config=None, split_block: dict | None = None):
        self.scenes = scenes
        self.config = config or ProceduralConfig()
        self.split_block = dict(PROCEDURAL_BLOCK if split_block is None else split_block)  # scenes per split per block
        self._renderer = None

    def params(self) -> dict:
        return {"scenes": self.scenes, "split_block": self.split_block, "procedural": asdict(self.config)}

    def scene_ids(self) -> list[str]:
        return [f"proc-{i:06d}" for i in range(self.scenes)]

    def load(self, scene_id: str, rng: np.random.Generator) -> SceneImages:
        if self._renderer is None:  # one renderer (and its textures) per worker process
            self._renderer = Renderer()
        scene_rng, render_rng = rng.spawn(2)
        scene = generate_scene(scene_id, scene_rng, self.config)
        out = self._renderer.render(scene, render_rng)
        return SceneImages(scene, out.rgb, out.depth, out.instances)

    def split_of(self, scene_id: str, seed: int) -> str:
        """``benchmark.scenes.splits.block_split`` of the scene's number (``proc-000123`` -> 123)."""
        return block_split(int(scene_id.rsplit("-", 1)[1]), seed, self.split_block)

    def __getstate__(self):  # the renderer holds a pybullet client: never ship it to a worker
        d = dict(self.__dict__)
        d["_renderer"] = None
        return d
