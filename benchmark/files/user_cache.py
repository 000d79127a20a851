"""The user cache folder: what the suite keeps between runs outside any runs folder or dataset.

``$FORSCENE_CACHE``, else ``$XDG_CACHE_HOME/forscene-bench``, else ``~/.cache/forscene-bench``; one sub-folder per
kind of thing kept (``force_warmup``, ``models``, ``inputs``). Everything in it may be deleted at any time: it
is rebuilt on the next use.
"""

from __future__ import annotations

import os
from pathlib import Path


def user_cache_dir(kind: str) -> Path:
    """The user cache's folder for ``kind`` (not created)."""
    root = os.environ.get("FORSCENE_CACHE")
    if not root:
        root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "forscene-bench"
    return Path(root) / kind
