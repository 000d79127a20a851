"""Probe: the sequence learned from the force's exact numbers, decoded step by step like the paper's RNN.

A two-layer MLP (128 units) reads (cos azimuth, sin azimuth, log |J|) of each training push of the default
dataset and predicts the 6 steps' labels independently (per-step cross entropy, the paper's loss); decoding is
the paper's greedy one (per-step argmax, cut at the first stop). Printed: validation exact accuracy and the
first-step accuracy on moving pushes, every 1,000 of 3,000 AdamW steps (lr 3e-3, batch 64, seed 0).

    .venv/bin/python experiments/test_probes/force_mlp_probe.py [PUSHES.parquet]
"""

import sys

import numpy as np
import pandas as pd
import torch
from torch import nn

STOP = 17


def features(d: pd.DataFrame) -> torch.Tensor:
    a = np.radians(d.azimuth_deg.values)
    return torch.tensor(np.stack([np.cos(a), np.sin(a), np.log(np.hypot(d.force_x.values, d.force_y.values))], 1),
                        dtype=torch.float32)


def labels(d: pd.DataFrame) -> torch.Tensor:
    return torch.tensor(d[[f"label_{i}" for i in range(6)]].values.astype(np.int64))


def main() -> None:
    torch.set_num_threads(1)
    t = pd.read_parquet(sys.argv[1] if len(sys.argv) > 1 else "data/forscene-procedural/pushes.parquet")
    tr, va = t[t.split == "train"], t[t.split == "val"]
    xtr, ytr, xva, yva = features(tr), labels(tr), features(va), labels(va)
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 6 * 18))
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)
    for s in range(1, 3001):
        i = torch.randint(len(xtr), (64,))
        loss = nn.functional.cross_entropy(net(xtr[i]).view(-1, 18), ytr[i].reshape(-1))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if s % 1000 == 0:
            with torch.no_grad():
                p = net(xva).view(-1, 6, 18).argmax(-1)
                p[(p == STOP).int().cumsum(1) > 0] = STOP  # greedy: stop after the first stop
                moving = yva[:, 0] != STOP
                print(f"step {s}: val exact {(p == yva).all(1).float().mean():.3f}, first-step accuracy on moving "
                      f"pushes {(p[moving, 0] == yva[moving, 0]).float().mean():.3f}")


if __name__ == "__main__":
    main()
