"""`forscene-bench data info`: counts, label and length histograms, per-category counts, sequence patterns."""

from __future__ import annotations

import numpy as np

from benchmark.data.format import (EVENT_COLUMNS, LABEL_COLUMNS, labels_of, load_manifest,
                                   load_outcome_table, load_pushes, table_content_digest)
from benchmark.labels.directions import CLASS_NAMES, SEQUENCE_LENGTH, STOP


def dataset_info(path, verify: bool = True, full: bool = False) -> dict:
    """Counts and histograms of a dataset; with ``verify`` its checksum is first recomputed from the files
    (:func:`benchmark.data.verify.verify_dataset`, ``full`` re-hashes every file)."""
    if verify:
        from benchmark.data.verify import verify_dataset

        manifest = verify_dataset(path, full=full)
    else:
        manifest = load_manifest(path)
    table = load_pushes(path)
    labels = labels_of(table)
    lengths = table["seq_len"].to_numpy()
    first = labels[:, 0]
    patterns = {tuple(r) for r in labels.tolist()}
    events = {}  # event -> split -> share of pushes
    for name in EVENT_COLUMNS:
        if name in table.columns:
            by = table.groupby("split")[name].mean()
            events[name] = {"all": float(table[name].mean()) if len(table) else float("nan"),
                            **{str(k): float(v) for k, v in by.items()}}
    outcomes = None
    if "n_outcomes" in table.columns:
        dist = load_outcome_table(path)
        with_dist = table[table["n_outcomes"] > 0]
        if len(with_dist):
            top = dist.groupby("push_id", sort=False)["count"].max()
            share = top / with_dist.set_index("push_id")["n_outcomes"].reindex(top.index)
            outcomes = {"pushes": int(len(with_dist)), "samples": int(with_dist["n_outcomes"].iloc[0]),
                        "rows": int(len(dist)), "mean_distinct": float(len(dist) / len(with_dist)),
                        "ceiling_exact": {str(k): float(v) for k, v in
                                          share.groupby(with_dist.set_index("push_id")["split"]).mean().items()},
                        "unanimous": float((share == 1.0).mean())}
    return {
        "path": str(path),
        "source": manifest["source"],
        "seed": manifest["seed"],
        "arithmetic": (manifest.get("build") or {}).get("arithmetic", "numpy"),  # benchmark.arith
        "checksum": manifest["checksum"],
        "dataset_id": manifest.get("dataset_id"),
        "events": events,
        "outcomes": outcomes,
        "content_digest": table_content_digest(table),  # of the table as read: comparable across library versions
        "content_digest_recorded": manifest.get("table_content_sha256"),  # None: built before it was recorded
        "verified": "all files hashed" if verify and full else "verified" if verify else "not verified (--no-verify)",
        "counts": manifest["counts"],
        "no_motion_share": float(np.mean(first == STOP)) if len(table) else float("nan"),
        "length_histogram": {int(L): int(np.sum(lengths == L)) for L in range(1, SEQUENCE_LENGTH + 1)},
        "label_histogram": {CLASS_NAMES[c]: int(np.sum(labels[:, :] == c)) for c in range(len(CLASS_NAMES))},
        "first_step_histogram": {CLASS_NAMES[c]: int(np.sum(first == c)) for c in range(len(CLASS_NAMES))},
        "pushes_by_category": {k: int(v) for k, v in table["category"].value_counts().items()},
        "distinct_patterns": len(patterns),
        "label_columns": LABEL_COLUMNS,
    }


def format_info(info: dict) -> str:
    import pandas as pd

    c = info["counts"]
    lines = [
        f"dataset   {info['path']}  ID {str(info.get('dataset_id'))[:12]}  (source {info['source']}, seed "
        f"{info['seed']}, {info.get('arithmetic', 'numpy')} arithmetic, file checksum {info['checksum'][:12]}, "
        f"{info['verified']})",
        f"content   {info['content_digest'][:12]} (the push table's content digest: the same labels give the same "
        f"digest under any pyarrow / pandas version; "
        + ("not recorded at build time)" if info.get("content_digest_recorded") is None else
           "as recorded at build time)" if info["content_digest_recorded"] == info["content_digest"] else
           f"MISMATCH: recorded {info['content_digest_recorded'][:12]})"),
        f"scenes    {c['scenes']}  by split {c.get('scenes_by_split', {})}",
        f"pushes    {c['pushes']}  by split {c.get('pushes_by_split', {})}",
        f"objects   {c.get('objects', 0)} in scenes, {c.get('pushable', 0)} pushable, "
        f"{c.get('unstable', 0)} unstable while settling (not pushed), {c.get('invisible', 0)} not visible, "
        f"{c.get('not_chosen', 0)} over the per-scene cap",
        f"no motion {info['no_motion_share']:.1%} of pushes;  distinct sequence patterns {info['distinct_patterns']}",
        "",
    ]
    if info.get("events"):
        lines += ["events (share of pushes; scene_decided: the label differs from the free-space label):",
                  (100 * pd.DataFrame(info["events"]).T).round(1).to_string(), ""]
    o = info.get("outcomes")
    if o:
        lines += [f"outcomes  {o['pushes']} pushes with {o['samples']} re-simulations each, {o['mean_distinct']:.2f} "
                  f"distinct sequences per push on average, {o['unanimous']:.1%} unanimous; ceiling_exact (mean "
                  "largest share) by split: " + ", ".join(f"{k} {100 * v:.1f}" for k, v in o["ceiling_exact"].items()),
                  ""]
    lines += [
        "sequence length (1 = no motion):",
        pd.Series(info["length_histogram"], name="pushes").to_frame().T.to_string(),
        "",
        "labels over all steps / at the first step:",
        pd.DataFrame({"all steps": info["label_histogram"], "first step": info["first_step_histogram"]}).T.to_string(),
        "",
        "pushes by category:",
        pd.Series(info["pushes_by_category"], name="pushes").to_string(),
    ]
    return "\n".join(lines)
