#!/usr/bin/python3
"""Builds docs/RESULTS.md from the JSON reports of scripts/run_experiments.sh
(NAME.PLANNER.json per scenario and planner, under one directory per
initial planner: guided/ and ego/). Standard library only."""
import glob
import json
import os
import sys

# (planner, initial planner) in the order of the tables, with their labels.
RUNS = [
    ("framework", "guided", "framework"),
    ("optimistic", "guided", "optimistic"),
    ("conservative", "guided", "conservative"),
    ("framework", "ego", "framework on EGO"),
    ("optimistic", "ego", "EGO-Planner"),
]


def load(directory):
    """The main run: NAME.PLANNER.json under guided/ and ego/."""
    reports, loops, maps = {}, set(), set()
    for sub in ("guided", "ego"):
        for path in sorted(glob.glob(os.path.join(directory, sub, "*.*.json"))):
            with open(path) as f:
                r = json.load(f)
            key = (r["planner"], r.get("initial_planner") or "guided")
            reports.setdefault(r["scenario"], {})[key] = (r, path)
            loop = r.get("loop") or {}
            loops.add((loop.get("loop", "?"), loop.get("plan_latency", "?"),
                       loop.get("sensor_latency_s", 0.0),
                       loop.get("plan_latency_s", 0.0)))
            if r.get("depth_integration"):
                maps.add(r["depth_integration"])
    return reports, loops, maps


def load_flat(directory):
    """Every report in one directory, as a list."""
    out = []
    for path in sorted(glob.glob(os.path.join(directory, "*.json"))):
        with open(path) as f:
            out.append(json.load(f))
    return out


def ratio(aft, a, b):
    x, y = aft.get(a), aft.get(b)
    return f"{x / y:.2f}" if x and y else "-"



def successes(r):
    s = r["summary"]
    return s["successes"], s["trials"]


def aft_of(r):
    s = r["summary"]
    return s["aft_s"] if s["successes"] else None


def fmt(x, digits=2):
    return "-" if x is None else f"{x:.{digits}f}"


def targets(reports, initial="guided"):
    """The issue's targets, checked on the main run."""
    title = {"guided": "the guided initial planner (the default)",
             "ego": "the ego initial planner (`optimistic` is then "
                    "EGO-Planner as released)"}[initial]
    print(f"## Targets (issue 15) on {title}\n")
    print("Framework and optimistic on that initial planner. "
          "`yes`/`no` per target: the framework 10/10; at least as many "
          "successes as `optimistic`; flight time no slower than "
          "`optimistic` on partial routes (ratio <= 1.00) and at most 0.6x "
          "on full occlusion.\n")
    print("| scenario | framework | optimistic | 10/10 | >= optimistic | "
          "AFT ratio | AFT target |")
    print("|---|---|---|---|---|---|---|")
    met = [0, 0, 0]
    rows = 0
    for scenario, by_run in sorted(reports.items()):
        fw = by_run.get(("framework", initial))
        op = by_run.get(("optimistic", initial))
        if not fw or not op:
            continue
        rows += 1
        (fs, ft), (os_, ot) = successes(fw[0]), successes(op[0])
        a, b = aft_of(fw[0]), aft_of(op[0])
        r = a / b if a and b else None
        bound = 0.6 if scenario.startswith("full") else 1.0
        ok = [fs == ft, fs >= os_, r is not None and r <= bound]
        met = [m + k for m, k in zip(met, ok)]
        yn = ["yes" if k else "no" for k in ok]
        print(f"| {scenario} | {fs}/{ft} | {os_}/{ot} | {yn[0]} | {yn[1]} "
              f"| {fmt(r)} | {yn[2]} (<= {bound}) |")
    print(f"\nMet on {met[0]}, {met[1]} and {met[2]} of {rows} scenarios.\n")


