#!/usr/bin/env python3
"""Paired comparisons between the policies of a finished `fmsched study`.

    python3 scripts/study-paired.py DIR [--ref modified-maddpg] [--metric satisfaction]

Reads DIR/runs/*.json (the study's result files, docs/study.md) and prints,
for every evaluated line (and demand variant), one Markdown table: each
policy's mean of the metric over the evaluation shifts (a trained
algorithm's figure for a shift is the mean over its training seeds, as in
tables/production.md), and the paired difference REF - policy, shift by
shift, with its 95% Student-t half-width over the shifts, and the relative
difference of the means. Every policy of a study meets the same shifts, so
the paired interval is much narrower than the two intervals side by side.

Standard library only; the study's own tables do not depend on it.
"""

import argparse
import glob
import json
import math
import os
import sys
from collections import defaultdict

# Two-sided 95% quantiles of Student's t for 1..9 degrees of freedom; from
# 10 on, the Cornish-Fisher expansion below is within 1e-3 of them.
T_SMALL = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262]


def t975(df):
    if df < 1:
        return float("nan")
    if df <= len(T_SMALL):
        return T_SMALL[df - 1]
    z = 1.959964
    return (
        z
        + (z**3 + z) / (4 * df)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3)
    )


def mean_ci(xs):
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, float("nan")
    var = sum((x - m) ** 2 for x in xs) / (n - 1)
    return m, t975(n - 1) * math.sqrt(var / n)


def label(run, ev):
    """A policy's name in the tables: the algorithm (with its start when
    not from scratch) or the rule."""
    if run["kind"] == "train":
        init = run.get("init") or "scratch"
        return ev["policy"] if init == "scratch" else f"{ev['policy']} ({init})"
    return ev["policy"]


def run_files(d):
    files = sorted(glob.glob(os.path.join(d, "runs", "*.json")))
    if not files:
        sys.exit(f"error: {d}: no runs/*.json (is it a study's --out directory?)")
    return files


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", help="a finished study's --out directory")
    ap.add_argument("--ref", default="modified-maddpg", help="the policy compared with the others")
    ap.add_argument("--metric", default="satisfaction", choices=["satisfaction", "attainment", "reward"])
    a = ap.parse_args()
    files = run_files(a.dir)
    per = defaultdict(lambda: defaultdict(dict))  # per[line][policy][seed] = metric per shift
    shifts = {}
    for f in files:
        with open(f) as fh:
            run = json.load(fh)
        for ev in run["evals"]:
            eps = sorted(ev["episodes"], key=lambda e: e["seed"])
            seeds = [e["seed"] for e in eps]
            line = ev["line"]
            if shifts.setdefault(line, seeds) != seeds:
                sys.exit(f"error: {f}: its shifts on {line} differ from the other runs'")
            per[line][label(run, ev)][run.get("seed")] = [e[a.metric] for e in eps]
    for line in sorted(per):
        pols = per[line]
        avg = {
            p: [sum(v) / len(v) for v in zip(*by_seed.values())]
            for p, by_seed in pols.items()
        }
        n = len(shifts[line])
        print(f"## {line}\n")
        print(f"{n} paired shifts; {a.metric}: mean ± 95% half-width over the shifts.\n")
        if a.ref not in avg:
            print(f"(no policy {a.ref} on this line)\n")
            ref = None
        else:
            ref = avg[a.ref]
        print(f"| policy | seeds | {a.metric} | {a.ref} - policy (paired) | relative |")
        print("|---|---|---|---|---|")
        order = sorted(avg, key=lambda p: -sum(avg[p]) / n)
        for p in order:
            m, h = mean_ci(avg[p])
            row = f"| {p} | {len(pols[p])} | {m:.4f} ± {h:.4f} |"
            if ref is None or p == a.ref:
                row += " - | - |"
            else:
                dm, dh = mean_ci([r - x for r, x in zip(ref, avg[p])])
                # The relative difference only where it reads plainly
                # (both means positive: not for the reward, a cost).
                if sum(ref) > 0 and sum(avg[p]) > 0:
                    rel = f"{(sum(ref) / sum(avg[p]) - 1) * 100:+.1f}%"
                else:
                    rel = "-"
                row += f" {dm:+.4f} ± {dh:.4f} | {rel} |"
            print(row)
        print()


if __name__ == "__main__":
    main()
