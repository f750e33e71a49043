#!/usr/bin/env python3
"""candle's critic step against numpy's, paired in one run.

Alternates, ROUNDS times, criterion's `critic_step` group of `cargo bench
--bench train` (the critics' step of modified MADDPG on the case study,
batch 128, one thread) with the same step in numpy (`critic_step_numpy.py`,
OpenBLAS on one thread), so that both meet the same machine: on a shared or
virtual machine the speed drifts by more than the difference being measured,
and figures taken minutes apart do not compare. Prints each round's two
medians and their ratio, then the median of the ratios.

Run from the repository's root: `python3 benches/critic_step_paired.py
[ROUNDS]` (default 5; builds the benchmark first if needed). Needs numpy.
"""

import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

# One BLAS thread, as candle's step is measured; set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import critic_step_numpy as ref  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
ESTIMATES = (
    ROOT
    / "target/criterion/critic_step/modified-maddpg-case-study-2-critics-batch-128/new/estimates.json"
)
BENCH = ["cargo", "bench", "--bench", "train", "--"]
FILTER = ["--warm-up-time", "1", "--measurement-time", "3", "critic_step"]


def candle_ms():
    run = subprocess.run(BENCH + FILTER, cwd=ROOT, capture_output=True, text=True)
    if run.returncode != 0:
        sys.exit(f"cargo bench failed ({run.returncode}):\n{run.stdout}{run.stderr}")
    with open(ESTIMATES) as f:
        return json.load(f)["median"]["point_estimate"] / 1e6


def numpy_ms(seconds=3.0):
    for _ in range(50):
        ref.critic_step()
    ts = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t = time.perf_counter()
        ref.critic_step()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3


def main():
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    # Build (and warm) the benchmark once, outside the rounds.
    subprocess.run(["cargo", "bench", "--bench", "train", "--no-run"], cwd=ROOT, check=True)
    ratios = []
    for r in range(rounds):
        c = candle_ms()
        n = numpy_ms()
        ratios.append(n / c)
        print(f"round {r + 1}: candle {c:.3f} ms, numpy {n:.3f} ms, numpy/candle {n / c:.2f}", flush=True)
    print(
        f"numpy {ref.np.__version__}, OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}: "
        f"candle is {statistics.median(ratios):.2f}x faster (median of {rounds} rounds; "
        f"range {min(ratios):.2f}-{max(ratios):.2f})"
    )


if __name__ == "__main__":
    main()