def pair_table(title, text, reports_list):
    """framework vs optimistic per scenario from a flat list of reports."""
    by = {}
    for r in reports_list:
        by.setdefault(r["scenario"], {})[r["planner"]] = r
    if not by:
        return
    print(f"## {title}\n")
    print(text + "\n")
    print("| scenario | framework | optimistic | framework AFT | optimistic "
          "AFT | ratio | framework ART (ms) | optimistic ART (ms) |")
    print("|---|---|---|---|---|---|---|---|")
    tot = [0, 0, 0]
    for scenario in sorted(by):
        fw, op = by[scenario].get("framework"), by[scenario].get("optimistic")
        if not fw or not op:
            continue
        (fs, ft), (os_, ot) = successes(fw), successes(op)
        tot = [tot[0] + fs, tot[1] + os_, tot[2] + ft]
        a, b = aft_of(fw), aft_of(op)
        print(f"| {scenario} | {fs}/{ft} | {os_}/{ot} | {fmt(a)} | {fmt(b)} "
              f"| {fmt(a / b if a and b else None)} "
              f"| {fw['summary']['art_ms']:.2f} | {op['summary']['art_ms']:.2f} |")
    print(f"\nTotal: framework {tot[0]}/{tot[2]}, optimistic {tot[1]}/{tot[2]}.\n")


# The paper's Tables 2-4 (scenario A) and 5 (scenario B): value ->
# (successes, trajectory length m, flight time s); None where it has none.
PAPER_WEIGHTS = {
    "w_t": [("0", 0, None, None), ("0.1", 5, 19.73, 8.73),
            ("0.5", 10, 20.75, 9.03), ("1.0", 10, 20.63, 8.93),
            ("2.0", 10, 21.35, 9.23), ("10", 8, 25.49, 13.26),
            ("100", 7, 30.43, 20.87)],
    "w_e": [("0", 7, 31.89, 20.83), ("0.1", 10, 24.56, 13.82),
            ("0.3", 10, 21.92, 9.13), ("0.5", 10, 20.63, 8.93),
            ("1.0", 10, 20.47, 8.83), ("10", 5, 20.81, 9.35),
            ("100", 0, None, None)],
    "w_s": [("0", 10, 21.08, 9.23), ("0.1", 10, 20.53, 9.06),
            ("0.5", 10, 20.63, 8.93), ("1.0", 10, 20.74, 9.15),
            ("10", 10, 21.47, 9.34), ("30", 7, 25.68, 12.65),
            ("100", 1, None, None)],
}
WEIGHT_FIXED = {"w_t": "w_e = 0.5, w_s = 0.5", "w_e": "w_t = 1.0, w_s = 0.5",
                "w_s": "w_t = 1.0, w_e = 0.5"}
PAPER_SPEEDS = {3: (10, 24.97, 28.63, 14.39, 16.74),
                4: (10, 25.84, 29.06, 11.26, 14.51),
                5: (8, 27.04, 31.72, 9.54, 13.19)}


def known_table(directory, reports):
    """optimistic (guided) with --known_world beside the main run."""
    # Only reports that say they flew with the world known.
    known = {r["scenario"]: r
             for r in load_flat(os.path.join(directory, "known"))
             if (r.get("loop") or {}).get("known_world")}
    if not known:
        return
    trials = sorted({r["summary"]["trials"] for r in known.values()})
    print("## With the world known: what foresight of the hidden space "
          "could give\n")
    print("`optimistic` (guided) with `--known_world`: the map holds the "
          "world's truth before the flight (docs/SCENARIOS.md), so nothing "
          "is hidden and no occlusion is ever classified. An occlusion layer "
          "can gain flight time only by foreseeing what the walls hide, so "
          "this flight is what full foresight gives the guided initial "
          "planner. It is not a strict lower bound: where the hidden world "
          "lets the planner take a way that the whole known world does not "
          "suggest, the flight with the world hidden is the faster. "
          "`share of the gain` is (optimistic - framework) / (optimistic - "
          "known) when the known world flies faster: 1 would be full "
          "foresight, 0 no gain, negative a loss. "
          f"{'/'.join(str(t) for t in trials)} trials per scenario, from the "
          "scenario's seed, as the main run.\n")
    print("| scenario | known world | known AFT | optimistic AFT | framework "
          "AFT | known / optimistic | framework / optimistic | share of the "
          "gain |")
    print("|---|---|---|---|---|---|---|---|")
    for scenario in sorted(known):
        r = known[scenario]
        by_run = reports.get(scenario, {})
        fw = by_run.get(("framework", "guided"))
        op = by_run.get(("optimistic", "guided"))
        ks, kt = successes(r)
        k = aft_of(r)
        f = aft_of(fw[0]) if fw else None
        o = aft_of(op[0]) if op else None
        share = (o - f) / (o - k) if k and f and o and o > k else None
        print(f"| {scenario} | {ks}/{kt} | {fmt(k)} | {fmt(o)} | {fmt(f)} "
              f"| {fmt(k / o if k and o else None)} "
              f"| {fmt(f / o if f and o else None)} | {fmt(share)} |")
    failures = {}
    for scenario, r in sorted(known.items()):
        for t in r["trials"]:
            if t["outcome"] != "SUCCESS":
                key = (scenario, t["outcome"], t.get("detail", ""))
                failures[key] = failures.get(key, 0) + 1
    if failures:
        print("\nTrials that failed with the world known:\n")
        for (scenario, outcome, detail), n in sorted(failures.items()):
            print(f"- {scenario}: {n} {outcome} ({detail})")
    print()


