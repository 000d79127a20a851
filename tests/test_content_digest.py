"""The push table's content digest (benchmark.data.format.table_content_digest): what the labels say, not how
the file was written, so builds with another pyarrow / pandas report the same digest for the same labels."""

import json

import pandas as pd

from benchmark.data.format import load_pushes, table_content_digest


def test_the_digest_ignores_how_the_table_was_written(tiny_dataset, tmp_path):
    table = load_pushes(tiny_dataset)
    digest = table_content_digest(table)
    for i, kwargs in enumerate([dict(compression="zstd"), dict(compression=None, row_group_size=3),
                                dict(compression="gzip", index=True)]):
        path = tmp_path / f"t{i}.parquet"
        table.to_parquet(path, **kwargs)
        assert path.read_bytes() != (tiny_dataset / "pushes.parquet").read_bytes()
        assert table_content_digest(pd.read_parquet(path)) == digest
    # object columns instead of pandas' string dtype, extra columns and another column order: the same content
    as_objects = table.astype({c: object for c in ("push_id", "scene_id", "category", "split")})
    shuffled = as_objects[list(reversed(table.columns))].assign(extra=1)
    assert table_content_digest(shuffled) == digest


def test_the_digest_sees_one_changed_label_or_force(tiny_dataset):
    table = load_pushes(tiny_dataset)
    digest = table_content_digest(table)
    for column, value in (("label_0", (int(table["label_0"].iloc[0]) + 1) % 18), ("force_x", 1e-9),
                          ("category", "other")):
        changed = table.copy()
        changed.loc[0, column] = changed[column].iloc[0] + value if column == "force_x" else value
        assert table_content_digest(changed) != digest, column
    changed = table.copy()
    changed.at[0, "velocities"] = table["velocities"].iloc[0] * 1.0001
    assert table_content_digest(changed) != digest


def test_the_manifest_records_it_and_data_info_checks_it(tiny_dataset, capsys):
    from benchmark.cli import main

    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    assert manifest["table_content_sha256"] == table_content_digest(load_pushes(tiny_dataset))
    assert main(["data", "info", str(tiny_dataset)]) == 0
    out = capsys.readouterr().out
    assert f"content   {manifest['table_content_sha256'][:12]}" in out and "as recorded at build time" in out
