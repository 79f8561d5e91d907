#!/usr/bin/env python3
"""Benchmark of the fault monitor (not a test: it prints figures).

The whole chain runs in one process over python-can's ``virtual`` bus, as in
test/test_fault_scenarios.py: :class:`DriveSimulator` → :class:`CanBridgeNode` (100 Hz
SYNC) → :class:`FaultMonitorNode` → a probe node that plays the controller. Measured:

* **detection latency** from blockage onset: a blockage is injected into a simulated
  drive at a known instant (the motor jams in that call), on a random motor, during a
  full-speed slew or at rest, reported by the drive (EMCY 0x7121) or silent; the latency
  is the wall time until the probe receives the ``fault`` message naming that motor.
  After each one the drive is recovered and the fault cleared (``clear_fault``);
* **workspace publication latency** after detection: probe receipt of the ``workspace``
  cloud minus receipt of the ``fault``; and the monitor's own compute + convert time;
* **false alarms** over random full-speed slews without faults.

Baselines measured in the same run: the SYNC period (latencies are also given in SYNC
cycles) and the bare core call ``reduced_workspace`` on the monitor's grid.

Runs itself inside a private network namespace (``unshare``), like the tests.

Run: ``.venv/bin/python scripts/bench_fault_monitor.py [--stalls 60] [--slews 200]
[--diagnostics-period 0.1] [--quick]``.
"""
from __future__ import annotations

import argparse
import math
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np

from private_netns import reexec_in_private_netns

REPO = Path(__file__).resolve().parent.parent
JOINTS = ['theta1', 'theta2', 'theta3']




class Chain:
    """Simulator, bridge, fault monitor and probe, spun in a background thread."""

    def __init__(self, diagnostics_period: float) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import JointState, PointCloud2
        from std_srvs.srv import Trigger

        from canfield_ros.nodes.can_bridge import CanBridgeNode
        from canfield_ros.fieldbus.drive_simulator import DriveSimulator
        from canfield_ros.nodes.fault_monitor import FaultMonitorNode
        from canfield_ros.ros.qos import LATCHED_QOS

        self.context = Context()
        rclpy.init(context=self.context)
        channel = f'bench-{uuid.uuid4().hex[:8]}'
        self.sim = DriveSimulator(interface='virtual', channel=channel).start()
        self.bridge = CanBridgeNode(context=self.context, parameter_overrides=[
            Parameter('can_interface', value='virtual'), Parameter('can_channel', value=channel),
            Parameter('diagnostics_period', value=diagnostics_period)])
        self.monitor = FaultMonitorNode(context=self.context)
        self.probe = rclpy.create_node('bench_probe', namespace='/canfield',
                                       context=self.context)
        self.lock = threading.Lock()
        self.faults: list[tuple[float, Any]] = []
        self.clouds: list[tuple[float, Any]] = []
        self.probe.create_subscription(DiagnosticStatus, 'fault', self._record(self.faults),
                                       LATCHED_QOS)
        self.probe.create_subscription(PointCloud2, 'workspace', self._record(self.clouds),
                                       LATCHED_QOS)
        self.command_pub = self.probe.create_publisher(JointState, 'joint_command', 10)
        # The bridge's services are private to it; clear_fault is the monitor's.
        self.clients = {name: self.probe.create_client(Trigger, service) for name, service in (
            ('enable', 'can_bridge/enable'), ('recover', 'can_bridge/recover'),
            ('clear_fault', 'clear_fault'))}
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        for node in (self.bridge, self.monitor, self.probe):
            self.executor.add_node(node)
        self.spinning = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.spinning:
            self.executor.spin_once(timeout_sec=0.05)

    def _record(self, bucket: list) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            received = time.monotonic()
            with self.lock:
                bucket.append((received, msg))
        return callback

    def close(self) -> None:
        self.spinning = False
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=2.0)
        for node in (self.probe, self.monitor, self.bridge):
            node.destroy_node()
        self.sim.stop()
        self.context.try_shutdown()

    def call(self, name: str, timeout: float = 5.0) -> Any:
        from std_srvs.srv import Trigger

        client = self.clients[name]
        if not client.wait_for_service(timeout_sec=5.0):
            raise RuntimeError(f'service {name} not available')
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f'service {name} did not answer')
            time.sleep(0.002)
        return future.result()

    def command(self, positions) -> None:
        from sensor_msgs.msg import JointState

        self.command_pub.publish(JointState(name=JOINTS, position=[float(p) for p in positions]))

    def true_angles(self) -> np.ndarray:
        return np.array([self.sim.drive(k).true_angle for k in (1, 2, 3)])

    def true_velocities(self) -> np.ndarray:
        return np.array([self.sim.drive(k).true_velocity for k in (1, 2, 3)])

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.002)
        return predicate()

    def fault_count(self) -> int:
        with self.lock:
            return len(self.faults)

    def stuck_motors(self) -> str:
        with self.lock:
            return {kv.key: kv.value for kv in self.faults[-1][1].values}['stuck_motors']