def weight_tables(directory):
    d = os.path.join(directory, "weights")
    if not os.path.isdir(d):
        return
    print("## Score-weight sensitivity on full_a (the paper's Tables 2-4)\n")
    print("The framework (guided initial planner) on full_a, one FULL-rule "
          "weight of eq. 14 varied at a time (`--full_weights`), 10 trials "
          "each; each cell ours / the paper's. Lengths and times over "
          "successful trials.\n")
    for n, (w, rows) in enumerate(PAPER_WEIGHTS.items()):
        print(f"Table {n + 2}: {w} ({WEIGHT_FIXED[w]})\n")
        print("| " + w + " | successes | trajectory length (m) | "
              "flight time (s) |")
        print("|---|---|---|---|")
        for value, ps, pl, pt in rows:
            path = os.path.join(d, f"{w}_{value}.json")
            if not os.path.exists(path):
                continue
            with open(path) as f:
                r = json.load(f)
            s = r["summary"]
            ok = s["successes"]
            print(f"| {value} | {ok} / {ps} | "
                  f"{fmt(s['atl_m'] if ok else None)} / {fmt(pl)} | "
                  f"{fmt(s['aft_s'] if ok else None)} / {fmt(pt)} |")
        print()


def speed_reports(directory, reports):
    """(scenario, planner label, speed) -> report, from the sweep and the
    main run (a scenario's own speed)."""
    out = {}
    label = {("framework", "guided"): "framework",
             ("optimistic", "guided"): "optimistic",
             ("conservative", "guided"): "conservative",
             ("framework", "ego"): "framework on EGO",
             ("optimistic", "ego"): "EGO-Planner"}
    for r in load_flat(os.path.join(directory, "speeds")):
        key = (r["planner"], r.get("initial_planner") or "guided")
        out[(r["scenario"], label[key], round(r["max_speed_mps"], 3))] = r
    sweep_has_ego = any(k[1] in ("framework on EGO", "EGO-Planner")
                        for k in out)
    for scenario, by_run in reports.items():
        for key, (r, _) in by_run.items():
            if key[1] == "ego" and not sweep_has_ego:
                continue
            v = r.get("max_speed_mps")
            if v:
                out[(scenario, label[key], round(v, 3))] = r
    return out


def speed_table5(sweep):
    rows = [(v, sweep.get(("full_b", "framework", float(v)))) for v in (3, 4, 5)]
    if not any(r for _, r in rows):
        return
    print("## Speed on full_b (the paper's Table 5)\n")
    print("The framework (guided) on full_b at 3, 4 and 5 m/s "
          "(`--max_speed`), 10 trials each; each cell ours / the paper's; "
          "lengths and times over successful trials.\n")
    print("| max speed | successes | average length (m) | max length (m) | "
          "average flight time (s) | max flight time (s) |")
    print("|---|---|---|---|---|---|")
    for v, r in rows:
        if not r:
            continue
        ok = [t for t in r["trials"] if t["outcome"] == "SUCCESS"]
        mx_l = max((t["trajectory_length_m"] for t in ok), default=None)
        mx_t = max((t["flight_time_s"] for t in ok), default=None)
        s = r["summary"]
        p = PAPER_SPEEDS[v]
        print(f"| {v} m/s | {s['successes']} / {p[0]} | "
              f"{fmt(s['atl_m'] if ok else None)} / {p[1]} | {fmt(mx_l)} / "
              f"{p[2]} | {fmt(s['aft_s'] if ok else None)} / {p[3]} | "
              f"{fmt(mx_t)} / {p[4]} |")
    print()


