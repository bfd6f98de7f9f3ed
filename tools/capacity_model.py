#!/usr/bin/python3
"""Queueing model of the server's Step latency at N vehicles (issue 6).

A what-if tool for sizing, not a measurement: it answers "what would Step
p99 be with cheaper map updates, or more cores?" from the per-call costs
that blindspot-load measures, so that a figure can be judged before
anything is built. Measure with build/bin/blindspot-load; model with this.

The model, a discrete-event simulation of the server's scheduling rules
(server/worker_pool.h, docs/API.md):
  - N vehicles, each with frames (UpdateMap) at --map_hz and states (Step)
    at --step_hz, both from t = 0 of the vehicle's flight, so every other
    state falls due with a frame (15 / 10 Hz), frame first. Vehicle k is
    offset by k / N of a state period (blindspot-load's stagger).
  - Calls of one vehicle run one at a time, in arrival order. A vehicle
    with a Step queued waits for a worker at planning priority (priority
    inheritance), else at normal priority; planning first, then the oldest.
  - W workers, non-preemptive. They share --cores with
    --background_cores of other work (gRPC's threads and, on the same
    machine, the load generator), so a call runs W / (cores - background)
    times slower when that exceeds 1.
  - Service times are drawn from piecewise-linear quantile functions
    through the measured p50 / p90 / p99 / max of each call's compute
    (defaults: in-process CPU per call of the recorded partial_route_1
    flights at 160x120, blindspot-load's in_process_cpu_ms; or
    --from_report=FILE takes them from a blindspot-load report),
    plus --overhead_ms of server work per call; latency adds
    --transport_ms (the empty call's round trip).
  - Steps have a separate slow tail: --step_slow_fraction of them cost
    about --step_slow_ms (a fallback replan after every candidate's
    connector failed; BM_FlightReplay with BLINDSPOT_BENCH_SLOW_STEP_MS=1.5
    lists 2 of 327 Steps, 18.3 and 20.9 ms), the rest follow the quantiles.
  - --update_scale multiplies every UpdateMap service time.

Validation (2 vCPU EPYC, docs/BENCHMARKS.md "session 6", three seeds):
Step p99 at 10 vehicles measured 4.3-5.9 ms, model
(--background_cores=0.07) 4.7-5.1 ms; at 50 vehicles measured 8.6-18.4 ms
in runs without a backlog, model 8.8-13.6 ms. The model has no VM stalls
and no preemption of workers by the other threads (at 50 vehicles the
Steps due without a frame measured p99 9-14 ms, model 4-6 ms), so it is
optimistic near saturation: read its figures as lower bounds. Two
what-ifs checked against the server: 112x84 depth frames (UpdateMap
compute x0.81) measured Step p99 7.7 and 10.7 ms, model (--update_scale=0.81)
6-8 ms; and long planning calls that give their worker to queued Steps every
2 ms, which the model put at 7.1-7.4 ms, measured no better than without
(built, measured at 30 and 50 vehicles, not kept): the model overstates what
the rare 20 ms Steps cost the others, so it is no guide to scheduling
changes.

Run by hand:

  /usr/bin/python3 tools/capacity_model.py --vehicles=50
  /usr/bin/python3 tools/capacity_model.py --vehicles=50 --update_scale=0.5
  /usr/bin/python3 tools/capacity_model.py --vehicles=50 --workers=4 --cores=4

Bounded: --duration_s of simulated time per seed (60 s: about 30,000 Steps
at 50 vehicles, a few seconds of CPU).
"""
import argparse
import bisect
import heapq
import json
import random
import sys


def quantile_sampler(points):
    """points: [(q, value_ms)] with q ascending in [0, 1]."""
    qs = [q for q, _ in points]
    vs = [v for _, v in points]

    def sample(rng):
        u = rng.random()
        i = min(max(bisect.bisect_right(qs, u), 1), len(qs) - 1)
        q0, q1 = qs[i - 1], qs[i]
        f = (u - q0) / (q1 - q0) if q1 > q0 else 0.0
        return vs[i - 1] + f * (vs[i] - vs[i - 1])

    return sample


