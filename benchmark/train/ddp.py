"""Several devices in one run: Lightning's DDP, one process per device, rank zero the command's own process.

``forscene-bench run --set devices=N --set strategy=ddp`` (the run config's ``devices`` and ``strategy``;
``accelerator=cpu``: N CPU processes over gloo, GPUs: NCCL). One node only.

Who does what. Rank zero is the process that called :func:`benchmark.train.run.run_experiment` (the
``forscene-bench run`` command, a sweep, a Ray task, a test): it checks the config, resolves and verifies the
dataset, opens the MLflow run and its folder, as with one device. When its Trainer starts fitting,
:class:`WorkerLauncher` starts N - 1 workers, ``python -m benchmark.train.ddp_worker``, with the run in the
environment variable ``FORSCENE_DDP_WORKER`` (config, run id and folder, dataset, the checkpoint to resume from)
beside Lightning's rendezvous variables. A worker (``benchmark.train.ddp_worker``) calls the same ``run.train_and_test`` with a tracker that
records nothing, so every process makes the same collective calls in the same order, and returns after the
test predictions are gathered: only rank zero evaluates and writes the MLflow run, the predictions, the
metrics and the figures. (Lightning's own launcher re-runs ``sys.argv`` in every process: each copy would
open its own MLflow run, and a sweep, a Ray worker or pytest would be re-run whole.)

Data. The data module shards itself (``inputs.datamodule.EpochBatches``): each process takes every N-th
training batch, so one optimiser step sees N x ``batch_size`` pushes, and every N-th validation and test row,
padded to equal counts with repeats of the shard's last row. Validation metrics (``SequenceRecipe._gather``)
and test predictions (``recipe.gather_predictions``) are gathered over the processes and each row kept once,
so they are those of one process on the same weights.

Signals. Rank zero decides: the workers ignore SIGINT and SIGTERM, and at the end of every training batch
rank zero's pending signal (``benchmark.signals``) is broadcast, so that all processes write ``last.ckpt``
together (the checkpoint's barrier needs them all) and stop; rank zero marks the run KILLED. A signal that
stops rank zero anywhere else (validation, prediction, a second signal) ends the workers with SIGKILL.

Failures. A worker that dies makes rank zero's next collective fail (gloo raises at once): the run is FAILED
and the other workers are killed. Should rank zero hang instead (NCCL waits for a dead peer), the launcher's
watcher kills it ``HANG_GRACE_S`` after the worker died, as Lightning's own launcher does at once.
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytorch_lightning as pl
import torch
from lightning_fabric.plugins.environments import LightningEnvironment
from pytorch_lightning.strategies import DDPStrategy
from pytorch_lightning.strategies.launchers.subprocess_script import (
    _SubprocessScriptLauncher,
)

from benchmark import signals

WORKER_ENV = "FORSCENE_DDP_WORKER"  # the run a worker process joins (JSON), set by the launcher
RENDEZVOUS = ("MASTER_ADDR", "MASTER_PORT", "NODE_RANK", "LOCAL_RANK", "WORLD_SIZE")  # set on rank zero, restored
STRATEGIES = {"ddp": False, "ddp_find_unused_parameters_true": True}  # strategy name -> DDP's find_unused_parameters
HANG_GRACE_S = 60.0  # s rank zero may take to fail by itself after a worker died before the watcher kills it
WORKER_EXIT_WAIT_S = 60.0  # s rank zero waits for its workers to exit after the run, then kills them

warnings.filterwarnings("ignore", message=".*all_gather is deprecated.*")  # inside Lightning's own all_gather
warnings.filterwarnings("ignore", message=r".*self\.log\('val/.*sync_dist=True.*")  # gathered: the same everywhere


def process_threads(config) -> int:
    """torch threads per process: ``threads``, else this machine's cores shared among the processes."""
    return int(config.threads or max(1, (os.cpu_count() or 1) // config.devices))


def make_strategy(config, worker: dict | None):
    """The DDP strategy of ``config`` (``strategy`` in :data:`STRATEGIES`); ``worker``: the run a worker joins
    (run id and folder, dataset, tracking URI, checkpoint to resume from, trainer overrides), JSON-able."""
    spec = None
    if worker is not None:
        spec = {**worker, "config": config.to_dict()}
        try:
            spec = json.dumps(spec)
        except TypeError as e:
            raise TypeError(f"devices={config.devices}: the run handed to the DDP workers must be JSON ({e}); "
                            "trainer overrides hold plain values only") from None
    return ForSceneDDP(spec, process_threads(config), find_unused_parameters=STRATEGIES[config.strategy])


class ForSceneDDP(DDPStrategy):
    """Lightning's DDP with :class:`WorkerLauncher` and this machine's processes only (``LightningEnvironment``:
    a SLURM or torchrun environment around the command is not used)."""

    def __init__(self, worker_spec: str | None, threads: int, find_unused_parameters: bool = False):
        super().__init__(cluster_environment=LightningEnvironment(), start_method="popen",
                         find_unused_parameters=find_unused_parameters)
        self.worker_spec, self.threads = worker_spec, threads

    def _configure_launcher(self) -> None:
        self._launcher = WorkerLauncher(self.cluster_environment, self.num_processes, self.num_nodes,
                                        self.worker_spec, self.threads)

    def on_exception(self, exception: BaseException) -> None:  # any exception in fit / predict, on any rank
        super().on_exception(exception)
        if isinstance(self._launcher, WorkerLauncher):
            self._launcher.abort()


class WorkerLauncher(_SubprocessScriptLauncher):
    """Starts the worker processes (``python -m benchmark.train.ddp_worker``, stdout discarded: rank zero prints the
    result) when rank zero first fits, watches them, and afterwards gives rank zero its environment back (the
    rendezvous variables and its torch thread count), so a later run in the same process starts afresh."""

    def __init__(self, cluster_environment, num_processes: int, num_nodes: int, worker_spec: str | None,
                 threads: int):
        super().__init__(cluster_environment, num_processes, num_nodes)
        self.worker_spec, self.threads = worker_spec, threads
        self._saved: dict | None = None  # rank zero: its rendezvous variables and thread count before the run
        self._closed = threading.Event()  # set when the run is over (finish or abort): the watcher stops

    @property
    def is_interactive_compatible(self) -> bool:  # the workers run a module, not this process's script
        return True

    def launch(self, function, *args, trainer=None, **kwargs):
        if not self.cluster_environment.creates_processes_externally:  # rank zero, first fit: start the workers
            self._start_workers()
        torch.set_num_threads(self.threads)
        return function(*args, **kwargs)

    def _start_workers(self) -> None:
        if self.num_processes > 1 and self.worker_spec is None:
            raise RuntimeError("a DDP Trainer with several devices was built without the run its workers join "
                               "(benchmark.train.run passes it to build_trainer)")
        self._saved = {"env": {k: os.environ.get(k) for k in RENDEZVOUS}, "threads": torch.get_num_threads()}
        env = self.cluster_environment
        os.environ.update(MASTER_ADDR=env.main_address, MASTER_PORT=str(env.main_port), NODE_RANK="0",
                          LOCAL_RANK="0", WORLD_SIZE=str(self.num_processes * self.num_nodes))
        for local_rank in range(1, self.num_processes):
            worker_env = {**os.environ, "LOCAL_RANK": str(local_rank), WORKER_ENV: self.worker_spec}
            self.procs.append(subprocess.Popen([sys.executable, "-m", "benchmark.train.ddp_worker"], env=worker_env,
                                               stdout=subprocess.DEVNULL))
        if self.procs:
            atexit.register(self._kill_workers)
            threading.Thread(target=self._watch, name="forscene-ddp-watcher", daemon=True).start()

    def _watch(self) -> None:
        """A worker that exits with an error: kill the others; kill rank zero if it has not failed by itself
        (its collectives with the dead worker) within ``HANG_GRACE_S``."""
        while not self._closed.wait(1.0):
            failed = [(p.pid, p.returncode) for p in self.procs if p.poll() not in (None, 0)]
            if failed:
                print(f"[forscene-bench] DDP worker(s) {failed} (pid, exit code) failed: stopping the run",
                      file=sys.stderr, flush=True)
                self._kill_workers()
                if not self._closed.wait(HANG_GRACE_S):
                    print(f"[forscene-bench] rank zero still running {HANG_GRACE_S:.0f} s after a DDP worker died: "
                          "killing it", file=sys.stderr, flush=True)
                    os.kill(os.getpid(), signal.SIGKILL)
                return

    def _kill_workers(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()  # the workers ignore SIGTERM (rank zero decides)
        for p in self.procs:
            p.wait()

    def _restore(self) -> None:
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            dist.destroy_process_group()
        if self._saved is not None:
            for key, value in self._saved["env"].items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
            torch.set_num_threads(self._saved["threads"])
            self._saved = None

    def close(self) -> None:
        """After the run's last collective: wait for the workers to exit (kill them after
        ``WORKER_EXIT_WAIT_S``), leave the process group, restore rank zero's environment."""
        self._closed.set()
        deadline = time.monotonic() + WORKER_EXIT_WAIT_S
        for p in self.procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        atexit.unregister(self._kill_workers)
        bad = [(p.pid, p.returncode) for p in self.procs if p.returncode != 0]
        self._restore()
        if bad:  # the gathered predictions are whole: the run goes on
            print(f"[forscene-bench] warning: DDP worker(s) {bad} (pid, exit code) failed after the run's last "
                  "collective", file=sys.stderr, flush=True)

    def abort(self) -> None:
        """The run failed or was stopped: kill the workers, leave the process group, restore the environment."""
        self._closed.set()
        self._kill_workers()
        atexit.unregister(self._kill_workers)
        self._restore()


def finish(trainer: pl.Trainer) -> None:
    """After the test predictions are gathered (the run's last collective): every process leaves the process
    group; rank zero waits for its workers and gets its environment back. A no-op without :class:`ForSceneDDP`."""
    strategy = trainer.strategy
    if not isinstance(strategy, ForSceneDDP):
        return
    strategy.barrier("forscene-finish")
    if isinstance(strategy.launcher, WorkerLauncher):
        strategy.launcher.close()


def signal_callbacks() -> tuple[pl.Callback, pl.Callback]:
    """(first, last) callbacks of a DDP Trainer (``build_trainer``): :class:`RankZeroSignals` and its release."""
    first = RankZeroSignals()
    return first, SignalsReleased(first)


class RankZeroSignals(pl.Callback):
    """Rank zero's signals decide for every process (the first callback of a DDP Trainer).

    At each stage start rank zero takes SIGINT / SIGTERM back from Lightning (``benchmark.signals``) and the
    workers ignore them. At the end of each training batch rank zero broadcasts its pending signal; on it the
    workers take part in rank zero's ``last.ckpt`` (``trainer.save_checkpoint``: written by rank zero, a barrier
    for all) and stop, as rank zero's ``stop_on_signal`` callback does later in the same hook. From the
    broadcast to the end of the batch's callbacks (:class:`SignalsReleased`, the last one) rank zero holds a
    new signal back, so that ``stop_on_signal`` acts on the broadcast one only; the held signal then counts as
    arriving at that moment (pending for the next batch). A second signal while one is pending or held stops
    rank zero at once (the workers are then killed, ``ForSceneDDP.on_exception``).
    """

    def __init__(self):
        self.held: int | None = None  # rank zero: a signal that came while holding
        self.holding = False

    def _take_signals(self, trainer) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        if trainer.is_global_zero:
            signals.install()
        else:
            for s in signals.SIGNALS:
                signal.signal(s, signal.SIG_IGN)

    def on_train_start(self, trainer, pl_module) -> None:
        self._take_signals(trainer)

    def on_validation_start(self, trainer, pl_module) -> None:
        self._take_signals(trainer)

    def on_test_start(self, trainer, pl_module) -> None:
        self._take_signals(trainer)

    def on_predict_start(self, trainer, pl_module) -> None:
        self._take_signals(trainer)

    def _hold(self, signum, frame) -> None:
        if signals.pending() is not None or self.held is not None:
            raise signals.Interrupted(signum)  # a second signal: at once, as benchmark.signals does
        self.held = signum

    def release(self, deliver: bool = True) -> None:
        """Rank zero: ``benchmark.signals``' handler back; a held signal delivered to it now (``deliver``)."""

        if not self.holding:
            return
        self.holding = False
        signals.install()
        held, self.held = self.held, None
        if held is not None and deliver:
            signals._handler(held, None)  # pending at the next batch boundary (or raised at once outside training)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.world_size < 2:
            return
        if trainer.is_global_zero:
            if threading.current_thread() is threading.main_thread():
                for s in signals.SIGNALS:
                    signal.signal(s, self._hold)
                self.holding = True
            trainer.strategy.broadcast(signals.pending(), src=0)  # held from here: pending() stays what was sent
            return
        decided = trainer.strategy.broadcast(None, src=0)
        if decided is not None:
            trainer.save_checkpoint(Path(trainer.default_root_dir or ".") / "checkpoints" / "last.ckpt")  # rank zero writes
            raise signals.Interrupted(decided)

    def on_train_end(self, trainer, pl_module) -> None:
        self.release()  # before stop_on_signal's on_train_end, which stops before testing on a pending signal

    def on_exception(self, trainer, pl_module, exception) -> None:
        self.release(deliver=False)  # the run is stopping anyway


class SignalsReleased(pl.Callback):
    """The last callback of a DDP Trainer: ends :class:`RankZeroSignals`' hold after the batch's callbacks."""

    def __init__(self, first: RankZeroSignals):
        self.first = first

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.first.release()


class NullTracker:
    """What a worker logs to: nothing (rank zero writes the MLflow run); ``uri`` for reading, e.g. a depth run."""

    def __init__(self, uri: str):
        self.uri = uri

    def __getattr__(self, name):
        if name.startswith(("log_", "set_")):  # every write of benchmark.tracking.Tracker: nothing
            return lambda *args, **kwargs: None
        raise AttributeError(name)
