"""The floors and the ceiling of a dataset, with the outcome-distribution metrics: one `forscene-bench run` per
rule, then a markdown table of their test metrics.

    .venv/bin/python experiments/dataset_floors.py --data data/forscene-procedural --runs-dir runs_floors

Runs ``chance``, ``most_frequent``, ``force_direction``, ``force_lookup`` and ``physics_oracle`` (its default
2 cm noise, and the perception limit of the outcome distributions, 1 cm / 1.5 deg / 2.5 %) with seed 0 on the
dataset, each a normal tracked run (MLflow store under ``--runs-dir``), and prints exact, expected_exact,
ceiling_exact, normalised_exact and exact on scene-decided / free pushes, read back from each run's
``metrics/test_metrics.json``. ``--skip-runs`` only reads the newest run of each row from ``--runs-dir``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROWS = [  # (label, model, --set overrides)
    ("chance", "chance", []),
    ("most_frequent", "most_frequent", []),
    ("force_direction", "force_direction", []),
    ("force_lookup", "force_lookup", []),
    ("physics_oracle (2 cm)", "physics_oracle", []),
    ("physics_oracle (1 cm: the perception limit)", "physics_oracle",
     ["model_kwargs.noise=0.01", "model_kwargs.noise_yaw_deg=1.5", "model_kwargs.noise_size=0.025",
      "model_kwargs.noise_curve=[0.01]"]),
]
COLUMNS = ["exact", "exact_moving", "expected_exact", "ceiling_exact", "normalised_exact", "scene_decided/exact",
           "free/exact", "scene_decided/n", "n"]


def newest_metrics(runs_dir: Path, model: str, sets: list[str]) -> dict:
    """The test metrics of the newest finished run folder of ``model`` whose config has the overrides."""
    import yaml

    best = None
    for path in runs_dir.glob("*/metrics/test_metrics.json"):
        config = yaml.safe_load((path.parents[1] / "config.yaml").read_text())
        if config.get("model") != model:
            continue
        kwargs = config.get("model_kwargs") or {}
        if any(f"model_kwargs.{k}={v}" not in sets for k, v in kwargs.items() if k != "workers") \
                or len([s for s in sets if s.startswith("model_kwargs.")]) != len([k for k in kwargs if k != "workers"]):
            continue
        if best is None or path.stat().st_mtime > best.stat().st_mtime:
            best = path
    if best is None:
        raise SystemExit(f"no finished run of {model} {sets} under {runs_dir}")
    return json.loads(best.read_text())["model"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--runs-dir", default="runs_floors")
    ap.add_argument("--skip-runs", action="store_true")
    args = ap.parse_args(argv)
    runs_dir = Path(args.runs_dir)
    exe = str(Path(sys.executable).with_name("forscene-bench"))
    if not args.skip_runs:
        for _, model, sets in ROWS:
            cmd = [exe, "run", "--model", model, "--data", args.data, "--runs-dir", str(runs_dir), "--seed", "0",
                   "--quiet", *[x for s in sets for x in ("--set", s)]]
            print("$", " ".join(cmd), file=sys.stderr, flush=True)
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    lines = ["| row | " + " | ".join(COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for label, model, sets in ROWS:
        m = newest_metrics(runs_dir, model, sets)
        cells = [f"{int(m[c])}" if c.endswith("n") and c.split("/")[-1] == "n" else f"{100 * m[c]:.2f}"
                 for c in COLUMNS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
