"""Can another rounding of the impulse's products reproduce another CPU's labels? Re-simulate the test pushes whose
label differs between a local build and a results record, with the products written out in each order.

    python experiments/kernel_orders.py --data data/forscene-procedural \
        --against leaderboards/results/3bf7692f6666/force_lookup/seed0.parquet

``Simulator.velocities_after_impulse`` computes ``M = (R diag(1/I)) R^T`` and ``w = M (r x J)``, and the build
checks lengths ``|v|``; each is a sum of three products, which a BLAS kernel may take in another order or fuse
(FMA). For every combination of orders (``ORDERS``, for M, w and the lengths) the script pushes each differing
push again (``libm``'s ``fma`` for the fused ones) and counts how many labels match the record (R) and how many the
local build (H). The combination this CPU's kernel uses repeats H on all; a combination that gives R on all would
be the other CPU's. docs/dataset.md, "The CPU", has the result of 2026-12-22.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import itertools
import math
import sys

import numpy as np
import pandas as pd

import benchmark.sim.physics as physics
from benchmark.cli.data import _stored_push
from benchmark.data.build import build_config_of, trajectory_label
from benchmark.data.format import LABEL_COLUMNS

_libm = ctypes.CDLL(ctypes.util.find_library("m"))
_libm.fma.restype, _libm.fma.argtypes = ctypes.c_double, [ctypes.c_double] * 3
fma = _libm.fma


def dot3(order: str, a, b) -> float:
    """a . b for three terms, in ``order``."""
    a, b = [float(x) for x in a], [float(x) for x in b]
    p = [x * y for x, y in zip(a, b)]
    return {
        "plain 0+1+2": lambda: (p[0] + p[1]) + p[2],
        "plain 0+2+1": lambda: (p[0] + p[2]) + p[1],
        "fma chain 0,1,2": lambda: fma(a[2], b[2], fma(a[1], b[1], p[0])),
        "fma 1 into 0, then 2": lambda: fma(a[2], b[2], fma(a[0], b[0], p[1])),
        "fma chain 2,1,0": lambda: fma(a[0], b[0], fma(a[1], b[1], p[2])),
        "plain 0+1, fma 2": lambda: fma(a[2], b[2], p[0] + p[1]),
    }[order]()


ORDERS = ("plain 0+1+2", "plain 0+2+1", "fma chain 0,1,2", "fma 1 into 0, then 2", "fma chain 2,1,0",
          "plain 0+1, fma 2")
CHOICE = {}


def velocities(self, body, point, impulse):
    """``Simulator.velocities_after_impulse`` with the orders of ``CHOICE``."""
    p = self.p
    mass, inertia_local = self._dynamics[body]
    pos, orn = self._call(p.getBasePositionAndOrientation, body)
    lin, ang = self._call(p.getBaseVelocity, body)
    R = np.array(self._call(p.getMatrixFromQuaternion, orn)).reshape(3, 3)
    RD = R * (1.0 / np.asarray(inertia_local, float))  # R diag(1/I): one product per entry, exact in any order
    M = np.array([[dot3(CHOICE["M"], RD[i], R[j]) for j in range(3)] for i in range(3)])
    t = np.cross(point - np.array(pos), impulse)
    w = np.array([dot3(CHOICE["w"], M[i], t) for i in range(3)])
    return (np.array(lin) + impulse / mass).tolist(), (np.array(ang) + w).tolist()


def norm(v, *args, **kwargs):
    v = np.asarray(v)
    if args or kwargs or v.shape != (3,):
        return _norm(v, *args, **kwargs)
    return math.sqrt(dot3(CHOICE["length"], v, v))


_norm = np.linalg.norm


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the local build")
    ap.add_argument("--against", required=True, help="a results record's predictions parquet (its label columns)")
    args = ap.parse_args()
    ref = pd.read_parquet(args.against).set_index("push_id")[list(LABEL_COLUMNS)]
    here = pd.read_parquet(f"{args.data}/pushes.parquet").set_index("push_id")[list(LABEL_COLUMNS)]
    shared = ref.index.intersection(here.index)
    differ = [pid for pid in shared if (ref.loc[pid].values != here.loc[pid].values).any()]
    print(f"{len(differ)} of {len(shared)} shared test pushes have another label")
    pushes = []
    for pid in differ:
        manifest, row, scene = _stored_push(args.data, pid)
        pushes.append((pid, row, scene, build_config_of(manifest, "manifest.json")))
    physics.Simulator.velocities_after_impulse = velocities
    np.linalg.norm = norm
    best = 0
    for m, w, length in itertools.product(ORDERS, repeat=3):
        CHOICE.update(M=m, w=w, length=length)
        marks = []
        for pid, row, scene, config in pushes:
            with physics.Simulator(scene, config.physics) as sim:
                traj = sim.push(int(row["object_id"]), row[["impact_x", "impact_y", "impact_z"]].tolist(),
                                row[["force_x", "force_y", "force_z"]].to_numpy(float), events=True)
            label = trajectory_label(traj, config).tolist()
            marks.append("R" if label == ref.loc[pid].tolist() else "H" if label == here.loc[pid].tolist() else "x")
        best = max(best, marks.count("R"))
        print(f"M: {m:22} w: {w:22} lengths: {length:22} R {marks.count('R'):2} H {marks.count('H'):2} "
              f"{''.join(marks)}", flush=True)
    print(f"most reference labels reproduced by one combination: {best} of {len(pushes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
