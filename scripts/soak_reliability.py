#!/usr/bin/env python3
r"""Reliability soak of issue 11 (not a test: it prints figures, it never fails on them).

Every node runs as its own process, as test/test_system_multiprocess.py starts them:
``python -m canfield_ros.<node> --ros-args`` with config/geometry.yaml, drives.yaml,
can_bus.yaml and the node's own file, ``publish_ground_truth`` on for drive_sim, then
``can_interface:=udp_multicast``, a channel unique to the run and
``master_heartbeat_timeout_ms:=1000``; the bridge is started last. This process is the
user: a :class:`~canfield_ros.apps.scenario.ScenarioClient` (commands, services, controller
status) and a probe node (``fault``, ``workspace``, ``/diagnostics``,
``drive_sim/ground_truth``), spun in a background thread, plus a recorder bus on the
udp_multicast group that timestamps every SYNC in the kernel (SO_TIMESTAMPNS).

Measured (the targets of issue 11):

1. **False stuck reports** over ``--slews`` random full-range slews (targets drawn
   uniformly over the motor range and kept when the controller's own planner accepts
   them, so a refusal is never the target's fault) while ``--hogs`` CPU-bound processes
   run beside the nodes; ``--stalls`` of those slews get a ``--stall-time`` SIGSTOP of
   the can_bridge process mid-slew. Counted: ``fault`` messages whose class is a stuck
   motor (``fault_class`` "stuck" or ``stuck_motors`` non-empty), any other fault
   message (drive faults, by class and cause), workspace messages after the nominal one,
   controller refusals (expected: while a reported drive fault holds it; everything else
   is unexpected), slews that did not arrive.
2. **Unreported faults** over ``--faults`` injected events mid-slew: quick reboots
   (``fault.power_off_time`` 0.1-0.25 s, ``power_cycle_motorN``), heartbeat losses
   (``fault.heartbeat_loss`` on, then off once reported) and EMCYs (``fault.emcy_code``,
   codes other than 0x7121). Per event: did ``fault`` report that motor (as a drive
   fault, not a stuck motor), how long after the injection request, did the controller
   enter its ``fault`` mode and refuse a command; then ``can_bridge/recover`` and
   ``clear_fault`` (for an EMCY: recover alone first, counted, then the drive's own
   "error reset" EMCY 0x0000 if recover did not clear it). An event starts only on a
   healthy system (``fault`` OK), else it is skipped and counted.
3. **SYNC period** under the worst single messages a user can publish (a 10^5-point
   JointTrajectory and a 10^5-value JointState on the bridge's topics and the
   controller's, serialized in a subprocess and published as bytes; the largest accepted
   trajectory, 5000 points) and under a 5000 datagrams/s garbage flood on the
   udp_multicast group while the joint slews: the largest SYNC interval the recorder saw,
   in SYNC periods, against a quiet baseline window of the same run.
4. **Detection latency** p99 of scripts/bench_fault_monitor.py (run as it is, after the
   nodes have stopped).

Everything runs inside a private network namespace (only loopback): the script refuses
to run elsewhere. Run it as::

    unshare -rn sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; \
        CANFIELD_NETNS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=42 \
        .venv/bin/python scripts/soak_reliability.py --quick'

``--quick``: 30 slews (10 with stalls), 10 faults, 2 repetitions per message, a 5 s
flood, the benchmark's own --quick (about 5 minutes). The node logs, the events and the
figures (JSON) stay in ``--out`` (default /tmp/canfield-soak-<time>). Exit status 0 when
the soak ran (whatever the figures), 1 when it could not run (no namespace, a node that
died or never came up), 130 on Ctrl-C. Every process it starts (nodes, CPU hogs, the
flood, the benchmark) runs in its own process group and is stopped at the end.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any, Callable

import numpy as np

REPO = Path(__file__).resolve().parent.parent
# The tests' harness: the same node processes, executor and process-group handling.
sys.path.insert(0, str(REPO / 'test'))
from harness import (MASTER_HEARTBEAT_TIMEOUT_MS, MODULES, NAMESPACE,  # noqa: E402,F401
                     Spinner, drive_sim_overrides, node_command, start_logged_process,
                     stop_process)

JOINTS = ['theta1', 'theta2', 'theta3']
SYNC_COB_ID = 0x080
SYNC_PERIOD = 0.01           # config/can_bridge.yaml sync_period
MOTOR_LOWER, MOTOR_UPPER = 0.35, 3.05   # config/geometry.yaml motor_limits
#: EMCY codes injected (none is 0x7121 motor blocked, the one stuck-motor report):
#: over-current, DC-link over-voltage, device temperature, following error, heartbeat
#: (communication class), manufacturer-specific.
EMCY_CODES = (0x2310, 0x3210, 0x4210, 0x8611, 0x8130, 0xFF01)

USAGE = ("run it inside a private network namespace, e.g.\n"
         "    unshare -rn sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; "
         "CANFIELD_NETNS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=42 "
         ".venv/bin/python scripts/soak_reliability.py --quick'\n"
         "or from a shell set up like scripts/run_tests.sh (scripts/env.sh: "
         "canfield_enter_netns / canfield_setup_netns).")


def log(line: str) -> None:
    print(f'[{time.strftime("%H:%M:%S")}] {line}', flush=True)


# ======================================================================================
# Safety: only inside the private namespace
# ======================================================================================
def netns_refusal() -> str | None:
    """Why this process must not start nodes or multicast here, or None."""
    if os.environ.get('CANFIELD_NETNS') != '1':
        return 'CANFIELD_NETNS is not 1: not in the private network namespace'
    others = sorted(n for _, n in socket.if_nameindex()
                    if n != 'lo' and not re.fullmatch(r'vcan\d+', n))
    if others:
        return f'interfaces other than lo exist ({others}): not a private network namespace'
    routes = subprocess.run(['ip', 'route', 'show', 'default'], capture_output=True,
                            text=True).stdout.strip()
    if routes:
        return f'a default route exists ({routes}): not a private network namespace'
    return None


# ======================================================================================
# Processes
# ======================================================================================
class Processes:
    """Node processes (as test_system_multiprocess starts them) and helper processes,
    each in its own process group; :meth:`stop_all` ends every one of them."""

    def __init__(self, out: Path, channel: str) -> None:
        self.out = out
        self.channel = channel
        self.nodes: dict[str, subprocess.Popen] = {}
        self.helpers: dict[str, subprocess.Popen] = {}
        self.stopped_bridge = False
        self._drive_sim_overrides = drive_sim_overrides(out)

    def _env(self) -> dict[str, str]:
        return {'ROS_LOG_DIR': str(self.out / 'ros_log')}

    def start_node(self, name: str) -> None:
        extra = [self._drive_sim_overrides] if name == 'drive_sim' else []
        command = node_command(name, *extra, overrides=(
            'can_interface:=udp_multicast', f'can_channel:={self.channel}',
            f'master_heartbeat_timeout_ms:={MASTER_HEARTBEAT_TIMEOUT_MS}'))
        self.nodes[name] = start_logged_process(command, self.out / f'{name}.log',
                                                env=self._env(), own_group=True, append=True)

    def start_helper(self, name: str, command: list[str], **kwargs: Any) -> subprocess.Popen:
        process = start_logged_process(command, self.out / f'{name}.log', env=self._env(),
                                       own_group=True, append=True, **kwargs)
        self.helpers[name] = process
        return process

    def start_hogs(self, count: int) -> None:
        for k in range(count):
            self.start_helper(f'hog{k + 1}', [sys.executable, '-c', 'while True: pass'])

    def stop_helper(self, name: str) -> None:
        process = self.helpers.pop(name, None)
        if process is not None:
            stop_process(process, grace=5.0, first=signal.SIGKILL, then=())

    def stop_hogs(self) -> None:
        for name in [n for n in self.helpers if n.startswith('hog')]:
            self.stop_helper(name)

    def dead_nodes(self) -> list[str]:
        return [f'{name} (exit {p.returncode})' for name, p in self.nodes.items()
                if p.poll() is not None]

    def stall(self, name: str, seconds: float) -> tuple[float, float]:
        """SIGSTOP the node's process for ``seconds``, then SIGCONT; (stop, cont) times
        (time.time())."""
        pid = self.nodes[name].pid
        self.stopped_bridge = name == 'can_bridge'
        os.kill(pid, signal.SIGSTOP)
        stopped = time.time()
        try:
            time.sleep(seconds)
        finally:
            os.kill(pid, signal.SIGCONT)
            self.stopped_bridge = False
        return stopped, time.time()

    def tail(self, name: str, lines: int = 60) -> str:
        process = self.nodes.get(name) or self.helpers.get(name)
        path = process.log_path if process is not None else self.out / f'{name}.log'
        try:
            return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''

    def stop_all(self) -> None:
        for name in list(self.helpers):
            self.stop_helper(name)
        # Users of the bus first, the bridge (it disables the drives), the simulator last.
        for name in ('controller', 'fault_monitor', 'can_bridge', 'drive_sim'):
            process = self.nodes.pop(name, None)
            if process is None:
                continue
            try:
                os.killpg(process.pid, signal.SIGCONT)   # never leave one stopped
            except ProcessLookupError:
                pass
            stop_process(process, grace=10.0)


# ======================================================================================
# This process's ROS side
# ======================================================================================
def level_of(message: Any) -> int:
    return message.level[0] if isinstance(message.level, bytes) else int(message.level)


def values_of(message: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in message.values}


class Probe:
    """Records ``fault``, ``workspace``, the bridge's ``/diagnostics`` (compactly) and the
    simulator's ground truth, with the monotonic time of arrival."""

    def __init__(self, context) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from sensor_msgs.msg import JointState, PointCloud2

        from canfield_ros.ros.qos import DIAGNOSTICS_QOS, FEEDBACK_QOS, LATCHED_QOS

        self.node = rclpy.create_node('soak_probe', namespace=NAMESPACE, context=context)
        self.lock = threading.Lock()
        self.faults: list[tuple[float, int, dict[str, str], str]] = []
        self.workspaces: list[tuple[float, int]] = []
        self.truth: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=1500)
        # The bridge's feedback of the last ~10 s (stamp, position, velocity, effort) and
        # its setpoints: dumped around a stuck report, to show what the monitor saw.
        self.states: deque[tuple[float, float, list, list, list]] = deque(maxlen=1000)
        self.setpoints: deque[tuple[float, float, list]] = deque(maxlen=1000)
        self.drives: dict[int, dict[str, str]] = {}
        self.drive_changes: list[tuple[float, int, str, str]] = []  # t, motor, state, dropped
        self.bus: dict[str, str] = {}
        self.node.create_subscription(DiagnosticStatus, 'fault', self._on_fault, LATCHED_QOS)
        self.node.create_subscription(PointCloud2, 'workspace', self._on_workspace,
                                      LATCHED_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      DIAGNOSTICS_QOS)
        self.node.create_subscription(JointState, 'drive_sim/ground_truth', self._on_truth,
                                      FEEDBACK_QOS)
        self.node.create_subscription(JointState, 'joint_states', self._on_states, FEEDBACK_QOS)
        self.node.create_subscription(JointState, 'joint_setpoints', self._on_setpoints,
                                      FEEDBACK_QOS)

    def _on_fault(self, message) -> None:
        with self.lock:
            self.faults.append((time.monotonic(), level_of(message), values_of(message),
                                message.message))

    def _on_workspace(self, message) -> None:
        with self.lock:
            self.workspaces.append((time.monotonic(), int(message.width)))

    def _on_truth(self, message) -> None:
        with self.lock:
            self.truth.append((time.monotonic(), np.array(message.position),
                               np.array(message.velocity)))

    def _on_states(self, message) -> None:
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
        with self.lock:
            self.states.append((time.monotonic(), stamp, list(message.position),
                                list(message.velocity), list(message.effort)))

    def _on_setpoints(self, message) -> None:
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
        with self.lock:
            self.setpoints.append((time.monotonic(), stamp, list(message.position)))

    def feedback_window(self, t0: float, t1: float) -> dict[str, list]:
        """Ground truth, joint_states and joint_setpoints received in [t0, t1] (monotonic)."""
        with self.lock:
            return {
                'ground_truth (t, position, velocity)': [
                    (round(t, 4), p.round(6).tolist(), v.round(4).tolist())
                    for t, p, v in self.truth if t0 <= t <= t1],
                'joint_states (t, stamp, position, velocity, effort)': [
                    (round(t, 4), round(s, 4), [round(x, 6) for x in p],
                     [round(x, 4) for x in v], [round(x, 3) for x in e])
                    for t, s, p, v, e in self.states if t0 <= t <= t1],
                'joint_setpoints (t, stamp, position)': [
                    (round(t, 4), round(s, 4), [round(x, 6) for x in p])
                    for t, s, p in self.setpoints if t0 <= t <= t1]}

    def _on_diagnostics(self, array) -> None:
        now = time.monotonic()
        with self.lock:
            for status in array.status:
                name = status.name
                if 'can_bridge: motor' in name:
                    motor = int(name[-1])
                    values = values_of(status)
                    values['level'] = str(level_of(status))
                    old = self.drives.get(motor, {})
                    key = (values.get('CiA 402 state'), values.get('dropped out'))
                    if (old.get('CiA 402 state'), old.get('dropped out')) != key:
                        self.drive_changes.append((now, motor, *key))
                    self.drives[motor] = values
                elif name.endswith('can_bridge: can bus'):
                    self.bus = values_of(status)

    # ------------------------------------------------------------------ queries
    def latest_truth(self) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            if not self.truth:
                return np.full(3, np.nan), np.full(3, np.nan)
            _, position, velocity = self.truth[-1]
            return position.copy(), velocity.copy()

    def still(self, window: float = 0.15) -> bool:
        now = time.monotonic()
        with self.lock:
            recent = [(p, v) for t, p, v in self.truth if t >= now - window]
        if len(recent) < 4:
            return False
        positions = np.array([p for p, _ in recent])
        return bool(np.all(np.ptp(positions, axis=0) <= 1e-6)
                    and np.all(np.abs(recent[-1][1]) < 1e-6))

    def latest_fault(self) -> tuple[float, int, dict[str, str], str] | None:
        with self.lock:
            return self.faults[-1] if self.faults else None

    def faults_since(self, t0: float) -> list[tuple[float, int, dict[str, str], str]]:
        with self.lock:
            return [f for f in self.faults if f[0] >= t0]

    def fault_ok(self) -> bool:
        latest = self.latest_fault()
        return latest is not None and latest[1] == 0

    def bus_values(self) -> dict[str, str]:
        with self.lock:
            return dict(self.bus)

    def drive_values(self) -> dict[int, dict[str, str]]:
        with self.lock:
            return {m: dict(v) for m, v in self.drives.items()}