def percentiles(values: list[float]) -> tuple[float, float, float, float]:
    array = np.asarray(values, dtype=float)
    return (float(np.percentile(array, 50)), float(np.percentile(array, 99)),
            float(array.max()), float(array.size))


def fault_values(msg: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.values}


def recover(chain: Chain, motor: int) -> None:
    """Hold where the motors are, remove the blockage, recover the drives, clear the fault.

    Retried until the monitor reports no stuck motor for a while: a drive freed from a
    silent blockage may fault once more on its own following-error monitor.
    """
    for _ in range(5):
        chain.command(np.clip(chain.true_angles(), 0.4, 3.0))
        chain.sim.drive(motor).clear_blockage()
        time.sleep(0.05)
        chain.call('recover')
        deadline = time.monotonic() + 3.0
        while not chain.call('clear_fault').success and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        if chain.stuck_motors() == '' and not chain.monitor.detector.stalls:
            return
    raise RuntimeError(f'could not recover motor {motor}: stuck {chain.stuck_motors()!r}')


def run_stalls(chain: Chain, count: int, rng: np.random.Generator) -> dict[str, list]:
    """Inject ``count`` blockages; returns per-kind detection and workspace latencies."""
    results: dict[str, list] = {key: [] for key in (
        'monitor', 'received', 'workspace', 'compute', 'kind', 'cause')}
    failures = 0
    for index in range(count):
        motor = int(rng.integers(1, 4))
        reported = bool(index % 2)
        moving = bool((index // 2) % 2)
        kind = f'{"reported" if reported else "silent"}, {"slew" if moving else "rest"}'
        start = rng.uniform(0.6, 2.8, 3)
        chain.command(start)
        chain.wait(lambda: np.allclose(chain.true_angles(), start, atol=2e-3), 5.0)
        time.sleep(rng.uniform(0.05, 0.15))
        if moving:  # block it at full speed in the middle of a long slew
            goal = start.copy()
            goal[motor - 1] = 0.45 if start[motor - 1] > 1.7 else 2.95
            chain.command(goal)
            chain.wait(lambda: abs(chain.true_velocities()[motor - 1]) > 1.9, 3.0)
            time.sleep(rng.uniform(0.0, 0.01))  # any phase of the SYNC cycle
        faults_before = chain.fault_count()
        clouds_before = len(chain.clouds)
        onset = time.monotonic()
        onset_ros = time.time()  # ROS (system) time, the clock of the fault's 'time'
        chain.sim.drive(motor).inject_blockage(None, reported=reported)
        detected = chain.wait(lambda: chain.fault_count() > faults_before
                              and chain.stuck_motors() == str(motor), 3.0)
        if not detected:
            failures += 1
        else:
            with chain.lock:
                received, msg = next((t, m) for t, m in chain.faults[faults_before:]
                                     if fault_values(m)['stuck_motors'] == str(motor))
            chain.wait(lambda: len(chain.clouds) > clouds_before, 2.0)
            time.sleep(0.02)
            with chain.lock:
                cloud_time = chain.clouds[clouds_before][0] \
                    if len(chain.clouds) > clouds_before else math.nan
            values = fault_values(msg)
            results['monitor'].append(float(values['time']) - onset_ros)
            results['received'].append(received - onset)
            results['workspace'].append(cloud_time - received)
            results['compute'].append(chain.monitor.last_workspace_seconds)
            results['kind'].append(kind)
            results['cause'].append(values['cause'].split(' (')[0].split(' 0.')[0])
        recover(chain, motor)
    results['failures'] = [failures]
    return results


def run_slews(chain: Chain, count: int, rng: np.random.Generator) -> dict[str, float]:
    """``count`` random full-speed slews (each to completion); counts fault messages."""
    faults_before = chain.fault_count()
    peak_velocity = 0.0
    started = time.monotonic()
    for _ in range(count):
        goal = rng.uniform(0.4, 3.0, 3)
        chain.command(goal)
        deadline = time.monotonic() + 4.0
        while time.monotonic() < deadline:
            peak_velocity = max(peak_velocity, float(np.max(np.abs(chain.true_velocities()))))
            if np.allclose(chain.true_angles(), goal, atol=2e-3):
                break
            time.sleep(0.02)
    return {'slews': count, 'false_alarms': chain.fault_count() - faults_before,
            'seconds': time.monotonic() - started, 'peak_velocity': peak_velocity}


def core_baseline(repeat: int = 50) -> float:
    """Median time of the bare reduced_workspace call on the monitor's default grid."""
    from canfield_ros.ros.config import load_geometry_and_limits
    from canfield_ros.core.workspace import direction_grid, reduced_workspace

    geometry, limits = load_geometry_and_limits()
    grid = direction_grid(45, 180)
    samples = []
    for k in range(repeat):
        begin = time.perf_counter()
        reduced_workspace(geometry, limits, 1 + k % 3, 1.0 + 0.03 * k, grid)
        samples.append(time.perf_counter() - begin)
    return float(np.median(samples))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--stalls', type=int, default=60, help='blockages to inject (>= 50)')
    parser.add_argument('--slews', type=int, default=200, help='random full-speed slews')
    parser.add_argument('--diagnostics-period', type=float, default=0.1,
                        help="the bridge's /diagnostics period [s] (its default 0.1)")
    parser.add_argument('--seed', type=int, default=7)
    parser.add_argument('--quick', action='store_true', help='12 stalls, 20 slews')
    options = parser.parse_args()
    if options.quick:
        options.stalls, options.slews = 12, 20
    reexec_in_private_netns(__file__)
    sys.setswitchinterval(0.0005)  # as can_bridge's main does for its SYNC thread

    rng = np.random.default_rng(options.seed)
    chain = Chain(options.diagnostics_period)
    try:
        if not chain.call('enable').success:
            raise RuntimeError('the drives did not enable')
        baseline = core_baseline()
        stalls = run_stalls(chain, options.stalls, rng)
        slews = run_slews(chain, options.slews, rng)
    finally:
        chain.close()

    sync = 0.01
    print(f'\nfault monitor benchmark: sim + can_bridge (SYNC {sync * 1e3:g} ms, diagnostics '
          f'every {options.diagnostics_period * 1e3:g} ms) + fault_monitor, one process, '
          'virtual CAN')
    print(f'{"measure (ms)":52s} {"n":>4s} {"p50":>7s} {"p99":>7s} {"max":>7s} '
          f'{"p99/SYNC":>9s}')
    kinds = stalls['kind']
    rows = [('detection by the monitor after onset, all', stalls['monitor'])]
    for kind in ('silent, slew', 'silent, rest', 'reported, slew', 'reported, rest'):
        rows.append((f'  {kind}', [d for d, k in zip(stalls['monitor'], kinds) if k == kind]))
    rows.append(('fault received by a subscriber after onset, all', stalls['received']))
    rows.append(('workspace received after fault received', stalls['workspace']))
    rows.append(('monitor: detection to workspace published', stalls['compute']))
    for name, values in rows:
        if not values:
            continue
        p50, p99, peak, n = percentiles(values)
        print(f'{name:52s} {int(n):4d} {p50 * 1e3:7.1f} {p99 * 1e3:7.1f} {peak * 1e3:7.1f} '
              f'{p99 / sync:9.1f}')
    print(f'{"baseline: reduced_workspace() alone, 45x180 grid":52s} {50:4d} '
          f'{baseline * 1e3:7.1f}')
    compute = float(np.median(stalls['compute']))
    print(f'monitor detection-to-cloud / bare core call (median): {compute / baseline:.2f}x')
    causes: dict[str, int] = {}
    for cause in stalls['cause']:
        causes[cause] = causes.get(cause, 0) + 1
    print('causes: ' + ', '.join(f'{c}: {n}' for c, n in sorted(causes.items())))
    print(f'stalls not detected within 3 s: {stalls["failures"][0]} of {options.stalls}')
    print(f'false alarms: {slews["false_alarms"]} over {slews["slews"]} random full-speed '
          f'slews ({slews["seconds"]:.0f} s, peak motor speed {slews["peak_velocity"]:.2f} '
          'rad/s)')
    detection_p99 = percentiles(stalls['monitor'])[1]
    workspace_p99 = percentiles(stalls['compute'])[1]
    print(f'targets: detection p99 <= 50 ms: {"met" if detection_p99 <= 0.05 else "MISSED"}; '
          f'workspace p99 <= 100 ms after detection: '
          f'{"met" if workspace_p99 <= 0.1 else "MISSED"}; zero false alarms: '
          f'{"met" if slews["false_alarms"] == 0 else "MISSED"}')


if __name__ == '__main__':
    main()