SWEEP_COLORS = {"framework": "#d62728", "optimistic": "#1f77b4",
                "conservative": "#7f7f7f", "framework on EGO": "#ff7f0e",
                "EGO-Planner": "#2ca02c"}


def sweep_svg(sweep, path):
    scenarios = sorted({k[0] for k in sweep})
    labels = [l for l in SWEEP_COLORS if any(k[1] == l for k in sweep)]
    speeds = [2.0, 3.0, 4.0, 5.0, 6.0]
    cols, pw, ph, m = 4, 220, 150, 40
    rows = (len(scenarios) + cols - 1) // cols
    width, height = cols * (pw + m) + m, rows * (ph + m + 20) + 60
    o = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" '
         f'height="{height}" font-family="sans-serif" font-size="11">',
         f'<rect width="{width}" height="{height}" fill="white"/>',
         f'<text x="{m}" y="20" font-size="14">Success rate against the '
         'speed limit (10 trials per point; REALISTIC loop)</text>']
    for n, label in enumerate(labels):
        x = m + n * 150
        o.append(f'<line x1="{x}" y1="36" x2="{x + 20}" y2="36" '
                 f'stroke="{SWEEP_COLORS[label]}" stroke-width="2"/>'
                 f'<text x="{x + 25}" y="40">{label}</text>')
    for i, scenario in enumerate(scenarios):
        x0 = m + (i % cols) * (pw + m)
        y0 = 60 + (i // cols) * (ph + m + 20)
        o.append(f'<text x="{x0}" y="{y0 - 4}">{scenario}</text>')
        o.append(f'<rect x="{x0}" y="{y0}" width="{pw}" height="{ph}" '
                 'fill="none" stroke="#999"/>')
        for v in speeds:
            x = x0 + (v - 2.0) / 4.0 * pw
            o.append(f'<text x="{x - 3}" y="{y0 + ph + 12}">{v:.0f}</text>')
        for frac in (0.0, 0.5, 1.0):
            y = y0 + ph - frac * ph
            o.append(f'<text x="{x0 - 22}" y="{y + 4}">{frac:.1f}</text>')
        for label in labels:
            pts = []
            for v in speeds:
                r = sweep.get((scenario, label, v))
                if r:
                    ok, n_ = successes(r)
                    pts.append((x0 + (v - 2.0) / 4.0 * pw,
                                y0 + ph - (ok / n_ if n_ else 0) * ph))
            if pts:
                o.append('<polyline fill="none" stroke-width="2" stroke="' +
                         SWEEP_COLORS[label] + '" points="' +
                         " ".join(f"{x:.1f},{y:.1f}" for x, y in pts) + '"/>')
                for x, y in pts:
                    o.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2.5" '
                             f'fill="{SWEEP_COLORS[label]}"/>')
    o.append("</svg>")
    with open(path, "w") as f:
        f.write("\n".join(o) + "\n")


