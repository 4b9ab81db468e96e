#!/usr/bin/env python3
"""Times dtaidistance's C pairwise DTW matrix on the sequences `alpaca bench
strategies` writes (a JSON list of numeric series), single-threaded, and prints
one JSON line {bench, implementation, sequences, median_s, checksum}."""
import argparse
import json
import statistics
import time

import numpy as np
from dtaidistance import dtw

p = argparse.ArgumentParser()
p.add_argument("series")
p.add_argument("--reps", type=int, default=3)
p.add_argument("--penalty", type=float, default=0.0)
a = p.parse_args()
with open(a.series) as f:
    series = [np.asarray(s, dtype=np.double) for s in json.load(f)]
times = []
m = None
for _ in range(a.reps):
    t0 = time.perf_counter()
    m = dtw.distance_matrix_fast(series, penalty=a.penalty, parallel=False, compact=True)
    times.append(time.perf_counter() - t0)
print(json.dumps({
    "bench": "strategies.dtw",
    "implementation": "dtaidistance (C, distance_matrix_fast, parallel=False)",
    "sequences": len(series),
    "threads": 1,
    "median_s": statistics.median(times),
    "checksum": float(np.nansum(m)),
}))
