"""Sequential UpdateMap latency: one client, one vehicle, 300 clouds of 500
points, against blindspot-server with no data_dir / every_call / batched
(docs/DEPLOY.md, Durability). Usage, with Debian's python3:

  PYTHONPATH=build/python:client/python /usr/bin/python3 \
      tools/durability_latency.py build/bin/blindspot-server

BENCH_DIR picks where the data dirs go (default /tmp: use the disk you
deploy on)."""
import os, subprocess, sys, tempfile, time, re, shutil
from blindspot_client import PlannerClient
server = sys.argv[1]
def run(flags, data_dir):
    args = [server, "--listen=127.0.0.1:0", "--workers=2"] + flags
    if data_dir: args.append("--data_dir=" + data_dir)
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        for line in p.stdout:
            m = re.search(r"listening on (\S+):(\d+)", line)
            if m: break
        addr = "%s:%s" % (m.group(1), m.group(2))
        with PlannerClient(addr, timeout_s=20) as c:
            c.wait_for_ready(20); c.create_vehicle("v")
            lat = []
            for k in range(300):
                pts = [(2.0 + 0.01 * k, -1 + 0.08 * y, 0.4 + 0.08 * z) for y in range(25) for z in range(20)]
                t = time.monotonic()
                c.update_map_cloud("v", pts, (0.01 * k, 0, 1.0), stamp_s=0.1 * (k + 1))
                lat.append(time.monotonic() - t)
        lat = sorted(lat[20:])
        return 1000 * lat[len(lat) // 2], 1000 * lat[int(len(lat) * 0.9)], 1000 * lat[int(len(lat) * 0.99)]
    finally:
        p.terminate(); p.wait(20)
for name, flags, persist in [("memory (no --data_dir)", [], False),
                             ("--durability=every_call", ["--durability=every_call"], True),
                             ("--durability=batched", ["--durability=batched", "--durability_batch_ms=20"], True)]:
    d = tempfile.mkdtemp(dir=os.environ.get("BENCH_DIR", "/tmp")) if persist else None
    try:
        print("%-26s p50 %.2f ms  p90 %.2f ms  p99 %.2f ms" % ((name,) + run(flags, d)))
    finally:
        if d: shutil.rmtree(d)