class SyncRecorder:
    """A bus on the udp_multicast group of the run: kernel receive time of every SYNC."""

    def __init__(self, channel: str) -> None:
        from canfield_ros.fieldbus.can_bus import open_bus
        self.bus = open_bus('udp_multicast', channel)
        sock = getattr(getattr(self.bus, '_multicast', None), '_socket', None)
        self.receive_buffer = None
        if sock is not None:
            try:   # room for a few 100 ms of traffic if this process is late
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
                self.receive_buffer = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            except OSError:
                pass
        self.lock = threading.Lock()
        self.times: list[float] = []
        self.frames = 0
        self._running = True
        self._thread = threading.Thread(target=self._run, name='sync-recorder', daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while self._running:
            try:
                msg = self.bus.recv(timeout=0.1)
            except Exception:  # noqa: BLE001 - keep recording whatever python-can raises
                time.sleep(0.01)
                continue
            if msg is None:
                continue
            self.frames += 1
            if msg.arbitration_id == SYNC_COB_ID and not msg.is_extended_id:
                with self.lock:
                    self.times.append(msg.timestamp)

    def drops(self) -> int | None:
        return self.bus.dropped_datagrams()

    def gaps(self, t0: float, t1: float, exclude: list[tuple[float, float]] = ()
             ) -> np.ndarray:
        """SYNC intervals (s) with both ends in [t0, t1] (time.time()), except intervals
        that overlap an ``exclude`` window."""
        with self.lock:
            times = np.array([t for t in self.times if t0 <= t <= t1])
        if times.size < 2:
            return np.zeros(0)
        starts, ends = times[:-1], times[1:]
        keep = np.ones(starts.size, bool)
        for a, b in exclude:
            keep &= ~((starts < b) & (ends > a))
        return (ends - starts)[keep]

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self.bus.shutdown()


# ======================================================================================
# The system and its user
# ======================================================================================
class Soak:
    def __init__(self, args: argparse.Namespace, out: Path) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        from canfield_ros.nodes.controller import DEFAULT_PARAMETERS, settings_from_parameters
        from canfield_ros.core.motion_planner import MotionPlanner

        self.args = args
        self.out = out
        self.rng = np.random.default_rng(args.seed)
        self.channel = f'soak-{uuid.uuid4().hex[:12]}'
        self.processes = Processes(out, self.channel)
        self.events: list[dict[str, Any]] = []
        self.context = Context()
        # No rclpy signal handlers: Ctrl-C is a KeyboardInterrupt here, and the clean-up runs.
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.spinner = Spinner(self.context)
        self.client = None
        self.probe: Probe | None = None
        self.recorder: SyncRecorder | None = None
        # The controller's planner, a little stricter than the controller (a target it
        # refuses is never the target's fault): margins 0.06 rad, condition number 18.
        values = dict(DEFAULT_PARAMETERS, min_reach_margin=0.06, max_condition_number=18.0)
        self.planner = MotionPlanner(settings_from_parameters(values))
        self._set_params = None
        self._saved_stuck = 0
        self.deadline = time.monotonic() + 60.0 * args.max_minutes

    # ------------------------------------------------------------------ helpers
    def check_alive(self) -> None:
        dead = self.processes.dead_nodes()
        if dead:
            raise SystemRunError(f'node process died: {", ".join(dead)}')

    def wait(self, predicate: Callable[[], bool], timeout: float, period: float = 0.005
             ) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            if predicate():
                return True
            if time.monotonic() > deadline:
                return False
            self.check_alive()
            time.sleep(period)

    def out_of_time(self) -> bool:
        return time.monotonic() > self.deadline

    def call(self, service: str, timeout: float = 5.0, attempts: int = 1):
        """A Trigger call; (success, message). Repeated on no answer."""
        for attempt in range(attempts):
            try:
                response = self.client.call(service, timeout=timeout)
                return True, response.message
            except RuntimeError as error:
                text = str(error)
                if 'did not answer' not in text or attempt == attempts - 1:
                    return False, text
        return False, 'no answer'

    def set_params(self, **values: Any) -> None:
        """Set drive_sim parameters (names with '__' for '.')."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        if self._set_params is None:
            self._set_params = self.client.create_client(SetParameters,
                                                         'drive_sim/set_parameters')
            if not self._set_params.wait_for_service(timeout_sec=10.0):
                raise SystemRunError('drive_sim/set_parameters is not available')
        parameters = [Parameter(name.replace('__', '.'), value=value).to_parameter_msg()
                      for name, value in values.items()]
        done = threading.Event()
        future = self._set_params.call_async(SetParameters.Request(parameters=parameters))
        future.add_done_callback(lambda _: done.set())
        if not done.wait(5.0):
            raise SystemRunError(f'drive_sim did not answer set_parameters {values}')
        for name, result in zip(values, future.result().results):
            if not result.successful:
                raise SystemRunError(f'drive_sim refused {name}: {result.reason}')

    def draw_target(self, start: np.ndarray, min_step: float = 0.0) -> np.ndarray | None:
        """A random target over the whole motor range that the planner accepts from
        ``start`` (and that moves some motor by ``min_step`` rad at least)."""
        from canfield_ros.core.motion_planner import CommandRejected, MotionState
        for _ in range(400):
            target = self.rng.uniform(MOTOR_LOWER, MOTOR_UPPER, 3)
            if np.max(np.abs(target - start)) < min_step:
                continue
            try:
                self.planner.plan_base_angles(MotionState(start.copy()), target, 0.0)
            except (CommandRejected, ValueError):
                continue
            return target
        return None

    # ------------------------------------------------------------------ bring-up
    def start(self) -> None:
        from canfield_ros.apps.scenario import ScenarioClient
        from std_srvs.srv import Trigger

        log(f'starting drive_sim, controller, fault_monitor on udp_multicast {self.channel}')
        for name in ('drive_sim', 'controller', 'fault_monitor'):
            self.processes.start_node(name)
        self.client = self.spinner.add(ScenarioClient(namespace=NAMESPACE,
                                                      context=self.context))
        self.probe = Probe(self.context)
        self.spinner.add(self.probe.node)
        self.recorder = SyncRecorder(self.channel)

        def services_ready(names: list[str], timeout: float) -> None:
            clients = [self.probe.node.create_client(Trigger, f'{NAMESPACE}/{n}')
                       for n in names]
            try:
                if not self.wait(lambda: all(c.service_is_ready() for c in clients), timeout,
                                 0.05):
                    raise SystemRunError(f'services {names} not up within {timeout} s')
            finally:
                for c in clients:
                    self.probe.node.destroy_client(c)
        services_ready(['drive_sim/power_cycle_motor1', 'enable', 'clear_fault'], 30.0)
        # The bridge last, as start_system does (its SYNC thread would be starved by the
        # start-up of the others).
        self.processes.start_node('can_bridge')
        services_ready(['can_bridge/enable', 'can_bridge/recover'], 30.0)
        if not self.wait(lambda: self.client.latest_joints() is not None
                         and all(math.isfinite(v) for v in self.client.latest_joints()),
                         15.0, 0.02):
            raise SystemRunError('no joint_states from the bridge')
        if not self.wait(lambda: np.all(np.isfinite(self.probe.latest_truth()[0])), 10.0):
            raise SystemRunError('no ground truth from drive_sim')
        if not self.wait(lambda: bool(self.client.pointing_log), 20.0, 0.02):
            raise SystemRunError('the controller does not hear the bridge')
        if not self.wait(lambda: self.probe.latest_fault() is not None
                         and self.probe.workspaces, 15.0, 0.02):
            raise SystemRunError('no latched fault/workspace from the fault monitor')

        def matched() -> bool:
            node = self.probe.node
            subs = {i.node_name for i in node.get_subscriptions_info_by_topic(
                f'{NAMESPACE}/command/base_angles')}
            trajectory = {i.node_name for i in node.get_subscriptions_info_by_topic(
                f'{NAMESPACE}/joint_trajectory')}
            publishers = {i.node_name for i in node.get_publishers_info_by_topic(
                f'{NAMESPACE}/joint_trajectory')}
            return 'controller' in subs and 'can_bridge' in trajectory and \
                'controller' in publishers
        if not self.wait(matched, 15.0, 0.05):
            raise SystemRunError('command topics did not match')
        ok, message = self.call('can_bridge/enable', timeout=10.0, attempts=3)
        if not ok:
            raise SystemRunError(f'can_bridge/enable: {message}')
        ok, message = self.call('enable', attempts=3)
        if not ok:
            raise SystemRunError(f'controller enable: {message}')
        self.nominal_width = self.probe.workspaces[-1][1]
        log(f'system up: drives and controller enabled; nominal workspace {self.nominal_width} '
            'points')

    # ------------------------------------------------------------------ recovery
    def recover(self, why: str) -> bool:
        """Call recover + clear_fault until ``fault`` is OK; False when it did not come back."""
        for attempt in range(3):
            self.call('can_bridge/recover', timeout=10.0, attempts=2)
            self.wait(self.probe.fault_ok, 3.0, 0.02)
            self.call('clear_fault')
            if self.wait(self.probe.fault_ok, 2.0, 0.02):
                self.wait(self.probe.still, 2.0, 0.02)   # the hold settles; not required
                time.sleep(0.2)
                return True
            time.sleep(0.3)
        self.note_event({'kind': 'not recovered', 'why': why,
                         'fault': self.probe.latest_fault()[2]
                         if self.probe.latest_fault() else None})
        return False

    def note_event(self, event: dict[str, Any]) -> None:
        event.setdefault('time', time.strftime('%H:%M:%S'))
        self.events.append(event)
        log('EVENT ' + json.dumps(event, default=str)[:600])

    # ------------------------------------------------------------------ one slew
    def slew(self, target: np.ndarray, stall: float = 0.0, tag: str = '') -> dict[str, Any]:
        """Command ``target`` through the controller; optionally SIGSTOP the bridge for
        ``stall`` s mid-slew. Returns what happened."""
        start, _ = self.probe.latest_truth()
        fault_mark = time.monotonic()
        self.client.command('base_angles', target)
        try:
            status = self.client.wait_status(timeout=5.0)
        except RuntimeError:
            return {'result': 'no answer', 'stall_window': None}
        if status.get('result') != 'accepted':
            return {'result': 'rejected', 'reason': status.get('reason', ''),
                    'mode': status.get('mode', ''), 'fault_ok': self.probe.fault_ok(),
                    'stall_window': None}
        duration = float(status.get('duration', '2'))
        window = None
        if stall > 0:
            step = np.max(np.abs(target - start))
            moved = self.wait(lambda: np.max(np.abs(self.probe.latest_truth()[0] - start))
                              > min(0.3 * step, 0.15), 3.0, 0.002)
            if moved:
                window = self.processes.stall('can_bridge', stall)

        def arrived_or_held() -> bool:
            position, _ = self.probe.latest_truth()
            if np.allclose(position, target, atol=1e-3) and self.probe.still(0.1):
                return True
            latest = self.probe.latest_fault()
            return latest is not None and latest[1] != 0 and latest[0] >= fault_mark \
                and self.probe.still(0.3)
        self.wait(arrived_or_held, duration + 5.0 + stall, 0.01)
        position, _ = self.probe.latest_truth()
        return {'result': 'accepted', 'duration': duration, 'stall_window': window,
                'arrived': bool(np.allclose(position, target, atol=1e-3)),
                'error': float(np.max(np.abs(position - target)))}

    # ------------------------------------------------------------------ phase 1
    def phase_false_stuck(self) -> dict[str, Any]:
        args = self.args
        log(f'phase 1: {args.slews} random full-range slews, {args.hogs} CPU-bound processes '
            f'beside the nodes, {args.stalls} bridge stalls of {args.stall_time} s mid-slew')
        self.processes.start_hogs(args.hogs)
        stall_at = set(np.linspace(0, args.slews - 1, args.stalls).round().astype(int).tolist()
                       ) if args.stalls else set()
        began_mono, began = time.monotonic(), time.time()
        workspaces_before = len(self.probe.workspaces)
        result = {'slews': 0, 'stalls': 0, 'arrived': 0, 'not_arrived': 0,
                  'refused_expected': 0, 'refused_unexpected': 0, 'refusal_reasons': {},
                  'recoveries': 0, 'not_recovered': 0}
        stall_windows: list[tuple[float, float]] = []
        slew_starts: list[tuple[float, int, bool]] = []   # monotonic start, index, stalled
        try:
            for k in range(args.slews):
                if self.out_of_time():
                    log('phase 1: out of time (--max-minutes): stopping early')
                    break
                self.check_alive()
                start, _ = self.probe.latest_truth()
                stall = args.stall_time if k in stall_at else 0.0
                target = self.draw_target(start, min_step=1.0 if stall else 0.3)
                if target is None:
                    continue
                began_slew = time.monotonic()
                outcome = self.slew(target, stall)
                result['slews'] += 1
                stalled = bool(outcome['stall_window'])
                slew_starts.append((began_slew, k, stalled))
                if stalled:
                    result['stalls'] += 1
                    stall_windows.append(outcome['stall_window'])
                if outcome['result'] == 'accepted':
                    result['arrived' if outcome['arrived'] else 'not_arrived'] += 1
                else:
                    reason = outcome.get('reason', outcome['result'])
                    expected = ('drive fault' in reason and not outcome.get('fault_ok', True))
                    result['refused_expected' if expected else 'refused_unexpected'] += 1
                    short = re.sub(r'[-0-9.]+', '#', reason)[:90]
                    result['refusal_reasons'][short] = result['refusal_reasons'].get(short, 0) + 1
                    if not expected:
                        self.note_event({'kind': 'unexpected refusal', 'slew': k,
                                         'target': target.tolist(), 'reason': reason,
                                         'mode': outcome.get('mode')})
                time.sleep(0.05)
                bad = [f for f in self.probe.faults_since(began_slew) if f[1] != 0]
                if bad or (outcome['result'] == 'accepted' and not outcome['arrived']):
                    stuck = [f for f in bad if _is_stuck(f[2])]
                    event = {'kind': 'STUCK REPORT (no blockage injected)' if stuck
                             else 'drive fault' if bad else 'slew did not arrive',
                             'slew': k, 'seed': args.seed, 'stall': stalled,
                             'start': start.round(4).tolist(), 'target': target.round(4).tolist(),
                             'error': outcome.get('error'),
                             'reports': [{'dt': round(t - began_slew, 3),
                                          'class': v.get('fault_class'),
                                          'stuck': v.get('stuck_motors'),
                                          'faulted': v.get('faulted_motors'),
                                          'why': (v.get('cause') or v.get('drive_faults', ''))[:160]}
                                         for t, _, v, _ in bad]}
                    if stuck:
                        tag = f'stuck-slew{k:03d}'
                        event['evidence'] = str(self.out / tag)
                        time.sleep(0.5)
                        self._saved_stuck += 1
                        self._save_logs(tag, self.probe.feedback_window(
                            stuck[0][0] - 2.0, stuck[0][0] + 0.5),
                            copy_logs=self._saved_stuck <= 5)
                    self.note_event(event)
                    result['recoveries'] += 1
                    if not self.recover(f'phase 1 slew {k}'):
                        result['not_recovered'] += 1
                time.sleep(float(self.rng.uniform(0.0, 0.2)))
                if (k + 1) % max(1, args.slews // 10) == 0:
                    log(f'phase 1: {k + 1}/{args.slews} slews ({result["stalls"]} stalls), '
                        f'{self._fault_summary(began_mono)}')
        finally:
            self.processes.stop_hogs()
        time.sleep(1.0)   # longer than any monitor time-out: a late false alarm shows too
        faults = self.probe.faults_since(began_mono)

        def on_stall_slew(t: float) -> bool:
            owner = [s for s in slew_starts if s[0] <= t]
            return bool(owner) and owner[-1][2]
        result.update(self._classify_faults(faults))
        for label, mine in (('during stall slews', [f for f in faults if on_stall_slew(f[0])]),
                            ('during other slews', [f for f in faults
                                                    if not on_stall_slew(f[0])])):
            c = self._classify_faults(mine)
            result[f'stuck_reports {label}'] = c['stuck_reports']
            result[f'drive_fault_reports {label}'] = c['drive_fault_reports']
        result['workspace_changes'] = len(self.probe.workspaces) - workspaces_before
        result['seconds'] = time.monotonic() - began_mono
        gaps = self.recorder.gaps(began, time.time(),
                                  exclude=[(a - 0.02, b + 0.02) for a, b in stall_windows])
        result['sync_max_gap_periods_outside_stalls'] = \
            float(gaps.max() / SYNC_PERIOD) if gaps.size else math.nan
        result['sync_gaps_over_3_periods_outside_stalls'] = int(np.sum(gaps > 3 * SYNC_PERIOD))
        result['sync_intervals'] = int(gaps.size)
        bus = self.probe.bus_values()
        result['bridge missed SYNCs (total so far)'] = bus.get('missed SYNCs')
        return result

    def _fault_summary(self, since: float) -> str:
        c = self._classify_faults(self.probe.faults_since(since))
        return (f'stuck reports {c["stuck_reports"]}, other fault reports '
                f'{c["drive_fault_reports"]}')

    @staticmethod
    def _classify_faults(faults) -> dict[str, Any]:
        stuck = [f for f in faults if f[1] != 0 and _is_stuck(f[2])]
        drive = [f for f in faults if f[1] != 0 and f not in stuck]
        classes: dict[str, int] = {}
        for _, _, values, _ in drive:
            key = values.get('fault_class') or '?'
            for part in values.get('drive_faults', '').split('; '):
                code = re.search(r'0x[0-9A-Fa-f]{4}', part)
                if code:
                    key += f' {code.group(0)}'
                    break
            classes[key] = classes.get(key, 0) + 1
        return {'stuck_reports': len(stuck), 'drive_fault_reports': len(drive),
                'drive_fault_classes': classes,
                'stuck_causes': sorted({f[2].get('cause', '')[:120] for f in stuck})}

    # ------------------------------------------------------------------ phase 2
    def phase_unreported(self) -> dict[str, Any]:
        args = self.args
        kinds = [('reboot', 'heartbeat', 'emcy')[k % 3] for k in range(args.faults)]
        self.rng.shuffle(kinds)
        log(f'phase 2: {args.faults} injected faults mid-slew ({kinds.count("reboot")} quick '
            f'reboots, {kinds.count("heartbeat")} heartbeat losses, {kinds.count("emcy")} '
            'EMCYs)' + (f', {args.hogs} CPU-bound processes beside' if args.load_all else ''))
        if args.load_all:
            self.processes.start_hogs(args.hogs)
        records: list[dict[str, Any]] = []
        began = time.monotonic()
        workspaces_before = len(self.probe.workspaces)
        try:
            for k, kind in enumerate(kinds):
                if self.out_of_time():
                    log('phase 2: out of time (--max-minutes): stopping early')
                    break
                self.check_alive()
                records.append(self._inject_one(k, kind))
                if (k + 1) % max(1, args.faults // 10) == 0:
                    reported = sum(r['reported'] for r in records)
                    log(f'phase 2: {k + 1}/{args.faults} events, {reported} reported')
        finally:
            self.processes.stop_hogs()
        skipped = sum(r['skipped'] for r in records)
        records = [r for r in records if not r['skipped']]
        emcys = [r for r in records if 'recover_alone_cleared' in r]
        latencies = [r['latency'] for r in records if r['reported']]
        by_kind = {}
        for kind in ('reboot', 'heartbeat', 'emcy'):
            mine = [r for r in records if r['kind'] == kind]
            lat = [r['latency'] for r in mine if r['reported']]
            by_kind[kind] = {'events': len(mine), 'reported': sum(r['reported'] for r in mine),
                             'p50_ms': _pct(lat, 50), 'p99_ms': _pct(lat, 99),
                             'max_ms': 1e3 * max(lat) if lat else math.nan}
        controller = [r['controller_latency'] for r in records
                      if r['controller_latency'] is not None]
        return {
            'skipped (system not healthy before)': skipped,
            'emcy cleared by recover alone': f'{sum(r["recover_alone_cleared"] for r in emcys)}'
                                             f'/{len(emcys)}',
            'events': len(records), 'reported': sum(r['reported'] for r in records),
            'unreported': [r for r in records if not r['reported']],
            'reported_as_stuck': sum(r['as_stuck'] for r in records),
            'latency_p50_ms': _pct(latencies, 50), 'latency_p99_ms': _pct(latencies, 99),
            'latency_max_ms': 1e3 * max(latencies) if latencies else math.nan,
            'controller_fault_mode': len(controller),
            'controller_latency_p50_ms': _pct(controller, 50),
            'controller_latency_p99_ms': _pct(controller, 99),
            'controller_refused': sum(r['refused'] is True for r in records),
            'controller_accepted_while_faulted': sum(r['refused'] is False for r in records),
            'not_recovered': sum(not r['recovered'] for r in records),
            'workspace_changes': len(self.probe.workspaces) - workspaces_before,
            'by_kind': by_kind, 'classes': _count(r['fault_class'] for r in records),
            'seconds': time.monotonic() - began,
        }

    def _inject_one(self, index: int, kind: str) -> dict[str, Any]:
        motor = int(self.rng.integers(1, 4))
        record: dict[str, Any] = {'index': index, 'kind': kind, 'motor': motor,
                                  'reported': False, 'as_stuck': False, 'latency': None,
                                  'controller_latency': None, 'refused': None,
                                  'recovered': True, 'fault_class': None, 'skipped': False}
        # Only a healthy system can show whether this event is reported.
        if not self.probe.fault_ok() and not self.recover(f'before phase 2 event {index}'):
            record['skipped'] = True
            record['fault_before'] = (self.probe.latest_fault() or (0, 0, {}, ''))[2]
            self.note_event({'kind': 'phase 2 event skipped: system not healthy',
                             'index': index, 'fault': record['fault_before']})
            return record
        if kind == 'reboot':
            off = float(self.rng.uniform(0.1, 0.25))
            record['off_time'] = off
            self.set_params(fault__power_off_time=off)
        elif kind == 'emcy':
            record['code'] = f'0x{EMCY_CODES[int(self.rng.integers(len(EMCY_CODES)))]:04X}'
        start, _ = self.probe.latest_truth()
        target = self.draw_target(start, min_step=1.0)
        mid_slew = False
        if target is not None:
            self.client.command('base_angles', target)
            try:
                status = self.client.wait_status(timeout=5.0)
            except RuntimeError:
                status = {'result': 'no answer'}
            if status.get('result') == 'accepted':
                mid_slew = self.wait(lambda: np.max(np.abs(self.probe.latest_truth()[0] - start))
                                     > 0.15, 3.0, 0.002)
            else:
                record['slew_refused'] = status.get('reason', status.get('result'))
        record['mid_slew'] = mid_slew
        status_mark = len(self.client.statuses)
        injected = time.monotonic()
        if kind == 'reboot':
            ok, message = self.call(f'drive_sim/power_cycle_motor{motor}')
            if not ok:
                raise SystemRunError(f'power_cycle_motor{motor}: {message}')
        elif kind == 'heartbeat':
            loss = [False] * 3
            loss[motor - 1] = True
            self.set_params(fault__heartbeat_loss=loss)
        else:
            codes = [-1] * 3
            codes[motor - 1] = int(record['code'], 16)
            self.set_params(fault__emcy_code=codes)
        record['request_ms'] = 1e3 * (time.monotonic() - injected)

        def reported() -> tuple[float, dict[str, str]] | None:
            for t, lvl, values, _ in self.probe.faults_since(injected):
                motors = set(values.get('faulted_motors', '').split(',')) | \
                    set(values.get('stuck_motors', '').split(','))
                if lvl != 0 and str(motor) in motors:
                    return t, values
            return None
        self.wait(lambda: reported() is not None, self.args.report_timeout, 0.002)
        found = reported()
        if found is not None:
            t, values = found
            record.update(reported=True, latency=t - injected,
                          fault_class=values.get('fault_class'),
                          as_stuck=bool(values.get('stuck_motors')),
                          drive_faults=values.get('drive_faults', '')[:200])

            def controller_holds() -> bool:
                return any(values_of(s).get('mode') == 'fault'
                           for _, s in self.client.statuses[status_mark:])
            if self.wait(controller_holds, 3.0, 0.002):
                t_ctrl = next(t for t, s in self.client.statuses[status_mark:]
                              if values_of(s).get('mode') == 'fault')
                record['controller_latency'] = t_ctrl - injected
            # The controller must refuse a command now (one that would not move anything).
            here, _ = self.probe.latest_truth()
            self.client.command('base_angles', np.clip(here, MOTOR_LOWER + 0.01,
                                                       MOTOR_UPPER - 0.01))
            try:
                answer = self.client.wait_status(timeout=3.0)
                record['refused'] = answer.get('result') == 'rejected'
                record['refusal'] = answer.get('reason', '')[:160]
            except RuntimeError:
                record['refused'] = None
        else:
            record['fault_at_timeout'] = self.probe.latest_fault()[2] \
                if self.probe.latest_fault() else None
            record['drives_at_timeout'] = {
                m: {k: v.get(k) for k in ('CiA 402 state', 'dropped out', 'last EMCY',
                                          'heartbeat age (s)', 'boot', 'level')}
                for m, v in self.probe.drive_values().items()}
            record['log_tails'] = {n: self.processes.tail(n, 40)
                                   for n in ('can_bridge', 'fault_monitor', 'drive_sim')}
            self.note_event({'kind': 'UNREPORTED FAULT', 'seed': self.args.seed,
                             **{k: v for k, v in record.items() if k != 'log_tails'}})
            self._save_logs(f'unreported-{index:03d}-{kind}-motor{motor}')
        # End the injection, then recover.
        if kind == 'heartbeat':
            self.set_params(fault__heartbeat_loss=[False] * 3)
        elif kind == 'emcy':
            self.set_params(fault__emcy_code=[-1] * 3)
            # The documented remedy first: recover alone (the drive did not fault, it only
            # reported the error). Then the drive's own "error reset" EMCY 0x0000, as a
            # CiA 301 drive sends when its error condition is gone.
            time.sleep(0.3)
            self.call('can_bridge/recover', timeout=10.0, attempts=2)
            record['recover_alone_cleared'] = self.wait(self.probe.fault_ok, 2.0, 0.02)
            if not record['recover_alone_cleared']:
                codes = [-1] * 3
                codes[motor - 1] = 0
                self.set_params(fault__emcy_code=codes)
                self.set_params(fault__emcy_code=[-1] * 3)
        elif kind == 'reboot':
            time.sleep(max(0.0, record['off_time'] + 0.3 - (time.monotonic() - injected)))
        time.sleep(0.3)
        record['recovered'] = self.recover(f'phase 2 event {index} ({kind} motor {motor})')
        return record

    def _save_logs(self, tag: str, feedback: dict[str, list] | None = None,
                   copy_logs: bool = True) -> None:
        """The node logs so far (a copy) and the feedback around an event, in out/tag."""
        folder = self.out / tag
        folder.mkdir(exist_ok=True)
        if feedback is not None:
            (folder / 'feedback.json').write_text(json.dumps(feedback, indent=0))
        if not copy_logs:
            return
        for name in MODULES:
            process = self.processes.nodes.get(name)
            if process is not None:
                try:
                    (folder / f'{name}.log').write_text(process.log_path.read_text(
                        errors='replace'))
                except OSError:
                    pass

    # ------------------------------------------------------------------ phase 3
    def phase_sync(self) -> dict[str, Any]:
        args = self.args
        log(f'phase 3: SYNC gaps: quiet baseline, worst messages x{args.message_repeats}, '
            f'a {args.flood_rate:g} datagrams/s garbage flood for {args.flood_seconds:g} s'
            + (f', {args.hogs} CPU-bound processes beside' if args.load_all else ''))
        if args.load_all:
            self.processes.start_hogs(args.hogs)
        try:
            return self._phase_sync()
        finally:
            self.processes.stop_hogs()

    def _window(self, t0: float, t1: float, faults_from: float) -> dict[str, Any]:
        gaps = self.recorder.gaps(t0, t1)
        faults = [f for f in self.probe.faults_since(faults_from) if f[1] != 0]
        return {'max_gap_periods': float(gaps.max() / SYNC_PERIOD) if gaps.size else math.nan,
                'gaps_over_3': int(np.sum(gaps > 3 * SYNC_PERIOD)), 'intervals': int(gaps.size),
                'fault_reports': len(faults),
                'fault_classes': sorted({f[2].get('fault_class', '') for f in faults})}

    def _phase_sync(self) -> dict[str, Any]:
        from trajectory_msgs.msg import JointTrajectory
        from sensor_msgs.msg import JointState
        from canfield_ros.ros.qos import COMMAND_QOS, TRAJECTORY_QOS

        args = self.args
        results: dict[str, Any] = {}
        home = np.array([2.0, 2.0, 2.0])
        self.slew(home)
        bus0 = self.probe.bus_values()
        # Quiet baseline: holding, nothing published.
        t0 = time.time()
        mark = time.monotonic()
        time.sleep(args.baseline_seconds)
        results['baseline (holding, nothing published)'] = self._window(t0, time.time(), mark)

        log('phase 3: serializing the messages in a subprocess')
        files = self._make_messages()
        trajectory_pub = self.client.create_publisher(JointTrajectory, 'joint_trajectory',
                                                      TRAJECTORY_QOS)
        bridge_command_pub = self.client.create_publisher(JointState, 'joint_command',
                                                          TRAJECTORY_QOS)
        controller_pub = self.client.create_publisher(JointState, 'command/base_angles',
                                                      COMMAND_QOS)
        self.wait(lambda: trajectory_pub.get_subscription_count() > 0
                  and bridge_command_pub.get_subscription_count() > 0
                  and controller_pub.get_subscription_count() > 0, 10.0, 0.05)
        plan = [
            ('JointTrajectory 10^5 points -> bridge joint_trajectory', trajectory_pub,
             ['huge_trajectory'], 1.5),
            ('JointState 10^5 values -> bridge joint_command', bridge_command_pub,
             ['huge_joint_state'], 1.5),
            ('JointState 10^5 values -> controller command/base_angles', controller_pub,
             ['huge_joint_state'], 1.5),
            ('JointTrajectory 5000 points (largest accepted) -> bridge', trajectory_pub,
             ['max_trajectory_out', 'max_trajectory_back'], 5.6),
        ]
        for name, publisher, keys, wait in plan:
            sizes = {key: len(files[key]) for key in keys}
            windows = []
            rejected_before = int(self.probe.bus_values().get('rejected commands', '0') or 0)
            for r in range(args.message_repeats):
                if self.out_of_time():
                    break
                for key in keys:
                    self.check_alive()
                    mark = time.monotonic()
                    t0 = time.time()
                    publisher.publish(files[key])
                    time.sleep(wait)
                    windows.append(self._window(t0 - 0.05, time.time(), mark))
            time.sleep(0.3)
            rejected = int(self.probe.bus_values().get('rejected commands', '0') or 0) \
                - rejected_before
            results[name] = {
                'messages': len(windows), 'bytes': max(sizes.values()),
                'max_gap_periods': max((w['max_gap_periods'] for w in windows), default=math.nan),
                'gaps_over_3': sum(w['gaps_over_3'] for w in windows),
                'intervals': sum(w['intervals'] for w in windows),
                'fault_reports': sum(w['fault_reports'] for w in windows),
                'fault_classes': sorted({c for w in windows for c in w['fault_classes']}),
                'bridge_rejected_commands': rejected}
            log(f'phase 3: {name}: {results[name]}')
            if results[name]['fault_reports'] and not self.recover(name):
                break
        # The garbage flood while the joint slews (through the controller).
        if not self.probe.fault_ok():
            self.recover('before the flood')
        from canfield_ros.fieldbus.can_bus import UDP_MULTICAST_PORT, multicast_group_for
        group = multicast_group_for(self.channel)
        flood_code = (
            'import socket, sys, time\n'
            'group, port, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), '
            'float(sys.argv[4])\n'
            's = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)\n'
            's.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)\n'
            's.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)\n'
            'start = time.monotonic(); sent = 0\n'
            'while time.monotonic() - start < seconds:\n'
            '    due = int((time.monotonic() - start) * rate)\n'
            '    while sent < due:\n'
            "        s.sendto(b'\\xc1 not a frame', (group, port)); sent += 1\n"
            '    time.sleep(0.002)\n'
            "print(f'sent {sent} datagrams in {time.monotonic() - start:.3f} s', flush=True)\n")
        bus_before = self.probe.bus_values()
        drops_before = self.recorder.drops() or 0
        mark = time.monotonic()
        t0 = time.time()
        flood = self.processes.start_helper('flood', [
            sys.executable, '-c', flood_code, group, str(UDP_MULTICAST_PORT),
            str(args.flood_rate), str(args.flood_seconds)])
        slews = 0
        arrived = 0
        while flood.poll() is None and time.monotonic() - mark < args.flood_seconds + 10:
            start, _ = self.probe.latest_truth()
            target = self.draw_target(start, min_step=0.5)
            if target is None:
                continue
            outcome = self.slew(target)
            slews += 1
            arrived += bool(outcome.get('arrived'))
            if not self.probe.fault_ok():
                break
        flood.wait(timeout=15)
        t1 = time.time()
        time.sleep(0.5)
        bus_after = self.probe.bus_values()
        sent = self.processes.tail('flood', 1)
        self.processes.helpers.pop('flood', None)
        window = self._window(t0, t1, mark)

        def delta(key: str) -> int | None:
            try:
                return int(bus_after[key]) - int(bus_before[key])
            except (KeyError, ValueError):
                return None
        window.update({
            'flood': sent.strip(), 'slews_during_flood': slews, 'arrived': arrived,
            'bridge_bad_frames_counted': delta('bad frames'),
            'bridge_receive_errors': delta('receive errors'),
            'bridge_bus_state': bus_after.get('state'),
            'recorder_kernel_drops': (self.recorder.drops() or 0) - drops_before})
        results[f'garbage flood {args.flood_rate:g}/s while slewing'] = window
        log(f'phase 3: flood: {window}')
        bus1 = self.probe.bus_values()
        try:
            results['bridge missed SYNCs (its own count, whole phase)'] = \
                int(bus1['missed SYNCs']) - int(bus0['missed SYNCs'])
        except (KeyError, ValueError):
            pass
        return results

    def _make_messages(self) -> dict[str, bytes]:
        """The worst messages, serialized in a subprocess (its GIL, not ours)."""
        folder = self.out / 'messages'
        folder.mkdir(exist_ok=True)
        code = (
            'import sys\n'
            'from pathlib import Path\n'
            'from rclpy.serialization import serialize_message\n'
            'from builtin_interfaces.msg import Duration\n'
            'from sensor_msgs.msg import JointState\n'
            'from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint\n'
            'out = Path(sys.argv[1])\n'
            "names = ['theta1', 'theta2', 'theta3']\n"
            'def duration(ms):\n'
            '    return Duration(sec=ms // 1000, nanosec=(ms % 1000) * 10**6)\n'
            # As test_can_bridge's 10^5-point trajectory: every point 1e300 rad/s.
            'm = JointTrajectory(joint_names=names)\n'
            'm.points = [JointTrajectoryPoint(positions=[2.0, 2.0, 2.0], velocities=[1e300] * 3,\n'
            '            time_from_start=Duration(sec=k // 100, nanosec=(k % 100) * 10**7))\n'
            '            for k in range(1, 100001)]\n'
            "(out / 'huge_trajectory').write_bytes(serialize_message(m))\n"
            "j = JointState(name=names, position=[2.0] * 100000, velocity=[0.0] * 100000)\n"
            "(out / 'huge_joint_state').write_bytes(serialize_message(j))\n"
            # The largest accepted: 5000 points, 1 ms apart, 0.6 rad at 0.12 rad/s.
            'for key, a, b in ((\'max_trajectory_out\', 2.0, 2.6), '
            '(\'max_trajectory_back\', 2.6, 2.0)):\n'
            '    v = (b - a) / 5.0\n'
            '    t = JointTrajectory(joint_names=names)\n'
            '    t.points = [JointTrajectoryPoint(positions=[a + v * k / 1000] * 3,\n'
            '                velocities=[v] * 3, accelerations=[0.0] * 3,\n'
            '                time_from_start=duration(k)) for k in range(1, 5001)]\n'
            '    (out / key).write_bytes(serialize_message(t))\n')
        subprocess.run([sys.executable, '-c', code, str(folder)], check=True, timeout=300,
                       cwd=REPO)
        return {p.name: p.read_bytes() for p in folder.iterdir()}

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        try:
            self.processes.stop_all()
        finally:
            if self.recorder is not None:
                self.recorder.close()
            self.spinner.shutdown()
            self.context.try_shutdown()


class SystemRunError(RuntimeError):
    """The soak could not run (a node died or never came up)."""


def _is_stuck(values: dict[str, str]) -> bool:
    """A ``fault`` status that reports a stuck motor (fault_monitor.py's keys)."""
    return values.get('fault_class') == 'stuck' or bool(values.get('stuck_motors'))


def _pct(values, q: float) -> float:
    return float(1e3 * np.percentile(values, q)) if len(values) else math.nan


def _count(items) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[str(item)] = counts.get(str(item), 0) + 1
    return counts


# ======================================================================================
# Phase 4: the fault monitor benchmark as it is
# ======================================================================================
def run_fault_monitor_bench(args: argparse.Namespace, processes: Processes | None,
                            out: Path) -> dict[str, Any]:
    command = [sys.executable, str(REPO / 'scripts' / 'bench_fault_monitor.py')]
    command += args.bench_args.split() if args.bench_args else []
    log(f'phase 4: {" ".join(command[1:])}')
    path = out / 'bench_fault_monitor.txt'
    began = time.monotonic()
    process = start_logged_process(command, path, env={'ROS_LOG_DIR': str(out / 'ros_log')},
                                   own_group=True)
    try:
        process.wait(timeout=args.bench_timeout)
    except subprocess.TimeoutExpired:
        log('phase 4: the benchmark ran out of time; stopped')
    finally:
        stop_process(process, grace=10.0)
    text = path.read_text(errors='replace')
    result: dict[str, Any] = {'exit': process.returncode, 'seconds': time.monotonic() - began,
                              'output': str(path)}
    for line in text.splitlines():
        match = re.match(r'detection by the monitor after onset, all\s+(\d+)\s+([\d.]+)\s+'
                         r'([\d.]+)\s+([\d.]+)', line)
        if match:
            result.update(stalls=int(match.group(1)), p50_ms=float(match.group(2)),
                          p99_ms=float(match.group(3)), max_ms=float(match.group(4)))
        if line.startswith(('stalls not detected', 'false alarms', 'targets:',
                            'fault received by a subscriber')):
            result.setdefault('lines', []).append(line.strip())
    return result


# ======================================================================================
# Report
# ======================================================================================
def print_report(args, figures: dict[str, Any], out: Path) -> None:
    print('\n' + '=' * 88)
    print(f'canfield_ros reliability soak (issue 11) -- {figures["started"]}, git '
          f'{figures["git"]}, seed {args.seed}')
    print(f'each node its own process on udp_multicast; 2-core machine shared; out: {out}')
    if figures.get('modified'):
        print(f'uncommitted changes in the tree the nodes ran from: {figures["modified"]}')
    loads = {k: v for k, v in figures.items() if k.startswith('load')}
    if loads:
        print('machine load average (1 min) at the start / end of each phase: ' + ', '.join(
            f'{k[-1]}: {v[0][0]:.1f} / {v[1][0]:.1f}' for k, v in sorted(loads.items()))
            + ' (2 cores; other engineers\' jobs included)')
    p1 = figures.get('phase1')
    if p1:
        print(f'\n1. False stuck reports ({p1["slews"]} random full-range slews through the '
              f'controller, {args.hogs} CPU-bound processes beside, {p1["stalls"]} bridge '
              f'SIGSTOPs of {args.stall_time} s mid-slew; {p1["seconds"]:.0f} s)')
        print(f'   stuck reports (fault_class stuck / stuck_motors): {p1["stuck_reports"]}'
              '   [target 0]')
        if p1['stuck_causes']:
            print(f'     causes: {p1["stuck_causes"]}')
        print(f'     on stall slews {p1["stuck_reports during stall slews"]}, on the others '
              f'{p1["stuck_reports during other slews"]}')
        print(f'   other fault reports (drive faults, real: the drives did fault): '
              f'{p1["drive_fault_reports"]} {p1["drive_fault_classes"] or ""}; on stall slews '
              f'{p1["drive_fault_reports during stall slews"]}, on the others '
              f'{p1["drive_fault_reports during other slews"]}')
        print(f'   workspace changes: {p1["workspace_changes"]}')
        print(f'   controller refusals: unexpected {p1["refused_unexpected"]}, while holding on a '
              f'reported drive fault {p1["refused_expected"]} {p1["refusal_reasons"] or ""}')
        print(f'   slews arrived {p1["arrived"]}, not arrived {p1["not_arrived"]}; recoveries '
              f'{p1["recoveries"]} (failed {p1["not_recovered"]})')
        print(f'   SYNC outside the stall windows: largest interval '
              f'{p1["sync_max_gap_periods_outside_stalls"]:.2f} periods, '
              f'{p1["sync_gaps_over_3_periods_outside_stalls"]} intervals > 3 periods of '
              f'{p1["sync_intervals"]}')
    p2 = figures.get('phase2')
    if p2:
        print(f'\n2. Unreported faults ({p2["events"]} events injected mid-slew'
              + (f', {args.hogs} CPU-bound processes beside' if args.load_all else '')
              + f'; {p2["seconds"]:.0f} s)')
        print(f'   reported by fault: {p2["reported"]}/{p2["events"]}   [target all]; '
              f'reported as a stuck motor: {p2["reported_as_stuck"]}; classes {p2["classes"]}')
        print(f'   detection latency (injection request -> fault received): p50 '
              f'{p2["latency_p50_ms"]:.0f} ms, p99 {p2["latency_p99_ms"]:.0f} ms, max '
              f'{p2["latency_max_ms"]:.0f} ms')
        for kind, k in p2['by_kind'].items():
            print(f'     {kind:9s}: {k["reported"]}/{k["events"]} reported, p50 {k["p50_ms"]:.0f} '
                  f'ms, p99 {k["p99_ms"]:.0f} ms, max {k["max_ms"]:.0f} ms')
        print(f'   controller in fault mode: {p2["controller_fault_mode"]}/{p2["reported"]} '
              f'(p50 {p2["controller_latency_p50_ms"]:.0f} ms, p99 '
              f'{p2["controller_latency_p99_ms"]:.0f} ms after injection); refused the next '
              f'command {p2["controller_refused"]}, accepted it {p2["controller_accepted_while_faulted"]}')
        print(f'   not recovered: {p2["not_recovered"]}; workspace changes: '
              f'{p2["workspace_changes"]}; skipped (system not healthy before): '
              f'{p2["skipped (system not healthy before)"]}; EMCY-only faults cleared by '
              f'can_bridge/recover alone: {p2["emcy cleared by recover alone"]} (else the '
              "drive's EMCY 0x0000 cleared them)")
        for record in p2['unreported']:
            print(f'   UNREPORTED: event {record["index"]} {record["kind"]} motor '
                  f'{record["motor"]} {record.get("code", "")} off {record.get("off_time", "")}'
                  f' mid-slew {record["mid_slew"]}: fault at time-out '
                  f'{record.get("fault_at_timeout")}')
    p3 = figures.get('phase3')
    if p3:
        print('\n3. SYNC period (recorder bus in this process, kernel time stamps; period '
              f'{SYNC_PERIOD * 1e3:g} ms; target: no interval > 3 periods)'
              + (f', {args.hogs} CPU-bound processes beside' if args.load_all else ''))
        for name, w in p3.items():
            if not isinstance(w, dict):
                print(f'   {name}: {w}')
                continue
            extra = {k: v for k, v in w.items() if k not in (
                'max_gap_periods', 'gaps_over_3', 'intervals')}
            share = 100.0 * w['gaps_over_3'] / max(w['intervals'], 1)
            print(f'   {name}: largest interval {w["max_gap_periods"]:.2f} periods, '
                  f'{w["gaps_over_3"]} > 3 periods of {w["intervals"]} ({share:.1f} %); {extra}')
    p4 = figures.get('phase4')
    if p4:
        print(f'\n4. scripts/bench_fault_monitor.py {args.bench_args} (exit {p4["exit"]}, '
              f'{p4["seconds"]:.0f} s): detection latency p50 {p4.get("p50_ms", math.nan)} ms, '
              f'p99 {p4.get("p99_ms", math.nan)} ms, max {p4.get("max_ms", math.nan)} ms over '
              f'{p4.get("stalls", "?")} stalls   [target p99 <= 50 ms]')
        for line in p4.get('lines', []):
            print(f'   {line}')
    if figures.get('events'):
        print(f'\nevents ({len(figures["events"])}) in {out / "figures.json"}')
    if figures.get('error'):
        print(f'\nTHE SOAK COULD NOT COMPLETE: {figures["error"]}')
    print('=' * 88)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--slews', type=int, default=300, help='phase 1 slews (300)')
    parser.add_argument('--stalls', type=int, default=20,
                        help='phase 1 slews with a bridge SIGSTOP mid-slew (20)')
    parser.add_argument('--stall-time', type=float, default=0.3, help='SIGSTOP length [s]')
    parser.add_argument('--hogs', type=int, default=2, help='CPU-bound processes (2)')
    parser.add_argument('--faults', type=int, default=50, help='phase 2 injected events (50)')
    parser.add_argument('--report-timeout', type=float, default=10.0,
                        help='phase 2: longest wait for a fault report [s]')
    parser.add_argument('--message-repeats', type=int, default=5,
                        help='phase 3: publications of each worst message (5)')
    parser.add_argument('--baseline-seconds', type=float, default=5.0)
    parser.add_argument('--flood-rate', type=float, default=5000.0, help='datagrams/s')
    parser.add_argument('--flood-seconds', type=float, default=15.0)
    parser.add_argument('--load-all', action='store_true',
                        help='keep the CPU-bound processes running in phases 2 and 3 too')
    parser.add_argument('--bench-args', default='',
                        help='arguments of scripts/bench_fault_monitor.py (default none)')
    parser.add_argument('--bench-timeout', type=float, default=1800.0,
                        help='longest run of the benchmark [s] (it prints only at its end)')
    parser.add_argument('--phases', default='1234', help='which phases to run (1234)')
    parser.add_argument('--seed', type=int, default=11)
    parser.add_argument('--max-minutes', type=float, default=45.0,
                        help='phases 1-3 stop starting new slews/events after this')
    parser.add_argument('--out', type=Path, default=None)
    parser.add_argument('--quick', action='store_true',
                        help='30 slews (10 stalls), 10 faults, 2 repeats, 5 s flood, '
                             'bench --quick: about 5 minutes')
    args = parser.parse_args(argv)
    if args.quick:
        args.slews, args.stalls, args.faults = 30, 10, 10
        args.message_repeats, args.baseline_seconds, args.flood_seconds = 2, 3.0, 5.0
        args.bench_args = args.bench_args or '--quick'
    if args.slews < 0 or args.stalls < 0 or args.faults < 0 or args.stalls > args.slews:
        parser.error('--slews, --stalls, --faults must be >= 0 and --stalls <= --slews')
    return args


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f'signal {signum}')


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    refusal = netns_refusal()
    if refusal:
        print(f'soak_reliability: refusing to start ROS nodes or multicast here: {refusal}.\n'
              f'Run it {USAGE[len("run it "):]}', file=sys.stderr)
        return 1
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(int.from_bytes(os.urandom(1), 'little') % 100))
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    out = args.out or Path(f'/tmp/canfield-soak-{time.strftime("%Y%m%d-%H%M%S")}')
    out.mkdir(parents=True, exist_ok=True)
    os.environ['ROS_LOG_DIR'] = str(out / 'ros_log')
    git = subprocess.run(['git', 'describe', '--always', '--dirty'], cwd=REPO,
                         capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(['git', 'status', '--short', '--untracked-files=no'], cwd=REPO,
                           capture_output=True, text=True).stdout.split('\n')
    figures: dict[str, Any] = {'started': time.strftime('%Y-%m-%d %H:%M:%S %Z'), 'git': git,
                               'modified': [line.strip() for line in dirty if line.strip()],
                               'args': vars(args) | {'out': str(out)}}
    log(f'soak: out {out}, ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]}, git {git}, '
        f'load average {os.getloadavg()}')
    # SIGTERM ends the run like Ctrl-C (the clean-up below runs).
    signal.signal(signal.SIGTERM, _interrupt)
    code = 0
    soak = None
    try:
        if set(args.phases) & set('123'):
            soak = Soak(args, out)
            try:
                soak.start()
                for phase, run in (('1', soak.phase_false_stuck), ('2', soak.phase_unreported),
                                   ('3', soak.phase_sync)):
                    if phase in args.phases:
                        before = os.getloadavg()
                        figures[f'phase{phase}'] = run()
                        figures[f'load{phase}'] = (before, os.getloadavg())
            finally:
                figures['events'] = soak.events
                log('stopping the nodes')
                soak.close()
        if '4' in args.phases:
            before = os.getloadavg()
            figures['phase4'] = run_fault_monitor_bench(args, None, out)
            figures['load4'] = (before, os.getloadavg())
    except SystemRunError as error:
        figures['error'] = str(error)
        if soak is not None:
            figures['log_tails'] = {n: soak.processes.tail(n, 40) for n in MODULES}
            for name, tail in figures['log_tails'].items():
                print(f'--- {name} (last lines) ---\n{tail}', file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        figures['error'] = 'interrupted'
        code = 130
    (out / 'figures.json').write_text(json.dumps(figures, indent=1, default=str))
    print_report(args, figures, out)
    return code


if __name__ == '__main__':
    sys.exit(main())
