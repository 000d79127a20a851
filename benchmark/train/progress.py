"""Training progress for a log: one line per few percent of the steps and one per validation.

Lightning's progress bar redraws itself with carriage returns, which a terminal shows as one moving line and a
log file (CI, ``make run > log``) as thousands. :func:`progress_callbacks` picks the bar when stderr is a
terminal and :class:`LogLines` otherwise:

    [forscene-bench] step 120/400 (30%)  epoch 3  train/loss 2.3112  lr 6.9e-04  41 s
    [forscene-bench] validation at step 120: val/exact 0.2143  val/loss 2.5012
"""

from __future__ import annotations

import math
import sys
import time

import pytorch_lightning as pl

from benchmark.liveness import Heartbeat

PERCENT_STEP = 5  # a line every this many percent of max_steps


def _numbers(metrics: dict, prefix: str) -> str:
    parts = []
    for key in sorted(k for k in metrics if k.startswith(prefix)):
        value = float(metrics[key])
        parts.append(f"{key} {value:.4f}")
    return "  ".join(parts)


class LogLines(pl.Callback):
    """Plain progress lines on ``stream`` (stderr): every ``percent`` % of ``max_steps`` and after each validation."""

    def __init__(self, percent: int = PERCENT_STEP, stream=None):
        self.percent = percent
        self.stream = stream
        self._next = 0
        self._t0 = time.perf_counter()

    def _print(self, text: str) -> None:
        print(f"[forscene-bench] {text}", file=self.stream or sys.stderr, flush=True)

    def _every(self, trainer) -> int:
        return max(1, math.ceil(trainer.max_steps * self.percent / 100)) if trainer.max_steps > 0 else 50

    def on_train_start(self, trainer, pl_module) -> None:
        self._t0 = time.perf_counter()
        every = self._every(trainer)
        self._next = (trainer.global_step // every + 1) * every  # a resumed run continues the grid

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        step = trainer.global_step
        if step < self._next and step != trainer.max_steps:
            return
        self._next = (step // self._every(trainer) + 1) * self._every(trainer)
        total = trainer.max_steps if trainer.max_steps > 0 else "?"
        share = f" ({100 * step / trainer.max_steps:.0f}%)" if trainer.max_steps > 0 else ""
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        text = f"step {step}/{total}{share}  epoch {trainer.current_epoch}"
        if loss is not None:
            text += f"  train/loss {float(loss):.4f}"
        if trainer.optimizers:
            text += f"  lr {trainer.optimizers[0].param_groups[0]['lr']:.2e}"
        self._print(f"{text}  {time.perf_counter() - self._t0:.0f} s")

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        self._print(f"validation at step {trainer.global_step}: {_numbers(trainer.callback_metrics, 'val/')}")


def progress_callbacks(progress: bool, stream=None) -> tuple[bool, list]:
    """(enable Lightning's bar, extra callbacks): the bar on a terminal, :class:`LogLines` otherwise, none
    without ``progress``."""
    if not progress:
        return False, []
    out = stream or sys.stderr
    if hasattr(out, "isatty") and out.isatty():
        return True, []
    return False, [LogLines(stream=stream)]


class HeartbeatCallback(pl.Callback):
    """Beats the run's heartbeat (``benchmark.liveness.Heartbeat``) from the loop: at the start of fitting and
    testing and after every training, validation and test batch (the beat itself is throttled)."""

    def __init__(self, run_dir):
        self.heart = Heartbeat(run_dir)

    def _beat(self, *args, **kwargs) -> None:
        self.heart.beat()

    on_fit_start = on_test_start = _beat
    on_train_batch_end = on_validation_batch_end = on_test_batch_end = on_predict_batch_end = _beat
