"""User-error types of the training, evaluation and prediction commands (``benchmark.cli`` prints any of
``ERRORS`` as one line and exits with code 2).

The classes are defined here, import-light, so that ``benchmark.cli`` can list them without torch; the model
zoo's own error types (an unknown model name, pretrained weights that cannot be had) are imported from it.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A profile or override is unknown or malformed (names the key and the profile file)."""


class PredictionsError(ValueError):
    """A predictions file is missing, unreadable, of the wrong columns or ids (names the file)."""


class CheckpointError(ValueError):
    """A checkpoint is missing or was not written by ``forscene-bench run``."""


class QueryError(ValueError):
    """A ``forscene-bench predict`` query is invalid (image, box, point, force)."""


def _zoo_errors() -> tuple[type[BaseException], ...]:
    try:
        from baselines.registry import UnknownModelError
        from baselines.towers import PretrainedWeightsError
    except ImportError:  # the zoo is not installed: nothing to add
        return ()
    return (UnknownModelError, PretrainedWeightsError)


def __getattr__(name: str):
    """``ERRORS`` is made on first access: importing this module for its classes stays torch-free."""
    if name == "ERRORS":
        errors = (ConfigError, PredictionsError, CheckpointError, QueryError, *_zoo_errors())
        globals()["ERRORS"] = errors
        return errors
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
