#!/usr/bin/python3
"""Server memory per vehicle after every vehicle flew the route (issue 6).

Starts build/bin/blindspot-server on a free loopback port, reads its
resident set (VmRSS) idle, then drives N vehicles with build/bin/blindspot-load
(all starting at the start of their flight, --stagger=false) for the length
of the longest recorded flight, so every vehicle flies its whole route once,
and takes the largest resident set the server reported during the run
(GetServerStats.resident_memory_bytes, polled by the generator). Prints the
growth per vehicle in MB (10^6 bytes) and writes a JSON summary.

Run by hand (it is a benchmark, not a test):

  /usr/bin/python3 tools/memory_per_vehicle.py --vehicles=50 \
      [--depth_integration=raycast|projective] --report=/tmp/memory.json

Bounded: the load run lasts one flight (about 7 s of schedule plus setup);
the server is stopped at the end (SIGTERM, then SIGKILL after 15 s).
"""
import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_bytes(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS")


def wait_healthy(cli, target, deadline_s=30.0):
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        r = subprocess.run([cli, f"--target={target}", "health"],
                           capture_output=True, text=True)
        if r.returncode == 0:
            return
        time.sleep(0.2)
    raise RuntimeError(f"server at {target} did not become healthy")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=50)
    p.add_argument("--build", default=os.path.join(ROOT, "build"))
    p.add_argument("--scenario", default="",
                   help="scenario file (default: the generator's, "
                   "partial/route_1)")
    p.add_argument("--depth_integration", default="",
                   choices=["", "raycast", "projective"],
                   help="the vehicles' map.depth_integration (default: the "
                   "generator's)")
    p.add_argument("--report", default="", help="write the summary here")
    args = p.parse_args()
    if args.vehicles < 1:
        sys.exit("--vehicles must be >= 1")

    server_bin = os.path.join(args.build, "bin", "blindspot-server")
    load_bin = os.path.join(args.build, "bin", "blindspot-load")
    cli_bin = os.path.join(args.build, "bin", "blindspot-cli")
    target = f"127.0.0.1:{free_port()}"
    server = subprocess.Popen([server_bin, f"--listen={target}"],
                              stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        wait_healthy(cli_bin, target)
        time.sleep(0.5)
        idle = rss_bytes(server.pid)
        # A short first run only to learn the flights' lengths.
        with tempfile.TemporaryDirectory() as tmp:
            probe = os.path.join(tmp, "probe.json")
            base = [load_bin, f"--target={target}", "--progress=false",
                    "--stagger=false"]
            if args.scenario:
                base.append(f"--scenario={args.scenario}")
            if args.depth_integration:
                base.append(f"--depth_integration={args.depth_integration}")
            subprocess.run(base + ["--vehicles=1", "--duration_s=0.5",
                                   f"--report={probe}"],
                           check=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, timeout=300)
            with open(probe) as f:
                flights = json.load(f)["flights"]
            time.sleep(0.5)
            idle = min(idle, rss_bytes(server.pid))
            lap_s = max(fl["lap_s"] for fl in flights)
            run = os.path.join(tmp, "run.json")
            print(f"memory_per_vehicle: server idle RSS {idle / 1e6:.1f} MB; "
                  f"{args.vehicles} vehicles fly {lap_s:.1f} s",
                  file=sys.stderr)
            subprocess.run(base + [f"--vehicles={args.vehicles}",
                                   f"--duration_s={lap_s}",
                                   f"--report={run}"],
                           check=True, stdout=subprocess.DEVNULL,
                           timeout=900)
            with open(run) as f:
                report = json.load(f)
        peak = report["server_stats"]["resident_memory_bytes_max"]
        per_vehicle = (peak - idle) / args.vehicles
        summary = {
            "vehicles": args.vehicles,
            "flight_s": lap_s,
            "idle_rss_bytes": idle,
            "peak_rss_bytes": peak,
            "rss_growth_per_vehicle_mb": per_vehicle / 1e6,
            "server_vehicles": report.get("server_vehicles"),
            "depth_integration": args.depth_integration or "default",
        }
        print(json.dumps(summary, indent=2))
        if args.report:
            with open(args.report, "w") as f:
                json.dump(summary, f, indent=2)
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            server.kill()


if __name__ == "__main__":
    main()
