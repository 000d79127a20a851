"""Rules in a run: fit a registered rule on the training split, predict the test split; the floors of every run.

A rule (``benchmark.registry.register_rule``) is built as ``cls(seed=..., **model_kwargs)`` (plus
``data_dir=...`` when it reads the scenes), fitted on the push table of the training split(s) and asked for
the test split's ``(N, 6)`` predictions. :func:`score_floors` runs the floor rules ``FLOORS`` beside every run
(network or rule), so each printed number stands next to what a trivial rule scores on the same test pushes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.data.format import labels_of
from benchmark.errors import ConfigError
from benchmark.eval.metrics import evaluate
from benchmark.registry import model_entry

# rules printed and logged beside every run; force_lookup is the strongest (what the force alone gives): a run
# below any of them is warned about
FLOORS = ("most_frequent", "force_direction", "force_lookup")


def rule_arguments(cls, seed: int, data_dir, kwargs: dict | None = None) -> dict:
    """The keyword arguments a rule class is built with: ``seed``, ``kwargs`` and, if it reads scenes,
    ``data_dir``."""
    out = {"seed": seed, **(kwargs or {})}
    if getattr(cls, "needs_data_dir", False):
        out["data_dir"] = str(data_dir)
    return out


def build_rule(name: str, seed: int, data_dir: Path, kwargs: dict | None = None):
    """The registered rule ``name`` with ``kwargs``; ConfigError names bad kwargs."""

    cls = model_entry(name).factory
    _check_kwarg_types(name, cls, kwargs or {})
    try:
        return cls(**rule_arguments(cls, seed, data_dir, kwargs))
    except TypeError as e:
        raise ConfigError(f"model {name!r}: bad model_kwargs {kwargs} ({e})") from None
    except ValueError as e:
        raise ConfigError(f"model {name!r}: {e}") from None


def _check_kwarg_types(name: str, cls, kwargs: dict) -> None:
    """ConfigError naming a model_kwargs value whose type is not its parameter's default's (a number where a
    number is expected: an int for an int, an int or a float for a float; a bool for a bool)."""
    import inspect

    params = inspect.signature(cls).parameters
    for key, value in kwargs.items():
        if key not in params or params[key].default is inspect.Parameter.empty or params[key].default is None:
            continue
        default = params[key].default
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        else:
            continue
        if not ok:
            raise ConfigError(f"model {name!r}: model_kwargs.{key} must be a {type(default).__name__} "
                              f"(default {default!r}), got {value!r}")


def fit_predict(name: str, train, test, seed: int, data_dir: Path, kwargs: dict | None = None):
    """(fitted rule, (N_test, 6) int64 predictions in ``test`` row order)."""
    rule = build_rule(name, seed, data_dir, kwargs).fit(train)
    preds = np.asarray(rule.predict(test), dtype=np.int64)
    if preds.shape != (len(test), 6):
        raise RuntimeError(f"rule {name!r} predicted shape {preds.shape}, expected ({len(test)}, 6)")
    return rule, preds


def score_floors(train, test, seed: int, data_dir: Path, *, outcomes=None, subsets=None) -> dict[str, dict]:
    """Metrics of each floor rule on ``test`` (fitted on ``train``): ``{name: evaluator dict}``.

    ``outcomes`` / ``subsets``: the evaluator's (``benchmark.eval.outcomes.evaluation_inputs``), for the rows
    of ``test``; None leaves their metrics out."""

    truth, categories = labels_of(test), test["category"].to_numpy()
    return {name: evaluate(truth, fit_predict(name, train, test, seed, data_dir)[1], categories, outcomes=outcomes,
                           subsets=subsets) for name in FLOORS}
