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
    """The zoo's error types, if the zoo is loaded: an exception of those types implies its module is imported,
    so a user error raised before any model was touched never pays for importing torch here."""
    import sys

    found = []
    for module, name in (("baselines.registry", "UnknownModelError"), ("baselines.towers", "PretrainedWeightsError")):
        if module in sys.modules:
            found.append(getattr(sys.modules[module], name))
    return tuple(found)


def __getattr__(name: str):
    """``ERRORS`` is made on each access (the zoo may have been imported meanwhile); no torch import here."""
    if name == "ERRORS":
        return (ConfigError, PredictionsError, CheckpointError, QueryError, *_zoo_errors())
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
