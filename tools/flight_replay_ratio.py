#!/usr/bin/python3
"""BM_FlightReplay's projective / ray-cast ratios, run after run (issue 16).

Runs `blindspot-bench --benchmark_filter=BM_FlightReplay` (both paths, one
process: the ratio of a run compares the two paths in the same conditions)
ROUNDS times for each binary given, alternating the binaries round by
round, and prints per binary the median over the runs of update_ms and
update_p99_ms for each path, the median ratio (ray cast / projective) and
every run's p99 ratio; then the same for update_frame_p99_ms (the
percentile over the frames of each frame's median time), where the build
has it. On a shared machine a single run's p99 ratio moves by 10% or
more; the median over alternated runs is the figure to compare.

Run by hand, pinned to one core (it is a benchmark, not a test):

  /usr/bin/python3 tools/flight_replay_ratio.py --rounds=8 \\
      build/bin/blindspot-bench [other/build/bin/blindspot-bench ...]

Bounded: each run lasts about 2 x --min_time_s plus the flights'
recording (a few seconds).
"""
import argparse
import math
import re
import statistics
import subprocess
import sys


def run_once(binary, min_time_s, core):
    cmd = [binary, "--benchmark_filter=BM_FlightReplay",
           f"--benchmark_min_time={min_time_s}"]
    if core is not None:
        cmd = ["taskset", "-c", str(core)] + cmd
    out = subprocess.run(cmd, capture_output=True, text=True, check=True,
                         timeout=600).stdout
    figures = {}
    for line in out.splitlines():
        m = re.match(r"(BM_FlightReplay\w*)\s", line)
        if not m:
            continue
        counters = dict(re.findall(r"(\w+)=([0-9.]+)", line))
        # update_frame_p99_ms: absent from builds before it existed and
        # from runs of fewer than 3 iterations.
        figures[m.group(1)] = (float(counters["update_ms"]),
                               float(counters["update_p99_ms"]),
                               float(counters.get("update_frame_p99_ms",
                                                  "nan")))
    if "BM_FlightReplay" not in figures or \
            "BM_FlightReplayRaycast" not in figures:
        sys.exit(f"{binary}: no BM_FlightReplay figures in its output")
    return figures["BM_FlightReplay"], figures["BM_FlightReplayRaycast"]


def ratio_and_runs(ratios):
    """The median of sorted per-run ratios, then every run's."""
    return (f"{statistics.median(ratios):.2f}x (runs: "
            + " ".join(f"{x:.2f}" for x in ratios) + ")")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("binaries", nargs="+", help="blindspot-bench binaries")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--min_time_s", type=float, default=1.0)
    parser.add_argument("--core", type=int, default=1,
                        help="taskset core (-1: not pinned)")
    args = parser.parse_args()
    if args.rounds < 1:
        sys.exit("--rounds must be >= 1")
    core = None if args.core < 0 else args.core
    runs = {b: [] for b in args.binaries}
    for r in range(args.rounds):
        for b in args.binaries:
            runs[b].append(run_once(b, args.min_time_s, core))
            print(f"round {r + 1}/{args.rounds}: {b} done", file=sys.stderr)
    for b in args.binaries:
        proj_mean = statistics.median(p[0] for p, _ in runs[b])
        proj_p99 = statistics.median(p[1] for p, _ in runs[b])
        ray_mean = statistics.median(q[0] for _, q in runs[b])
        ray_p99 = statistics.median(q[1] for _, q in runs[b])
        mean_ratios = sorted(q[0] / p[0] for p, q in runs[b])
        p99_ratios = sorted(q[1] / p[1] for p, q in runs[b])
        frame_ratios = sorted(q[2] / p[2] for p, q in runs[b])
        print(f"{b}: {args.rounds} runs, medians: projective update_ms "
              f"{proj_mean:.3f} update_p99_ms {proj_p99:.3f}; ray cast "
              f"{ray_mean:.3f} / {ray_p99:.3f}; ratio update_ms "
              f"{statistics.median(mean_ratios):.2f}x, update_p99_ms "
              + ratio_and_runs(p99_ratios))
        if not any(math.isnan(x) for x in frame_ratios):
            print(f"  update_frame_p99_ms: projective "
                  f"{statistics.median(p[2] for p, _ in runs[b]):.3f}, ray "
                  f"cast {statistics.median(q[2] for _, q in runs[b]):.3f}; "
                  "ratio " + ratio_and_runs(frame_ratios))


if __name__ == "__main__":
    main()