def sweep_table(sweep, svg_dir):
    if not any(k for k in sweep):
        return
    labels = [l for l in SWEEP_COLORS if any(k[1] == l for k in sweep)]
    speeds = [2.0, 3.0, 4.0, 5.0, 6.0]
    os.makedirs(svg_dir, exist_ok=True)
    svg = os.path.join(svg_dir, "success_vs_speed.svg")
    sweep_svg(sweep, svg)
    print("## Speed sweep, 2-6 m/s (beyond the paper)\n")
    print("Every planner on every scenario with `--max_speed` 2, 3, 4, 5 "
          "and 6 m/s, 10 trials each (the scenario's own speed is the main "
          "run): successes at each speed, then summed over the sweep. "
          "Plot: [results/sweep/success_vs_speed.svg]"
          "(results/sweep/success_vs_speed.svg).\n")
    print("| scenario | planner | " + " | ".join(f"{v:.0f} m/s" for v in speeds)
          + " | sum |")
    print("|---|---|" + "---|" * (len(speeds) + 1))
    more = 0
    n_scen = 0
    for scenario in sorted({k[0] for k in sweep}):
        sums = {}
        for label in labels:
            cells, total = [], 0
            for v in speeds:
                r = sweep.get((scenario, label, v))
                if r:
                    ok, n_ = successes(r)
                    total += ok
                    cells.append(f"{ok}/{n_}")
                else:
                    cells.append("-")
            sums[label] = total
            print(f"| {scenario} | {label} | " + " | ".join(cells) +
                  f" | {total} |")
        n_scen += 1
        more += sums.get("framework", 0) > sums.get("optimistic", 0)
    print(f"\nThe framework succeeds strictly more often than `optimistic` "
          f"summed over the sweep on {more} of {n_scen} scenarios.\n")

def main(directory, svg_dir):
    reports, loops, maps = load(directory)
    print("# Results\n")
    print("Generated by `scripts/run_experiments.sh` (do not edit by hand). "
          "Columns as the paper's Tables 1 and 6: successes, average and "
          "standard deviation of trajectory length (ATL, STL, m) and flight "
          "time (AFT, SFT, s) over successful trials, and of the measured "
          "replanning compute time (ART, SRT, ms) over all replans.\n")
    commits = {}
    try:
        with open(os.path.join(directory, "commits.txt")) as f:
            for line in f:
                part, _, commit = line.strip().partition(" ")
                if part:
                    commits[part] = commit
    except FileNotFoundError:
        pass
    if commits:
        flown = ", ".join(f"{part} on `{commit}`"
                          for part, commit in sorted(commits.items()))
        print(f"Flown by the code of commit: {flown} "
              "(`build/results/commits.txt`).\n")
    for loop, latency, sensor_s, plan_s in sorted(loops):
        print(f"Flight loop: **{loop}** (docs/SCENARIOS.md, \"The flight "
              f"loop\"), sensing delay {sensor_s * 1e3:.0f} ms, planning "
              f"delay {plan_s * 1e3:.0f} ms ({latency}), the vehicle's "
              "dynamics and depth noise of the scenario defaults.\n")
    print(f"Map: depth images fused {' and '.join(sorted(maps))} "
          "(`map.depth_integration`, docs/ALGORITHM-NOTES.md).\n")
    print("Planners: `framework`, `optimistic` and `conservative` on the "
          "guided initial planner (the default); `framework on EGO` is the "
          "framework with the `ego` initial planner (EGO-Planner as "
          "released, docs/EGO-PLANNER.md), as in the paper, and "
          "`EGO-Planner` that planner alone (`--planner=optimistic "
          "--initial_planner=ego`): the paper's baseline.\n")
    print("| scenario | " + " | ".join(label for _, _, label in RUNS) +
          " | framework / optimistic AFT | framework on EGO / EGO-Planner AFT |")
    print("|---" * (len(RUNS) + 3) + "|")
    for scenario, by_run in sorted(reports.items()):
        cells, aft = [], {}
        for planner, initial, label in RUNS:
            if (planner, initial) in by_run:
                s = by_run[(planner, initial)][0]["summary"]
                cells.append(f"{s['successes']}/{s['trials']}")
                aft[label] = s["aft_s"] if s["successes"] else None
            else:
                cells.append("-")
        print(f"| {scenario} | " + " | ".join(cells) +
              f" | {ratio(aft, 'framework', 'optimistic')}"
              f" | {ratio(aft, 'framework on EGO', 'EGO-Planner')} |")
    print("\n`-` in a planner column: no report for it in this run; in a ratio "
          "column: a planner of the pair had no successful trial.\n")
    targets(reports, "guided")
    targets(reports, "ego")
    known_table(directory, reports)
    pair_table("Held-out seeds 101-110",
               "Framework and optimistic (guided) on seeds 101-110, which no "
               "decision of issue 15 part 3 looked at (`--seed=101`).",
               load_flat(os.path.join(directory, "heldout")))
    pair_table("Measured planning latency",
               "Framework and optimistic (guided) with "
               "`--plan_latency=measured`: each plan takes effect after its "
               "cycle's measured compute time (at least 10 ms); not "
               "repeatable bit for bit.",
               load_flat(os.path.join(directory, "measured")))
    weight_tables(directory)
    sweep = speed_reports(directory, reports)
    speed_table5(sweep)
    sweep_table(sweep, svg_dir)
    for scenario, by_run in sorted(reports.items()):
        print(f"## {scenario}\n")
        plots = []
        print("| planner | success | ATL | STL | AFT | SFT | ART | SRT | "
              "tracking error mean / max (m) |")
        print("|---|---|---|---|---|---|---|---|---|")
        for planner, initial, label in RUNS:
            if (planner, initial) not in by_run:
                continue
            r, path = by_run[(planner, initial)]
            s = r["summary"]
            trials = r["trials"]
            track_mean = (sum(t.get("tracking_error_mean_m", 0.0)
                              for t in trials) / len(trials)) if trials else 0
            track_max = max((t.get("tracking_error_max_m", 0.0)
                             for t in trials), default=0.0)
            print(f"| {label} | {s['successes']}/{s['trials']} "
                  f"| {s['atl_m']:.2f} | {s['stl_m']:.2f} | {s['aft_s']:.2f} "
                  f"| {s['sft_s']:.2f} | {s['art_ms']:.2f} | {s['srt_ms']:.2f} "
                  f"| {track_mean:.3f} / {track_max:.3f} |")
            plot = os.path.splitext(os.path.splitext(path)[0])[0] + ".svg"
            if os.path.exists(plot) and plot not in plots:
                plots.append(plot)
        for plot in plots:
            sub = os.path.basename(os.path.dirname(plot))
            name = os.path.basename(plot)
            print(f"\nPlot ({sub} initial planner, trial 0 of each planner, "
                  f"overlaid): [results/{sub}/{name}](results/{sub}/{name})")
        print()
    print(PAPER)