def percentile(sorted_ms, p):
    """Nearest rank, as blindspot-load reports."""
    if not sorted_ms:
        return 0.0
    k = max(1, -(-len(sorted_ms) * p // 100))
    return sorted_ms[int(min(k, len(sorted_ms))) - 1]


def step_points(args):
    """The Step quantiles, with the slow tail above 1 - step_slow_fraction."""
    points = [(0.0, args.step_min_ms), (0.5, args.step_p50_ms),
              (0.9, args.step_p90_ms)]
    fast_top = 1.0 - args.step_slow_fraction
    if fast_top > 0.99:
        points.append((0.99, args.step_p99_ms))
    points.append((fast_top, args.step_p99_ms))
    if args.step_slow_fraction > 0.0:
        points.append((fast_top + 1e-9, 0.9 * args.step_slow_ms))
        points.append((1.0, 1.1 * args.step_slow_ms))
    return points


def simulate(args, seed):
    rng = random.Random(seed)
    update = quantile_sampler([
        (0.0, args.update_min_ms), (0.5, args.update_p50_ms),
        (0.9, args.update_p90_ms), (0.99, args.update_p99_ms),
        (1.0, args.update_max_ms)])
    step = quantile_sampler(step_points(args))
    slow = max(1.0, args.workers / (args.cores - args.background_cores))
    # (t_s, order, vehicle, kind, with_frame); kind U(pdate), S(tep),
    # D(one).
    events = []
    for v in range(args.vehicles):
        phase = v / args.vehicles / args.step_hz
        k = 0
        while phase + k / args.map_hz < args.duration_s:
            events.append((phase + k / args.map_hz, 0, v, "U", False))
            k += 1
        j = 0
        while phase + j / args.step_hz < args.duration_s:
            frames = j / args.step_hz * args.map_hz
            with_frame = abs(frames - round(frames)) < 1e-9
            events.append((phase + j / args.step_hz, 1, v, "S", with_frame))
            j += 1
    heapq.heapify(events)
    queued = {v: [] for v in range(args.vehicles)}  # (arrival_s, kind, wf)
    busy = set()
    ready = []  # (priority, seq, vehicle); stale entries are skipped
    wanted = {}
    seq = 0
    free = args.workers
    with_ms, without_ms = [], []

    def offer(v):
        nonlocal seq
        if v in busy or not queued[v]:
            return
        planning = any(k == "S" for _, k, _ in queued[v])
        prio = 0 if planning else 1
        if wanted.get(v, 2) <= prio:
            return
        wanted[v] = prio
        seq += 1
        heapq.heappush(ready, (prio, seq, v))

    while events:
        now, _, v, kind, wf = heapq.heappop(events)
        if kind == "D":
            busy.discard(v)
            free += 1
        else:
            queued[v].append((now, kind, wf))
        offer(v)
        while free > 0 and ready:
            prio, _, w = heapq.heappop(ready)
            if wanted.get(w) != prio:
                continue
            del wanted[w]
            if w in busy or not queued[w]:
                continue
            arrival, k, call_wf = queued[w].pop(0)
            cost = update(rng) * args.update_scale if k == "U" else step(rng)
            busy.add(w)
            free -= 1
            done = now + (cost + args.overhead_ms) * slow / 1e3
            heapq.heappush(events, (done, 2, w, "D", False))
            if k == "S" and arrival >= args.warmup_s:
                ms = (done - arrival) * 1e3 + args.transport_ms
                (with_ms if call_wf else without_ms).append(ms)
            offer(w)
    return with_ms, without_ms


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--vehicles", type=int, default=50)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cores", type=float, default=2.0)
    p.add_argument("--background_cores", type=float, default=0.32,
                   help="gRPC threads (0.16) + the generator (0.16), "
                   "measured at 50 vehicles")
    p.add_argument("--map_hz", type=float, default=15.0)
    p.add_argument("--step_hz", type=float, default=10.0)
    p.add_argument("--update_scale", type=float, default=1.0)
    # In-process CPU per call, recorded partial_route_1 flights (ms).
    p.add_argument("--update_min_ms", type=float, default=0.6)
    p.add_argument("--update_p50_ms", type=float, default=1.19)
    p.add_argument("--update_p90_ms", type=float, default=1.86)
    p.add_argument("--update_p99_ms", type=float, default=3.43)
    p.add_argument("--update_max_ms", type=float, default=5.3)
    p.add_argument("--step_min_ms", type=float, default=0.005)
    p.add_argument("--step_p50_ms", type=float, default=0.018)
    p.add_argument("--step_p90_ms", type=float, default=0.377)
    p.add_argument("--step_p99_ms", type=float, default=1.48)
    p.add_argument("--step_max_ms", type=float, default=22.1)
    p.add_argument("--step_slow_fraction", type=float, default=0.006)
    p.add_argument("--step_slow_ms", type=float, default=20.0)
    p.add_argument("--overhead_ms", type=float, default=0.10,
                   help="server work per call besides its compute")
    p.add_argument("--transport_ms", type=float, default=0.25,
                   help="round trip of an empty call (Check p50)")
    p.add_argument("--from_report", default="",
                   help="a blindspot-load --report JSON: take the service "
                   "times from its in_process_cpu_ms")
    p.add_argument("--duration_s", type=float, default=60.0)
    p.add_argument("--warmup_s", type=float, default=5.0)
    p.add_argument("--seeds", type=int, default=2)
    args = p.parse_args()
    if args.vehicles < 1 or args.workers < 1 or args.seeds < 1:
        sys.exit("--vehicles, --workers and --seeds must be >= 1")
    if not 0.0 <= args.step_slow_fraction < 0.1:
        sys.exit("--step_slow_fraction must be in [0, 0.1)")
    if args.background_cores >= args.cores:
        sys.exit("--background_cores must be below --cores")
    if args.from_report:
        with open(args.from_report) as f:
            cpu = json.load(f)["in_process_cpu_ms"]
        for rpc, prefix in (("UpdateMap", "update"), ("Step", "step")):
            for q in ("p50", "p90", "p99", "max"):
                setattr(args, f"{prefix}_{q}_ms", cpu[rpc][f"{q}_ms"])
    print(f"model: {args.vehicles} vehicles, {args.workers} workers on "
          f"{args.cores:g} cores ({args.background_cores:g} busy elsewhere), "
          f"update x{args.update_scale:g}")
    print(f"{'seed':>4} {'Step p50':>9} {'p99':>8} {'with frame p99':>15} "
          f"{'without frame p99':>18}   (ms)")
    for seed in range(1, args.seeds + 1):
        with_ms, without_ms = simulate(args, seed)
        both = sorted(with_ms + without_ms)
        with_ms.sort()
        without_ms.sort()
        print(f"{seed:>4} {percentile(both, 50):9.2f} "
              f"{percentile(both, 99):8.2f} {percentile(with_ms, 99):15.2f} "
              f"{percentile(without_ms, 99):18.2f}")


if __name__ == "__main__":
    main()
