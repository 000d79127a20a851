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

Signals (``benchmark.signals``): ``ray.init`` replaces the SIGTERM handler (Python's with ``sys.exit``, the C one
with a stack dump and exit 15); :func:`init` puts the command's handlers back, so SIGTERM / SIGINT raise
``Interrupted`` in the driver, also while it waits in ``ray.wait`` / ``ray.get``. Then a build cancels its tasks
(a shard is written atomically: a killed task leaves only a temporary, removed by the next build) and a sweep
:meth:`SweepRunner.stop` s its runs: each task runs ``run_one`` under the command's handlers, so the SIGINT that
``ray.cancel`` sends it stops the run as a signal stops a local one (``last.ckpt`` at the end of the current
training batch, the run KILLED); what has not stopped within ``STOP_S`` is force-cancelled, and a child left
RUNNING with its lock free is marked KILLED by the driver. A local instance started here is shut down on the
way out, and a watchdog process (``liveness.Watchdog``) ends what is left of it (Ray's agents, which otherwise
outlive a SIGKILLed driver by a minute or more) when the driver ends, SIGKILL included.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import time

from benchmark import signals
from benchmark.data.build import build_shard
from benchmark.errors import UserError
from benchmark.liveness import Watchdog, descendants, process_table, reap_dead_runs
from benchmark.sweep import Outcome, run_one

POLL_S = 0.5  # a signal reaches a driver waiting for Ray within this many seconds
STOP_S = 30.0  # how long a stopped sweep waits for its runs to save their state and end KILLED
_local: dict = {}  # the local instance this process started: {"watchdog": Watchdog}

INSTALL = "the Ray engine needs Ray: pip install -e '.[ray]' (or pip install 'ray>=2.9')"


def require_ray():
    """The ``ray`` module, or a UserError (exit 2) saying how to install it."""

    try:
        import ray
    except ImportError:
        raise UserError(INSTALL) from None
    return ray


def init(address: str | None = None):
    """``ray.init`` once (no-op if Ray is already initialised); returns the ray module. The signal handlers
    are the caller's afterwards (module docstring). A local instance (``address`` None) started here gets a
    watchdog for its processes, and is shut down (:func:`shutdown`) at the latest when the interpreter exits."""
    ray = require_ray()
    if not ray.is_initialized():
        before = set(descendants([os.getpid()]))
        with signals.kept_handlers():
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        if address is None and not os.environ.get("RAY_ADDRESS"):  # we started the node: it is ours to end
            started = [pid for pid, (ppid, _) in process_table().items() if ppid == os.getpid() and pid not in before]
            _local["watchdog"] = Watchdog(started)
            atexit.register(shutdown)  # before Ray's own exit hook (atexit runs the last registered first)
    return ray


def shutdown() -> None:
    """Shut down the local Ray instance this process started (nothing else: a cluster joined, or a Ray
    initialised by the caller, stays), and let its watchdog end what is left of its processes."""
    watchdog = _local.pop("watchdog", None)
    if watchdog is None:
        return
    import ray

    try:
        ray.shutdown()
    finally:
        watchdog.close()


def _waiting(call, *args, **kwargs):
    """``call`` (``ray.wait`` / ``ray.get``), with a signal that came while it waited raised as itself: Ray's
    core worker may run the handler from C (``check_signals``) and then wraps the ``Interrupted`` it raises in a
    ``SystemError`` ("returned a result with an exception set")."""
    try:
        return call(*args, **kwargs)
    except SystemError as e:
        seen, cause = set(), e
        while cause is not None and id(cause) not in seen:
            if isinstance(cause, signals.Interrupted):
                raise cause from None
            seen.add(id(cause))
            cause = cause.__cause__ or cause.__context__
        raise


def _get(ray, ref, poll_s: float = POLL_S):
    """``ray.get(ref)`` that a signal interrupts within ``poll_s``: ``ray.get`` alone does not look at signals
    until the object is there (Ray 2.61), so this waits in ``ray.wait`` slices first."""
    while not _waiting(ray.wait, [ref], num_returns=1, timeout=poll_s)[0]:
        pass
    return _waiting(ray.get, ref)


def _cancel(ray, refs, force: bool) -> None:
    for ref in refs:
        with contextlib.suppress(Exception):  # done already, or its worker gone: nothing to cancel
            ray.cancel(ref, force=force)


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
    try:
        while pending:
            ready, pending = _waiting(ray.wait, pending, num_returns=1, timeout=POLL_S)
            if not ready:
                continue
            meta = _waiting(ray.get, ready[0])
            metas.append(meta)
            if on_done is not None:
                on_done(meta)
    except BaseException:  # a signal (or a failed task): no task goes on writing into ``out``
        _cancel(ray, pending, force=True)
        shutdown()
        raise
    return metas


