"""SIGTERM and SIGINT: a command stops with exit code 128 + the signal (143 / 130), never 0 or a traceback.

``forscene-bench`` installs :func:`handle_signals` for the whole command. Outside a training loop a signal
raises :class:`Interrupted` at once. Inside one (:func:`stop_on_signal`, a Lightning callback that ``run``
adds) the first signal is remembered and the loop stops at the end of the current training batch, where it
writes ``last.ckpt`` (the state ``--resume`` continues from, the same as a periodic checkpoint) and raises
:class:`Interrupted`; a second signal raises at once. ``run`` marks its MLflow run KILLED either way.

:class:`Interrupted` is a ``BaseException`` but not a ``KeyboardInterrupt``: Lightning turns a
KeyboardInterrupt inside ``fit`` into ``sys.exit(1)``, and ``except Exception`` must not swallow it. Imports
nothing heavy (Lightning only inside :func:`stop_on_signal`).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from benchmark.files.atomic import atomic_path

SIGNALS = (signal.SIGTERM, signal.SIGINT)

_pending: int | None = None  # the signal a training loop has been asked to stop for
_deferring = 0  # > 0 while a training loop stops at its next batch boundary instead of at once


class Interrupted(BaseException):
    """The command was stopped by ``signum``; its exit code is 128 + ``signum``. ``run_id``: the MLflow run it
    stopped, where one is known (``sweep.run_one`` sets it)."""

    run_id: str | None = None

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"stopped by {signal.Signals(self.signum).name}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def _handler(signum, frame) -> None:
    global _pending
    if _deferring and _pending is None:
        _pending = signum
        print(f"[forscene-bench] {signal.Signals(signum).name}: stopping after this training batch (saving "
              "last.ckpt); send it again to stop at once", file=sys.stderr, flush=True)
        return
    raise Interrupted(signum)


def install() -> None:
    """(Re)install the handler of SIGTERM and SIGINT (main thread only; a no-op elsewhere)."""
    if threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, _handler)


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """SIGTERM / SIGINT raise :class:`Interrupted` inside the block; the previous handlers come back after it."""
    global _pending, _deferring
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    _pending, _deferring = None, 0
    install()
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _pending, _deferring = None, 0


@contextlib.contextmanager
def kept_handlers() -> Iterator[None]:
    """The Python handlers of SIGTERM and SIGINT as they were before the block, installed again after it (main
    thread only). For a library that takes the signals while it starts: ``ray.init`` sets its own SIGTERM handler
    (``sys.exit``) and its core worker a C-level one (a stack dump, then exit 15) that Python does not see;
    ``signal.signal`` with the handler Python still reports puts Python's C-level handler back as well."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            if h is not None:  # None: a handler not installed from Python, nothing to put back
                signal.signal(s, h)


def pending() -> int | None:
    """The signal a training loop has been asked to stop for, or None."""
    return _pending


def stop_on_signal(last_checkpoint: str | Path):
    """A Lightning callback: during training a signal stops the loop at the end of the current batch, after
    ``last_checkpoint`` is written atomically (``files.atomic``); during validation it stops at the end of the
    current batch without a checkpoint (the last periodic one stands)."""
    import pytorch_lightning as pl

    class StopOnSignal(pl.Callback):
        def on_train_start(self, trainer, pl_module) -> None:
            global _deferring, _pending
            install()  # Lightning installed its own SIGTERM handler for fit: take the signals back
            _pending = None  # a signal before this point has raised already
            _deferring += 1

        def _leave(self) -> None:
            global _deferring
            _deferring = max(0, _deferring - 1)

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
            if _pending is not None:
                self._leave()
                with atomic_path(last_checkpoint) as tmp:
                    trainer.save_checkpoint(tmp)
                print(f"[forscene-bench] saved {last_checkpoint} at step {trainer.global_step}", file=sys.stderr,
                      flush=True)
                raise Interrupted(_pending)

        def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
            if _pending is not None and not trainer.sanity_checking:
                self._leave()
                raise Interrupted(_pending)

        def on_train_end(self, trainer, pl_module) -> None:
            self._leave()
            if _pending is not None:  # the last step was done when the signal came: stop before testing
                raise Interrupted(_pending)

        def on_exception(self, trainer, pl_module, exception) -> None:
            self._leave()

    return StopOnSignal()
