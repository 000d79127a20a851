"""What the commands say on the terminal: one prefix for every progress line, and the backends' chatter off.

``log`` writes a line to stderr (stdout is kept for results: tables, run ids); ``quiet_backends`` turns off the
info chatter of Lightning and MLflow (banners, tips, table creation), leaving warnings.
"""

from __future__ import annotations

import sys


def log(message: str, prefix: str = "forscene-bench") -> None:
    print(f"[{prefix}] {message}", file=sys.stderr, flush=True)


def quiet_backends() -> None:
    """Lightning's and MLflow's info chatter off; warnings stay."""
    import logging
    import warnings

    import mlflow  # noqa: F401  (it sets its loggers' levels when imported: import it first, then override)

    for name in ("pytorch_lightning", "lightning_fabric", "mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*LeafSpec.*")  # a deprecation inside Lightning itself
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")  # num_workers=0 is our choice
    warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not empty.*")  # --resume
    warnings.filterwarnings("ignore", message=".*custom batch sampler `EpochBatches`.*")  # it returns every row
    warnings.filterwarnings("ignore", message=".*your dataloader is not resumable.*")  # the data module resumes it
