#!/usr/bin/python3
"""Compares simulator reports of two runs side by side: a before/after of a
planner change over the same scenarios and seeds (issue 15, part 3).

  scripts/compare_runs.py BEFORE_DIR AFTER_DIR [--planner=framework]
  scripts/compare_runs.py DIR                  # one run, with its failures

Each directory holds the JSON reports blindspot-sim writes with --report
(NAME.PLANNER.json). Prints per scenario: successes, mean flight time over
successful trials (AFT, s), the trials that changed outcome, and the
failures with their detail. Standard library only."""
import glob
import json
import os
import sys


def load(directory, planner):
    out = {}
    for path in sorted(glob.glob(os.path.join(directory, f"*.{planner}.json"))):
        with open(path) as f:
            r = json.load(f)
        out[r["scenario"]] = {t["seed"]: t for t in r["trials"]}
    return out


def summary(trials):
    ok = [t for t in trials.values() if t["outcome"] == "SUCCESS"]
    aft = sum(t["flight_time_s"] for t in ok) / len(ok) if ok else None
    return len(ok), len(trials), aft


def fmt_aft(aft):
    return f"{aft:6.2f}" if aft is not None else "     -"


def main(argv):
    planner = "framework"
    args = []
    for a in argv:
        if a.startswith("--planner="):
            planner = a.split("=", 1)[1]
        else:
            args.append(a)
    if len(args) not in (1, 2):
        sys.exit(__doc__)
    runs = [load(d, planner) for d in args]
    names = sorted(set().union(*runs))
    totals = [[0, 0] for _ in runs]
    for name in names:
        cols = []
        for k, run in enumerate(runs):
            if name not in run:
                cols.append("    -        -")
                continue
            n_ok, n, aft = summary(run[name])
            totals[k][0] += n_ok
            totals[k][1] += n
            cols.append(f"{n_ok:2d}/{n:<2d} {fmt_aft(aft)}")
        print(f"{name:28s} " + "   ".join(cols))
        last = runs[-1].get(name, {})
        if len(runs) == 2 and name in runs[0]:
            for seed, t in sorted(last.items()):
                b = runs[0][name].get(seed)
                if b and b["outcome"] != t["outcome"]:
                    print(f"    seed {seed}: {b['outcome']} -> {t['outcome']}"
                          f" ({t['detail']})")
        else:
            for seed, t in sorted(last.items()):
                if t["outcome"] != "SUCCESS":
                    print(f"    seed {seed}: {t['outcome']} at "
                          f"{t['flight_time_s']:.2f} s ({t['detail']})")
    print("total " + "   ".join(f"{a}/{b}" for a, b in totals))


if __name__ == "__main__":
    main(sys.argv[1:])
