"""Probe: how well the quick profile's force tower alone reads the force image.

The force tower (AlexNet, 512-wide fc6/fc7, He init) and two linear heads learn the first-step label (18 classes)
and the sequence length (0..6) from the force image of each training push of the default dataset; printed:
validation accuracy of the first step (all pushes and moving pushes) and of the length, four times per run.

    .venv/bin/python experiments/test_probes/force_tower_probe.py SIGMA_OUT_PX plain|centred STEPS [LR]

``SIGMA_OUT_PX``: the blob's sigma in 64 px input pixels; ``centred``: the force image fed as (f - 0.5) / 0.25.
One CPU thread, seed 0, batch 32, AdamW (lr 3e-4 unless given), weight decay 1e-4.
"""

import sys
import time

import numpy as np
import pandas as pd
import torch
from torch import nn

from baselines.towers import ForceTower
from benchmark.inputs.force_image import force_images_torch, impulse_saturation

SIZE = 64


def encode(d: pd.DataFrame, sigma_out: float, mode: str):
    w, h = int(d.image_width.values[0]), int(d.image_height.values[0])
    sat = impulse_saturation(torch.tensor(np.hypot(d.force_x.values, d.force_y.values), dtype=torch.float32))
    f = force_images_torch(torch.tensor(d.impact_u.values), torch.tensor(d.impact_v.values),
                           torch.tensor(d.azimuth_deg.values), sat, (h, w), (SIZE, SIZE), sigma_px=sigma_out * w / SIZE)
    if mode == "centred":
        f = (f - 0.5) / 0.25
    first = torch.tensor(d.label_0.values.astype(np.int64))
    length = torch.tensor(d.seq_len.values.astype(np.int64)).clamp(max=6)
    return f, first, length


def main() -> None:
    sigma_out, mode, steps = float(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    lr = float(sys.argv[4]) if len(sys.argv) > 4 else 3e-4
    torch.set_num_threads(1)
    t = pd.read_parquet("data/forscene-procedural/pushes.parquet")
    ftr, ytr, ltr = encode(t[t.split == "train"], sigma_out, mode)
    fva, yva, lva = encode(t[t.split == "val"], sigma_out, mode)
    torch.manual_seed(0)
    tower = ForceTower("none", 512)
    head, lhead = nn.Linear(tower.out_dim, 18), nn.Linear(tower.out_dim, 7)
    opt = torch.optim.AdamW([*tower.parameters(), *head.parameters(), *lhead.parameters()], lr=lr, weight_decay=1e-4)
    g, t0 = torch.Generator().manual_seed(0), time.time()
    for s in range(1, steps + 1):
        tower.train()
        idx = torch.randint(len(ftr), (32,), generator=g)
        z = tower(ftr[idx])
        loss = nn.functional.cross_entropy(head(z), ytr[idx]) + nn.functional.cross_entropy(lhead(z), ltr[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if s % max(1, steps // 4) == 0:
            tower.eval()
            with torch.no_grad():
                z = tower(fva)
                pred, moving = head(z).argmax(1), yva != 17
                print(f"sigma {sigma_out} {mode} step {s}: val first-step acc {(pred == yva).float().mean():.3f}, "
                      f"moving {(pred[moving] == yva[moving]).float().mean():.3f}, "
                      f"length acc {(lhead(z).argmax(1) == lva).float().mean():.3f}  ({time.time() - t0:.0f} s)",
                      flush=True)


if __name__ == "__main__":
    main()
