"""Ray as the distributed engine (optional extra: ``pip install -e '.[ray]'``).

* :func:`build_shards`: each scene still to build is one Ray task calling ``data.build.build_shard`` (the same
  worker the local pool runs), so shards, resume and the manifest are the local build's and the checksum is
  the same for the same seed.
* :func:`sweep_runner`: a ``runner`` for ``sweep.run_sweep``; every configuration is one Ray task calling
  ``sweep.run_one`` with its resource request (``num_cpus``, ``num_gpus``). The tasks are submitted together and
  gathered in the sweep's order; a task that fails or whose worker dies is retried (``max_retries``) and then
  reported by the sweep by its model, seed and held-out category.

``address``: ``None`` starts a local Ray instance with this machine's CPUs, ``auto`` joins the cluster this
machine belongs to, ``ray://HOST:10001`` (or ``HOST:6379``) joins another. An already initialised Ray
(``ray.init`` called by the caller, e.g. a test) is used as it is.
"""

from __future__ import annotations

from benchmark.data.build import build_shard
from benchmark.errors import UserError
from benchmark.sweep import run_one

INSTALL = "the Ray engine needs Ray: pip install -e '.[ray]' (or pip install 'ray>=2.9')"


def require_ray():
    """The ``ray`` module, or a UserError (exit 2) saying how to install it."""

    try:
        import ray
    except ImportError:
        raise UserError(INSTALL) from None
    return ray


def init(address: str | None = None):
    """``ray.init`` once (no-op if Ray is already initialised); returns the ray module."""
    ray = require_ray()
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    return ray


# ------------------------------------------------------------------------------------------ data build


def build_shards(source, config, out, digest: str, scene_ids: list[str], *, address: str | None = None,
                 on_done=None, max_retries: int = 2) -> list[dict]:
    """Every scene of ``scene_ids`` as one Ray task (``build_shard``); metadata in completion order.

    Shards are written by the tasks straight into ``out`` (a folder every Ray node sees: a shared file system
    on a cluster). ``on_done(meta)`` is called as each shard completes."""

    ray = init(address)
    task = ray.remote(max_retries=max_retries)(build_shard)
    source_ref, config_ref = ray.put(source), ray.put(config)
    pending = [task.remote(source_ref, sid, config_ref, out, digest) for sid in scene_ids]
    metas = []
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        meta = ray.get(ready[0])
        metas.append(meta)
        if on_done is not None:
            on_done(meta)
    return metas


# --------------------------------------------------------------------------------------------- sweeps


class SweepRunner:
    """A ``runner`` for ``run_sweep``: :meth:`submit` sends every config as a Ray task first, then the sweep's
    loop calls the runner once per config (in order) and gets that task's :class:`~benchmark.sweep.Outcome`
    (or its exception: a failed task, reported by the sweep with the config's name)."""

    def __init__(self, *, address: str | None = None, cpus_per_run: float = 1.0, gpus_per_run: float = 0.0,
                 max_retries: int = 1):
        self.ray = init(address)
        self.options = {"num_cpus": cpus_per_run, "num_gpus": gpus_per_run, "max_retries": max_retries}
        self.refs: dict[int, object] = {}

    def submit(self, configs, *, tracking_uri: str, runs_dir, sweep_id: str, parent_run_id: str | None) -> None:
        task = self.ray.remote(**self.options)(run_one)
        for config in configs:
            self.refs[id(config)] = task.remote(config, tracking_uri=tracking_uri, runs_dir=str(runs_dir),
                                                sweep_id=sweep_id, parent_run_id=parent_run_id, progress=False)

    def __call__(self, config, **kwargs):
        ref = self.refs.pop(id(config), None)
        if ref is None:  # not submitted ahead: run this one as a task now
            from benchmark.sweep import run_one

            ref = self.ray.remote(**self.options)(run_one).remote(config, **{**kwargs, "progress": False})
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as e:
            cause = e.cause if getattr(e, "cause", None) is not None else e
            raise RuntimeError(f"Ray task failed: {type(cause).__name__}: {cause}") from None
        except self.ray.exceptions.RayError as e:  # a worker or node died after its retries
            raise RuntimeError(f"Ray task lost: {type(e).__name__}: {e}") from None
