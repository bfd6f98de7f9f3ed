#!/usr/bin/python3
"""Plan through a corridor with a wall, against a running blindspot-server.

The script starts nothing: run a server first, e.g.

    build/bin/blindspot-server --listen=127.0.0.1:50051

then (Debian's python3, stubs built by the `blindspot_python_stubs` target)

    PYTHONPATH=build/python:client/python \\
        /usr/bin/python3 client/python/examples/plan_corridor.py \\
        --target=127.0.0.1:50051

It creates a vehicle, sends one synthetic point cloud (a corridor along +x,
2 m wide, with a wall across it that leaves a gap on the +y side), plans
from the start to the goal, prints a summary of the trajectory and a few
samples evaluated locally with sample_trajectory(), and deletes the vehicle
(--keep keeps it). Exit code 0 on success, 1 when a call fails.
"""

import argparse
import sys

from blindspot.v1 import types_pb2
from blindspot_client import BlindspotError, PlannerClient, sample_trajectory


def frange(start, stop, step):
    """start, start + step, ... up to stop inclusive."""
    count = int(round((stop - start) / step))
    return [start + i * step for i in range(count + 1)]


def corridor_cloud(length=6.0, half_width=1.0, height=2.5, wall_x=3.0,
                   gap_width=1.0, spacing=0.1):
    """Points of the corridor's side walls and floor, and of a wall across
    it at x = wall_x from the -y side up to gap_width short of the +y wall."""
    points = []
    for x in frange(0.0, length, spacing):
        for z in frange(0.0, height, spacing):
            points.append((x, -half_width, z))  # right wall
            points.append((x, half_width, z))   # left wall
        for y in frange(-half_width, half_width, spacing):
            points.append((x, y, 0.0))          # floor
    for y in frange(-half_width, half_width - gap_width, spacing):
        for z in frange(0.0, height, spacing):
            points.append((wall_x, y, z))       # the wall across
    return points


def fmt(v):
    return "(%6.3f, %6.3f, %6.3f)" % tuple(v)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--target", default="127.0.0.1:50051",
                        help="server host:port (default %(default)s)")
    parser.add_argument("--vehicle", default="corridor-demo",
                        help="vehicle id (default %(default)s)")
    parser.add_argument("--timeout", type=float, default=10.0,
                        help="deadline of each call, seconds")
    parser.add_argument("--samples", type=int, default=6,
                        help="samples to print (default %(default)s)")
    parser.add_argument("--keep", action="store_true",
                        help="keep the vehicle on the server afterwards")
    args = parser.parse_args(argv)

    start = (0.5, 0.0, 1.0)
    goal = (5.5, 0.0, 1.0)
    stamp = 0.0
    with PlannerClient(args.target, timeout_s=args.timeout) as client:
        try:
            created = client.create_vehicle(args.vehicle)
            print("vehicle %s: %s" % (args.vehicle, "created" if created.created
                                      else "existed with the same config"))

            points = corridor_cloud()
            update = client.update_map_cloud(args.vehicle, points,
                                             sensor_origin=start,
                                             stamp_s=stamp)
            st = update.update.stats
            print("map update: %d points in, %d rays, %d occupied and %d free "
                  "cell updates, revision %d" %
                  (st.points_in, st.rays, st.occupied_updates,
                   st.free_updates, update.update.map_revision))

            response = client.plan(args.vehicle, start, goal, stamp_s=stamp,
                                   sample_interval_s=0.1)
            traj, plan = response.trajectory, response.plan
            kinds = [seg.WhichOneof("kind") for seg in traj.segments]
            print("trajectory %d: %.2f s, %d segment(s) %s, %d server samples"
                  % (traj.trajectory_id, traj.duration_s, len(kinds),
                     ",".join(kinds), len(traj.samples)))
            print("plan: local goal %s%s, A* %d expansions, %d optimizer "
                  "iterations, %.1f ms" %
                  (fmt((plan.local_goal_m.x, plan.local_goal_m.y,
                        plan.local_goal_m.z)),
                   " (the goal)" if plan.reached_final_goal else "",
                   plan.astar_expansions, plan.optimizer_iterations,
                   response.timing.compute_ms))

            count = max(2, args.samples)
            print("   t [s]   position [m]               velocity [m/s]")
            for i in range(count):
                t = traj.duration_s * i / (count - 1)
                s = sample_trajectory(traj, t)
                print("  %6.2f   %s   %s" % (t, fmt(s.position),
                                             fmt(s.velocity)))

            occlusion = client.classify(args.vehicle, start, stamp_s=stamp)
            print("occlusion at the start: %s (%s)" % (
                types_pb2.OcclusionClass.Name(
                    occlusion.occlusion.occlusion_class),
                types_pb2.DetectionReason.Name(occlusion.occlusion.reason)))

            if not args.keep:
                client.delete_vehicle(args.vehicle)
        except BlindspotError as e:
            print("error: %s" % e, file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
