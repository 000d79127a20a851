"""The evaluation protocol of a run: which weights are tested, and with what test-time augmentation.

Two numbers are comparable only when they were made the same way. Besides the dataset ID, a network's test
figure depends on two choices that are not part of the model:

* **selection**: ``last`` (the weights after ``max_steps``, the paper's protocol) or ``best_val`` (the
  checkpoint of highest validation exact, ``model_selection``);
* **test-time augmentation** (``tta``): ``mirror`` (the mean of the softmaxes of the push and of its mirror
  image, ``eval_mirror``) or ``none``.

Their pair is the protocol's name, ``last+mirror``. A rule is fitted, not trained: its protocol is ``rule``, and
a submission's is ``submitted`` (whatever its author did, declared in its metadata); both join any table. Every
run records the three tags of :func:`protocol_tags`; the leaderboard shows networks of different protocols in
different tables (:func:`comparable`).

The quick profile's protocol was chosen on the validation split (docs/protocol.md): every network run at the
profile validates on a fixed schedule (``val_every_n_steps``) without acting on it, and ``recipe.ValidationRecord``
keeps each validation's per-push predictions, with and without the mirror average, in the run folder's
``validation/``, so both choices can be re-decided from finished runs without looking at the test split
(``experiments/protocol_on_val.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

PROTOCOL_TAG = "forscene.protocol"
SELECTION_TAG = "forscene.selection"
TTA_TAG = "forscene.test_time_augmentation"
RULE = "rule"
SUBMITTED = "submitted"
JOINS_ANY = (RULE, SUBMITTED, "")  # protocols that sit beside every network protocol ("": not recorded)
REFERENCE_PROTOCOL = "last+mirror"  # the quick profile's, chosen on validation (docs/protocol.md)


@dataclass(frozen=True)
class Protocol:
    selection: str  # "last" | "best_val" | "rule" | "submitted"
    tta: str  # "mirror" | "none"

    @property
    def name(self) -> str:
        return self.selection if self.selection in (RULE, SUBMITTED) else f"{self.selection}+{self.tta}"

    def tags(self) -> dict[str, str]:
        return {PROTOCOL_TAG: self.name, SELECTION_TAG: self.selection, TTA_TAG: self.tta}


def _truthy(value) -> bool:
    return str(value).strip().lower() in ("true", "1", "yes")


def network_protocol(model_selection, eval_mirror) -> Protocol:
    return Protocol("best_val" if _truthy(model_selection) else "last", "mirror" if _truthy(eval_mirror) else "none")


def protocol_of(config, kind: str) -> Protocol:
    """The protocol of a run of ``config`` whose model is of registry ``kind`` ("network" | "rule")."""
    if kind == "rule":
        return Protocol(RULE, "none")
    return network_protocol(config.model_selection, config.eval_mirror)


def protocol_tags(config, kind: str) -> dict[str, str]:
    return protocol_of(config, kind).tags()


def protocol_of_run(tags: dict, params: dict, kind: str) -> str:
    """The protocol name of a finished run: its tag, or (runs made before the tag existed) what its params say."""
    if tags.get(PROTOCOL_TAG):
        return tags[PROTOCOL_TAG]
    if kind == "submission":
        return SUBMITTED
    if kind != "network":
        return RULE
    return network_protocol(params.get("model_selection", "True"), params.get("eval_mirror", "False")).name


def comparable(a: str, b: str) -> bool:
    """Whether runs of protocols ``a`` and ``b`` may share a table."""
    return a == b or a in JOINS_ANY or b in JOINS_ANY


def load_validations(folder) -> dict[int, dict[str, np.ndarray]]:
    """``{step: {"pred", "pred_no_tta", "labels"}}`` of a run folder's ``validation/`` (empty when it has none)."""
    out = {}
    for path in sorted(Path(folder).glob("step*.npz")):
        with np.load(path) as z:
            out[int(path.stem[4:])] = {k: z[k].astype(np.int64) for k in z.files}
    return out