# --------------------------------------------------------------------------------------------- sweeps


def run_one_task(config, **kwargs) -> Outcome:
    """``sweep.run_one`` as a Ray task runs it: under the command's signal handlers (in the worker's main thread,
    where Ray runs a task), so the SIGINT of ``ray.cancel`` (or a SIGTERM to the worker) stops the run as it
    stops a local one; such a run comes back as an Outcome ``killed`` (its run KILLED in the store)."""
    try:
        with signals.handle_signals():
            return run_one(config, **kwargs)
    except signals.Interrupted as e:
        return Outcome(e.run_id or "", "killed", config, str(e))


class SweepRunner:
    """A ``runner`` for ``run_sweep``: :meth:`submit` sends every config as a Ray task first, then the sweep's
    loop calls the runner once per config (in order) and gets that task's :class:`~benchmark.sweep.Outcome`
    (or its exception: a failed task, reported by the sweep with the config's name). On a signal the sweep calls
    :meth:`stop`."""

    def __init__(self, *, address: str | None = None, cpus_per_run: float = 1.0, gpus_per_run: float = 0.0,
                 max_retries: int = 1):
        self.ray = init(address)
        self.options = {"num_cpus": cpus_per_run, "num_gpus": gpus_per_run, "max_retries": max_retries}
        self.refs: dict[int, object] = {}
        self.configs: dict[int, object] = {}
        self.where: dict = {}
        self.started = time.time()

    def submit(self, configs, *, tracking_uri: str, runs_dir, sweep_id: str, parent_run_id: str | None) -> None:
        task = self.ray.remote(**self.options)(run_one_task)
        self.where = {"tracking_uri": tracking_uri, "runs_dir": str(runs_dir)}
        for config in configs:
            self.configs[id(config)] = config
            self.refs[id(config)] = task.remote(config, tracking_uri=tracking_uri, runs_dir=str(runs_dir),
                                                sweep_id=sweep_id, parent_run_id=parent_run_id, progress=False)

    def stop(self, wait_s: float = STOP_S) -> list[Outcome]:
        """Stop every run not yet gathered: ``ray.cancel`` (a SIGINT in its worker: the run saves ``last.ckpt``
        at the end of its training batch and ends KILLED), up to ``wait_s`` seconds for them (a second signal
        cuts it short), then force-cancel the rest, mark their runs KILLED (RUNNING with a free lock, started
        since this runner was made) and shut a local Ray instance down. Returns the outcomes that came back."""
        ray, outcomes = self.ray, []
        refs = {ray_ref: key for key, ray_ref in self.refs.items()}
        self.refs = {}
        _cancel(ray, refs, force=False)
        try:
            left, end = list(refs), time.monotonic() + wait_s
            while left and time.monotonic() < end:
                ready, left = _waiting(ray.wait, left, num_returns=1, timeout=min(POLL_S, max(0.0, end - time.monotonic())))
                for ref in ready:
                    try:
                        outcome = _waiting(ray.get, ref)
                    except Exception as e:  # noqa: BLE001 - cancelled before it started, or failed
                        outcome = Outcome("", "killed", self.configs[refs[ref]], f"{type(e).__name__}")
                    outcomes.append(outcome)
            _cancel(ray, left, force=True)
        except signals.Interrupted:  # a second signal: no more waiting
            _cancel(ray, list(refs), force=True)
        finally:
            shutdown()
            if self.where:
                reap_dead_runs(self.where["tracking_uri"], self.where["runs_dir"], status="KILLED",
                               started_after=self.started, why="stopped with its sweep",
                               found_by="forscene-bench sweep (stopped)")
        return [o for o in outcomes if isinstance(o, Outcome)]

    def __call__(self, config, **kwargs):
        ref = self.refs.get(id(config))
        if ref is None:  # not submitted ahead: run this one as a task now
            ref = self.ray.remote(**self.options)(run_one_task).remote(config, **{**kwargs, "progress": False})
            self.configs[id(config)] = config
            self.refs[id(config)] = ref
        try:
            outcome = _get(self.ray, ref)  # a signal here raises Interrupted: the sweep then calls stop()
        except self.ray.exceptions.RayTaskError as e:
            self.refs.pop(id(config), None)
            cause = e.cause if getattr(e, "cause", None) is not None else e
            raise RuntimeError(f"Ray task failed: {type(cause).__name__}: {cause}") from None
        except self.ray.exceptions.RayError as e:  # a worker or node died after its retries
            self.refs.pop(id(config), None)
            raise RuntimeError(f"Ray task lost: {type(e).__name__}: {e}") from None
        self.refs.pop(id(config), None)
        return outcome
