"""Time the evaluator on a test-set-sized batch (35,000 sequences, all metrics) against the 1 s target.

Also times a plain pure-Python loop computing the per-sequence metrics (exact, exact_moving, k-nearest,
edit distance, per length, per category) in the same run, and reports the speedup. The loop does *not*
compute the exact binomial interval, while the timed evaluator does: the speedup is conservative.

    .venv/bin/python speed/bench_evaluator.py [--n 35000] [--repeats 5] [--seed 0]

The last line printed is a one-line JSON summary.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

try:
    import benchmark  # noqa: F401  (installed with `pip install -e .`)
except ImportError:  # run from a plain checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark.scenes.categories import PUSHED_CATEGORIES
from benchmark.labels.directions import SEQUENCE_LENGTH, STOP
from benchmark.eval.metrics import EDIT_KS, KNEAR_KS, LENGTHS, evaluate, knear_rank_table

TARGET_S = 1.0  # seconds allowed for the whole test set, all metrics
TEST_SET_SIZE = 35_000  # about the paper's 34,777 test sequences


def random_labels(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truths ``(n, 6)`` of random length (0..6 moves, junk after the stop), predictions near them, categories."""
    truth = rng.integers(0, STOP, size=(n, SEQUENCE_LENGTH))
    moves = rng.integers(0, SEQUENCE_LENGTH + 1, size=n)  # moving steps per sequence
    first_stop = np.arange(SEQUENCE_LENGTH) == moves[:, None]  # (n, 6); no column when moves == 6
    truth[first_stop] = STOP
    pred = truth.copy()
    changed = rng.random((n, SEQUENCE_LENGTH)) < 0.2  # a fifth of the steps get a random label
    pred[changed] = rng.integers(0, STOP + 1, size=int(changed.sum()))
    categories = rng.choice(np.array(PUSHED_CATEGORIES), size=n)
    return truth, pred, categories


# -- the pure-Python loop baseline ------------------------------------------------------------------------


def _moves(row: list[int]) -> list[int]:
    out = []
    for label in row:
        if label == STOP:
            break
        out.append(label)
    return out


def _levenshtein(a: list[int], b: list[int]) -> int:
    prev = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        cur = [i]
        for j, y in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (x != y)))
        prev = cur
    return prev[-1]


def python_loop_metrics(truth: list[list[int]], pred: list[list[int]], categories: list[str]) -> dict:
    """The per-sequence metrics one row at a time (the neighbour ranks come as a list-of-lists lookup)."""
    rank = knear_rank_table().tolist()
    n = len(truth)
    exact_count = moving = moving_exact = 0
    knear = dict.fromkeys(KNEAR_KS, 0)
    edit = dict.fromkeys(EDIT_KS, 0)
    len_n, len_hit = dict.fromkeys(LENGTHS, 0), dict.fromkeys(LENGTHS, 0)
    cat_n: dict[str, int] = {}
    cat_hit: dict[str, int] = {}
    for t_row, p_row, cat in zip(truth, pred, categories):
        t, p = _moves(t_row), _moves(p_row)
        ok = t == p
        exact_count += ok
        if t:
            moving += 1
            moving_exact += ok
        if len(t) == len(p):
            worst = max((rank[a][b] for a, b in zip(t, p)), default=0)
            for k in KNEAR_KS:
                knear[k] += worst <= k
        d = _levenshtein(t, p)
        for k in EDIT_KS:
            edit[k] += d <= k
        length = min(len(t) + 1, SEQUENCE_LENGTH)
        len_n[length] += 1
        len_hit[length] += ok
        cat_n[cat] = cat_n.get(cat, 0) + 1
        cat_hit[cat] = cat_hit.get(cat, 0) + ok
    out = {"n": n, "n_moving": moving, "exact": exact_count / n,
           "exact_moving": moving_exact / moving if moving else math.nan}
    out.update({f"knear_{k}": v / n for k, v in knear.items()})
    out.update({f"edit_{k}": v / n for k, v in edit.items()})
    out.update({f"exact_len{L}": len_hit[L] / len_n[L] if len_n[L] else math.nan for L in LENGTHS})
    out.update({f"n_len{L}": len_n[L] for L in LENGTHS})
    out.update({f"exact_cat/{c}": cat_hit[c] / cat_n[c] for c in cat_n})
    out.update({f"n_cat/{c}": cat_n[c] for c in cat_n})
    return out


def _agree(fast: dict, slow: dict) -> bool:
    """The loop's numbers equal the evaluator's (NaN equal to NaN)."""
    return all(
        key in fast and (math.isclose(fast[key], value, abs_tol=1e-12) or (math.isnan(fast[key]) and math.isnan(value)))
        for key, value in slow.items()
    )


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=TEST_SET_SIZE, help="sequences to evaluate")
    parser.add_argument("--repeats", type=int, default=5, help="timed evaluator runs; the best is reported")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random labels")
    args = parser.parse_args(argv)

    truth, pred, categories = random_labels(np.random.default_rng(args.seed), args.n)
    evaluate(truth[:10], pred[:10], categories[:10])  # warm-up: the rank table is built once

    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        metrics = evaluate(truth, pred, categories)  # all metrics, the exact interval included
        times.append(time.perf_counter() - start)
    seconds = min(times)

    lists = truth.tolist(), pred.tolist(), categories.tolist()
    start = time.perf_counter()
    slow = python_loop_metrics(*lists)
    baseline_s = time.perf_counter() - start

    print(f"evaluator: {args.n} sequences, all metrics: {seconds:.4f} s (best of {args.repeats}); "
          f"{seconds / TARGET_S:.3f} of the {TARGET_S:.0f} s target")
    print(f"pure-Python loop (no interval): {baseline_s:.3f} s; speedup {baseline_s / seconds:.1f}x")
    print(f"exact {metrics['exact']:.4f} [{metrics['exact_ci_low']:.4f}, {metrics['exact_ci_high']:.4f}], "
          f"edit_1 {metrics['edit_1']:.4f}, knear_4 {metrics['knear_4']:.4f}")
    summary = {
        "benchmark": "evaluator",
        "n": args.n,
        "seconds": round(seconds, 5),
        "target_s": TARGET_S,
        "ratio_to_target": round(seconds / TARGET_S, 5),
        "within_target": seconds < TARGET_S,
        "python_loop_s": round(baseline_s, 4),
        "speedup_vs_python_loop": round(baseline_s / seconds, 2),
        "agree_with_python_loop": _agree(metrics, slow),
        "n_metrics": len(metrics),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
