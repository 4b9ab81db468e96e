#!/usr/bin/env python3
"""Decision trees on a wide matrix: alpaca vs scikit-learn, same matrix, one run.

`alpaca bench trees --write-npy DIR` builds the matrix (planted rule
`x3 < 0.4 and b17`, 5 % label noise), writes it as .npy files and fits our tree;
this script then loads the very same matrix and split, fits scikit-learn's
DecisionTreeClassifier with the same limits, and prints both side by side.

Usage: scripts/bench_trees.sh [--samples 4000] [--features 40000] [--binary-fraction 0.95]
       [--depths 3,none] [--min-leaf 1] [--threads 1] [--alpaca PATH]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from sklearn.tree import DecisionTreeClassifier


def load(d):
    cont = np.load(os.path.join(d, "cont.npy"))
    packed = np.load(os.path.join(d, "bin_packed.npy"))
    y = np.load(os.path.join(d, "y.npy"))
    train = np.load(os.path.join(d, "train.npy"))
    test = np.load(os.path.join(d, "test.npy"))
    n = y.shape[0]
    bits = np.unpackbits(packed, axis=1, bitorder="little")[:, :n]  # (B, n)
    x = np.empty((n, cont.shape[1] + bits.shape[0]), dtype=np.float32)
    x[:, : cont.shape[1]] = cont
    x[:, cont.shape[1]:] = bits.T
    return x, y, train, test


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--features", type=int, default=40000)
    ap.add_argument("--binary-fraction", type=float, default=0.95)
    ap.add_argument("--depths", default="3,none")
    ap.add_argument("--min-leaf", type=int, default=1)
    ap.add_argument("--threads", default="1,all", help="alpaca rayon threads to run, comma-separated")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--alpaca", default="target/release/alpaca")
    a = ap.parse_args()

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-trees-") as d:
        base = [a.alpaca, "bench", "trees", "--samples", str(a.samples), "--features", str(a.features),
                "--binary-fraction", str(a.binary_fraction), "--min-leaf", str(a.min_leaf),
                "--seed", str(a.seed)]
        first = True
        for depth in a.depths.split(","):
            dargs = [] if depth == "none" else ["--max-depth", depth]
            for th in a.threads.split(","):
                targs = [] if th == "all" else ["--threads", th]
                extra = ["--write-npy", d] if first else []
                first = False
                out = subprocess.run(base + dargs + targs + extra, check=True, capture_output=True, text=True)
                r = json.loads(out.stdout.strip().splitlines()[-1])
                rows.append(("alpaca", depth, r["threads"], r["fit_seconds"], r["held_out_accuracy"],
                             r["depth"], r["leaves"], r["root_split"]))
            x, y, train, test = load(d)
            names = [f"x{i}" for i in range(x.shape[1] - int(round(a.features * a.binary_fraction)))]
            names += [f"b{i}" for i in range(x.shape[1] - len(names))]
            clf = DecisionTreeClassifier(max_depth=None if depth == "none" else int(depth),
                                         min_samples_leaf=a.min_leaf, random_state=0)
            t0 = time.perf_counter()
            clf.fit(x[train], y[train])
            secs = time.perf_counter() - t0
            acc = float((clf.predict(x[test]) == y[test]).mean())
            root = names[clf.tree_.feature[0]] if clf.tree_.node_count > 1 else None
            rows.append(("scikit-learn", depth, 1, secs, acc, int(clf.get_depth()), int(clf.get_n_leaves()), root))
            del x

    print(f"matrix: {a.samples} samples x {a.features} features "
          f"({a.binary_fraction:.0%} binary), planted rule x3 < 0.4 and b17, 5% label noise, "
          f"min_samples_leaf={a.min_leaf}")
    print(f"{'impl':<13}{'max_depth':>10}{'threads':>8}{'fit_s':>10}{'accuracy':>10}{'depth':>7}{'leaves':>8}  root")
    for r in rows:
        print(f"{r[0]:<13}{r[1]:>10}{r[2]:>8}{r[3]:>10.3f}{r[4]:>10.4f}{r[5]:>7}{r[6]:>8}  {r[7]}")
    for depth in a.depths.split(","):
        sk = [r for r in rows if r[0] == "scikit-learn" and r[1] == depth][0]
        for r in rows:
            if r[0] == "alpaca" and r[1] == depth:
                print(f"speed-up max_depth={depth} threads={r[2]}: {sk[3] / r[3]:.1f}x "
                      f"(accuracy {r[4]:.4f} vs {sk[4]:.4f})")
    json.dump([dict(zip(["impl", "max_depth", "threads", "fit_seconds", "accuracy", "depth", "leaves", "root"], r))
               for r in rows], sys.stderr)
    sys.stderr.write("\n")


if __name__ == "__main__":
    main()
