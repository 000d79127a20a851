"""A DDP worker process (``python -m benchmark.train.ddp_worker``, started by ``ddp.WorkerLauncher``): it joins
the run described in ``FORSCENE_DDP_WORKER`` and trains, validates and predicts beside rank zero through the same
public entry point a run uses, ``benchmark.train.run.train_and_test`` (see ``benchmark.train.ddp``)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

from benchmark import signals
from benchmark.console import quiet_backends
from benchmark.data.format import load_manifest
from benchmark.train import ddp, run
from benchmark.train.config import RunConfig
from benchmark.train.prepare import resolve_depth_run


def worker_main() -> int:
    """A worker process: join the run in ``FORSCENE_DDP_WORKER`` and train, validate and predict with rank zero."""
    for s in signals.SIGNALS:
        signal.signal(s, signal.SIG_IGN)  # rank zero decides (RankZeroSignals)
    spec = json.loads(os.environ[ddp.WORKER_ENV])
    quiet_backends()
    run.log = lambda message: None  # rank zero speaks for the run; errors still reach stderr as tracebacks
    config = RunConfig.from_dict(spec["config"], ddp.WORKER_ENV)
    data = Path(spec["data"])
    manifest = load_manifest(data)
    try:
        run.train_and_test(config, ddp.NullTracker(spec["tracking_uri"]), spec["run_id"], Path(spec["run_dir"]), data,
                           manifest, Path(spec["resume"]) if spec.get("resume") else None, False, [],
                           spec.get("trainer_overrides") or {}, time.perf_counter(),
                           depth_run=resolve_depth_run(config, spec["tracking_uri"], manifest))  # rank zero's, by id
    except signals.Interrupted:
        return 0  # rank zero stopped the run (and marks it KILLED)
    return 0


if __name__ == "__main__":
    sys.exit(worker_main())
