"""Probe: what the force-tower warm-up (benchmark/train/force_warmup.py) gives the force tower alone.

Three copies of the quick profile's force tower (AlexNet, 512-wide fc6/fc7, seed 0) learn the first-step label
(18 classes) and the sequence length (0..6) of the default dataset's training pushes from their force images,
with linear heads, 400 AdamW steps at lr 3e-4 (the frozen copy's heads at 1e-3), batch 32:

* ``scratch``: the He-initialised tower, trained end to end;
* ``warmed``: the tower after ``force_warmup_steps`` = 600 warm-up steps, trained end to end;
* ``frozen``: the warmed tower frozen, only the heads trained (what its features hold linearly).

Printed for each: validation accuracy of the first step (all pushes and moving pushes) and of the length.

    .venv/bin/python experiments/test_probes/force_warmup_probe.py [WARMUP_STEPS]
"""

import copy
import sys
import time

import numpy as np
import pandas as pd
import torch
from torch import nn

from baselines.towers import ForceTower
from benchmark.inputs.batch import make_model_inputs, raw_batch
from benchmark.train.force_warmup import warm_up_force_tower

SIZE, SIGMA_MIN_PX = 64, 6.0  # the quick profile's input size and force_sigma_min_px


def encode(d: pd.DataFrame):
    n = len(d)
    src_hw = d[["image_height", "image_width"]].to_numpy(np.int64)
    raw = raw_batch(np.zeros((n, SIZE, SIZE, 3), np.uint8), d[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy(),
                    d[["impact_u", "impact_v"]].to_numpy(), d["azimuth_deg"].to_numpy(),
                    np.hypot(d["force_x"].to_numpy(), d["force_y"].to_numpy()), src_hw)
    f = make_model_inputs(raw, depth=False, force_sigma_min_px=SIGMA_MIN_PX)["force_image"]
    return f, torch.tensor(d.label_0.values.astype(np.int64)), torch.tensor(d.seq_len.values.astype(np.int64)).clamp(max=6)


def probe(name, tower, train, val, freeze: bool, steps: int = 400) -> None:
    (ftr, ytr, ltr), (fva, yva, lva) = train, val
    head, lhead = nn.Linear(tower.out_dim, 18), nn.Linear(tower.out_dim, 7)
    params = [*head.parameters(), *lhead.parameters()] + ([] if freeze else [*tower.parameters()])
    opt = torch.optim.AdamW(params, lr=1e-3 if freeze else 3e-4, weight_decay=1e-4)
    g, t0 = torch.Generator().manual_seed(0), time.time()
    for s in range(1, steps + 1):
        tower.train(not freeze)
        idx = torch.randint(len(ftr), (32,), generator=g)
        z = tower(ftr[idx])
        loss = nn.functional.cross_entropy(head(z), ytr[idx]) + nn.functional.cross_entropy(lhead(z), ltr[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if s % (steps // 4) == 0:
            tower.eval()
            with torch.no_grad():
                z = tower(fva)
                pred, moving = head(z).argmax(1), yva != 17
                print(f"{name:8s} step {s}: val first-step acc {(pred == yva).float().mean():.3f}, "
                      f"moving {(pred[moving] == yva[moving]).float().mean():.3f}, "
                      f"length acc {(lhead(z).argmax(1) == lva).float().mean():.3f}  ({time.time() - t0:.0f} s)",
                      flush=True)


def main() -> None:
    warmup = int(sys.argv[1]) if len(sys.argv) > 1 else 600
    torch.set_num_threads(1)
    t = pd.read_parquet("data/forscene-procedural/pushes.parquet")
    train, val = encode(t[t.split == "train"]), encode(t[t.split == "val"])
    torch.manual_seed(0)
    scratch = ForceTower("none", 512)
    warmed = copy.deepcopy(scratch)
    stats = warm_up_force_tower(warmed, np.unique(train_frames(t), axis=0), (SIZE, SIZE), SIGMA_MIN_PX, warmup, seed=0)
    print(f"warm-up {warmup} steps: {stats}", flush=True)
    frozen = copy.deepcopy(warmed)
    probe("scratch", scratch, train, val, freeze=False)
    probe("warmed", warmed, train, val, freeze=False)
    probe("frozen", frozen, train, val, freeze=True)


def train_frames(t: pd.DataFrame) -> np.ndarray:
    return t.loc[t.split == "train", ["image_height", "image_width"]].to_numpy(np.int64)


if __name__ == "__main__":
    main()
