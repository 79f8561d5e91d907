#!/usr/bin/env python3
"""Benchmark of tracking a moving target (not a test: it prints figures).

The whole system runs in one process (canfield_ros.apps.bringup.CanfieldSystem: drive
simulator on python-can's ``virtual`` bus, CAN bridge at 100 Hz SYNC, controller, fault
monitor). The target is an analytic great circle; the error is the angle between it and
the pointing of the simulator's *true* motor angles, sampled at every SYNC
(canfield_ros.apps.tracking_scenario). Measured, each with the bridge's ``feedforward`` on
and, as the baseline in the same run, off:

* steady-state error tracking a great circle at 0.5, 1 and 3 deg/s (max, p95, RMS after
  ``--settle`` s), sent as one ``command/track`` trajectory with a point every 0.5 s;
* acquisition from rest onto a 3 deg/s target (time until the error stays below 1 mrad);
* a 10 Hz stream of short overlapping trajectories (0.3 s each) against one long
  trajectory of the same target (ratio of RMS and of max).

Also printed: the SYNC cycles the bridge skipped during each run (its thread late on a
loaded machine): the drive holds its last target then, which is where the largest errors
come from.

Runs itself inside a private network namespace (``unshare``), like the tests.
Run: ``.venv/bin/python scripts/bench_tracking.py [--duration 10] [--quick]``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from private_netns import reexec_in_private_netns

REPO = Path(__file__).resolve().parent.parent




def figures(run, settle: float) -> dict[str, float]:
    errors = run.after(settle)
    # SYNC timing as the simulated drives saw it (their ground truth is taken at each SYNC).
    steady = run.times[run.times >= run.start + settle]
    gaps = np.diff(steady)
    return {'max': float(np.max(errors)), 'p95': float(np.percentile(errors, 95)),
            'rms': float(np.sqrt(np.mean(errors ** 2))), 'samples': int(errors.size),
            'gap_p99': float(np.percentile(np.abs(gaps - 0.01), 99)) if gaps.size else float('nan'),
            'gaps_over': int(np.sum(gaps > 0.015))}


def measure(feedforward: bool, args: argparse.Namespace) -> dict:
    import rclpy

    from canfield_ros.apps.bringup import CanfieldSystem
    from canfield_ros.apps.scenario import ScenarioClient
    from canfield_ros.apps.tracking_scenario import (GreatCircle, GroundTruthRecorder, point_at,
                                                track_with_one_trajectory, track_with_stream)

    rclpy.init()
    system = CanfieldSystem(parameters={'can_bridge': {'feedforward': feedforward,
                                                       'sync_thread_priority': args.sync_priority}})
    client = ScenarioClient()
    system.add_node(client)
    system.start()
    settings = system.controller.planner.settings
    recorder = GroundTruthRecorder(system.drive_sim.simulator)
    results: dict = {'rates': {}}

    def missed() -> int:
        return system.bridge.master.bus_snapshot().missed_syncs

    try:
        client.wait_for(lambda: client.latest_joints() is not None, 10.0, 'joint_states')
        client.call('can_bridge/enable', timeout=10.0)
        client.call('enable')
        for rate_deg in args.rates:
            circle = GreatCircle.through(0.35, 0.3, 0.8, math.radians(rate_deg))
            point_at(client, circle.poses([0.0], 0.09)[0])
            before = missed()
            run = track_with_one_trajectory(client, recorder, settings, circle, args.duration)
            results['rates'][rate_deg] = dict(figures(run, args.settle), missed=missed() - before,
                                              acquisition=run.acquisition_time(1e-3))
        # Acquisition from rest, 0.05 rad off the target's start, onto 3 deg/s.
        circle = GreatCircle.through(0.35, 0.3, 0.8, math.radians(3.0))
        start_pose = circle.poses([0.0], 0.09)[0]
        point_at(client, [start_pose[0] + 0.05, start_pose[1], 0.09])
        run = track_with_one_trajectory(client, recorder, settings, circle, 4.0, lead=0.0)
        results['acquisition_offset'] = run.acquisition_time(1e-3)
        # One long trajectory against a 10 Hz stream of short ones, same target.
        point_at(client, start_pose)
        before = missed()
        long_run = track_with_one_trajectory(client, recorder, settings, circle, args.duration)
        results['long'] = dict(figures(long_run, args.settle), missed=missed() - before)
        point_at(client, start_pose)
        before = missed()
        stream_run = track_with_stream(client, recorder, settings, circle, args.duration)
        results['stream'] = dict(figures(stream_run, args.settle), missed=missed() - before)
    finally:
        system.shutdown()
        rclpy.shutdown()
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=10.0, help='seconds per run (default 10)')
    parser.add_argument('--settle', type=float, default=2.0, help='seconds left out at the start (default 2)')
    parser.add_argument('--rates', type=float, nargs='+', default=[0.5, 1.0, 3.0], help='deg/s')
    parser.add_argument('--quick', action='store_true', help='4 s runs, 3 deg/s only')
    parser.add_argument('--sync-priority', type=int, default=0,
                        help="the bridge's sync_thread_priority (SCHED_FIFO 1..99, as root; default 0)")
    args = parser.parse_args()
    if args.quick:
        args.duration, args.rates = 4.0, [3.0]
    reexec_in_private_netns(__file__)
    started = time.monotonic()
    on = measure(True, args)
    off = measure(False, args)
    print(f'tracking benchmark: 100 Hz SYNC, virtual bus, one process, {os.cpu_count()} cores; '
          f'{args.duration:g} s runs, error after {args.settle:g} s (mrad)')
    print(f'sync_thread_priority {args.sync_priority}; SYNC columns: cycles the bridge skipped, and the p99 of '
          'the SYNC period\'s deviation from 10 ms as the drives saw it')
    print(f'{"target":>16} {"feed-forward":>14} {"max":>8} {"p95":>8} {"RMS":>8} {"missed SYNC":>12} '
          f'{"SYNC p99 ms":>12}')
    for rate in args.rates:
        for label, result in (('on', on), ('off (baseline)', off)):
            r = result['rates'][rate]
            print(f'{rate:>10.1f} deg/s {label:>14} {1e3 * r["max"]:8.3f} {1e3 * r["p95"]:8.3f} '
                  f'{1e3 * r["rms"]:8.4f} {r["missed"]:>12d} {1e3 * r["gap_p99"]:12.2f}')
        ratio = off['rates'][rate]['rms'] / on['rates'][rate]['rms']
        print(f'{"":>16} RMS baseline / feed-forward = {ratio:.1f}')
    print(f'acquisition from rest, 0.05 rad off the target, onto 3 deg/s (the target moves from the start): '
          f'within 1 mrad after {on["acquisition_offset"]:.2f} s (feed-forward), {off["acquisition_offset"]:.2f} s '
          '(baseline; inf: its lag stays above 1 mrad)')
    for label, result in (('on', on), ('off', off)):
        long_, stream = result['long'], result['stream']
        print(f'10 Hz stream of 0.3 s trajectories vs one long, feed-forward {label}: RMS '
              f'{1e3 * stream["rms"]:.4f} vs {1e3 * long_["rms"]:.4f} mrad (ratio {stream["rms"] / long_["rms"]:.2f}), '
              f'max {1e3 * stream["max"]:.3f} vs {1e3 * long_["max"]:.3f} mrad; missed SYNC {stream["missed"]} vs '
              f'{long_["missed"]}')
    print(f'total {time.monotonic() - started:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