PAPER = """
## The paper's numbers, for comparison

Quoted from the paper (Tables 1 and 6). Its worlds are
not ours (its routes are Gazebo corridors of 10-12 m, ours are described in
each scenario file), so compare orderings and ratios, not metres. Its
baselines are EGO-Planner (our `EGO-Planner` column: the `ego` initial
planner alone) and CPA-Planner (perception-aware; not reproduced); our
`conservative` mode
is the third baseline of docs/METHOD.md section 7. The paper reports 10/10
successes for its method on every route.

Table 1 (partial occlusion), ATL in m / ART in ms:

| route | 1 | 2 | 3 | 4 | 5 | 6 | 7 |
|---|---|---|---|---|---|---|---|
| ours (paper) | 11.64 / 1.51 | 12.15 / 1.47 | 10.97 / 1.49 | 10.82 / 1.45 | 10.16 / 1.43 | 11.84 / 1.47 | 9.63 / 1.52 |
| EGO-Planner | 12.25 / 1.24 | 12.93 / 1.31 | 11.59 / 1.25 | 11.15 / 1.12 | 11.58 / 1.32 | 12.43 / 1.25 | 10.37 / 1.53 |
| CPA-Planner | 11.89 / 3.45 | 12.57 / 3.32 | 11.35 / 3.17 | 11.18 / 3.53 | 10.98 / 3.51 | 12.11 / 3.24 | 10.04 / 3.47 |

Table 6 (full occlusion), length m / flight time s / successes of 10:

| scenario | ours (paper) | CPA-Planner | EGO-Planner |
|---|---|---|---|
| A | 20.63 / 8.93 / 10 | 29.54 / 18.73 / 8 | 33.71 / 21.53 / 7 |
| B | 25.84 / 11.26 / 10 | 34.41 / 23.54 / 7 | 36.93 / 27.83 / 5 |
| C | 75.25 / 31.47 / 10 | 95.76 / 58.62 / 5 | - / - / 1 |
"""

if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "build/results",
         sys.argv[2] if len(sys.argv) > 2 else "docs/results/sweep")
