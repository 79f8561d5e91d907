r"""HIL scenario: ``drive_sim`` and ``can_bridge`` as separate processes on SocketCAN vcan0.

Both executables run as a user starts them on a robot (``python -m canfield_ros.nodes.<node>
--ros-args --params-file config/... -p can_interface:=socketcan -p can_channel:=vcan0``,
plus one file of wider timing tolerances, :data:`HIL_PARAMETERS`); the test talks to
them only through ROS (rclpy in this process) and reads the bus only through the tier's
``candump -L vcan0`` log:

1. enable (``/canfield/can_bridge/enable``), stream two smooth trajectories on
   ``/canfield/joint_trajectory``, out to the extremes and, once there, back:
   ``/canfield/joint_states`` stay put until each start stamp, then follow its course
   (each motor on its planned course, never ahead of the plan) to its end;
2. a *reported* blockage of motor 2, an obstacle at 2.3 rad that a trajectory then runs
   it into (``fault.blockage_angle``/``fault.blockage`` via
   ``/canfield/drive_sim/set_parameters``): motor 2 stops there, ``/diagnostics`` says
   ERROR for ``canfield/can_bridge: motor2``, the drive sends EMCY 0x7121; cleared and
   ``recover``\ ed, all three are OK again and move;
3. a *silent* obstacle for motor 3 at 2.3 rad: no EMCY, but the bridge's following error
   check turns ``motor3`` ERROR;
4. SIGINT to both processes: the bridge halts, then disables, and both exit with 0;
5. the candump log of the run: SYNC every ~10 ms, RPDO1/TPDO1 of the default PDO layout
   (config/can_bridge.yaml: RPDO1 controlword + target, TPDO1 statusword + position +
   torque, no TPDO2) with their byte layout, heartbeats of the drives and of the master
   (127), the EMCY frame, and the shutdown sequence.

The drives start from their factory defaults; the bridge configures them over SDO at
start-up. That boot, frame by frame, is checked by ``test_drive_boot_on_vcan0.py``.

Runs in the HIL tier (``scripts/hil_tier.sh``: a UML guest, or a private netns with its
own vcan0). The guest has one CPU, shared by both nodes, on a host that may be busy: the
assertions are about states, values and the order of events, and the test waits for
conditions (with generous deadlines) rather than for fixed times. The few timing checks
left (SYNC on a 10 ms grid, at least 10 % of the SYNCs sent, the master heartbeat's
median period) keep wide margins over what a guest on a saturated host was seen to do
(28 % of the SYNCs sent, gaps within 1 ms of whole periods, heartbeat median 110 ms).
"""
from __future__ import annotations

import math
import pathlib
import statistics
import struct
import subprocess
import threading
import time

import numpy as np
import pytest

import harness

REPO = pathlib.Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config'
JOINTS = ['theta1', 'theta2', 'theta3']
NODE_IDS = (1, 2, 3)
MASTER_NODE_ID = 127
#: config/drives.yaml: counts per θ radian (1048576 counts/rev × gear 100, zero 0, dir +1).
COUNTS_PER_RAD = 1048576 * 100.0 / (2.0 * math.pi)
SYNC_PERIOD = 0.01          # config/can_bridge.yaml
MAX_VELOCITY = 2.0          # config/can_bridge.yaml, setpoint limit [rad/s]
#: Diagnostic levels (diagnostic_msgs/DiagnosticStatus).
OK, WARN, ERROR, STALE = 0, 1, 2, 3
#: Timing tolerances of this test only, in a parameter file after the package's: a UML
#: guest on a busy host stalls for hundreds of milliseconds at a time (up to ~0.7 s seen),
#: and the simulator, which wants about half of the guest's one CPU, then works through
#: its backlog of received frames behind its own clock. A 300 ms consumer time of the
#: master heartbeat (0x1016, config/drives.yaml) took that for a lost master (EMCY
#: 0x8130, fault), and the bridge's 2 s state_change_timeout ran out during a recover
#: (6 s did too, with the host's two cores saturated: the simulator answered the fault
#: reset 4 s late). The heartbeat-loss reaction itself is tested in-process and over
#: udp_multicast (test/test_can_bridge*.py). The bridge writes the consumer time into the
#: drives at boot (0x1016). Its SDO and boot-up time-outs are widened for the same reason:
#: a stall during the boot then makes the bridge wait, not retry or give up. These are
#: upper bounds: a run on an idle host takes no longer for them.
MASTER_HEARTBEAT_TIMEOUT_MS = 5000
STATE_CHANGE_TIMEOUT = 20.0
HIL_PARAMETERS = f"""\
# test/hil/test_bridge_and_simulator_on_vcan0.py: timing tolerances for the UML guest
/**/can_bridge:
  ros__parameters:
    master_heartbeat_timeout_ms: {MASTER_HEARTBEAT_TIMEOUT_MS}
    state_change_timeout: {STATE_CHANGE_TIMEOUT}
    sdo_timeout: 10.0
    boot_timeout: 30.0
"""
#: Longest wait for a reaction the test is waiting for (a state on /diagnostics, a motor
#: moving): an upper bound for a starved guest, not a tolerance.
REACTION_TIMEOUT = 15.0
#: Longest wait for a trajectory to reach its end: the bridge restarts its setpoints at
#: rest after skipped SYNC cycles, so a starved guest plays a 1.5 s move in many seconds.
MOVE_TIMEOUT = 60.0
#: Where the blockages of steps 2 and 3 are [rad]: between home (2.0) and the targets.
OBSTACLE = 2.3
#: Process start-up in the UML guest (one CPU, imports ~3.5x slower than on the host).
STARTUP_TIMEOUT = 40.0

# A starved guest may take minutes; the deadlines above bound each step.
pytestmark = [pytest.mark.netns, pytest.mark.timeout(600)]


def node_command(module: str, node: str, channel: str, hil_params: pathlib.Path) -> list[str]:
    """``-m canfield_ros.nodes.<module> --ros-args ...`` as documented for vcan0, plus
    ``hil_params`` (:data:`HIL_PARAMETERS`) after the package's files."""
    args = ['-m', f'canfield_ros.nodes.{module}', '--ros-args']
    for path in (*(CONFIG / name for name in ('geometry.yaml', 'drives.yaml', 'can_bus.yaml',
                                              f'{node}.yaml')), hil_params):
        args += ['--params-file', str(path)]
    # '-p' rules are wildcard ('/**') overrides: after the files they beat can_bus.yaml,
    # which is a wildcard section for exactly this reason.
    args += ['-p', 'can_interface:=socketcan', '-p', f'can_channel:={channel}']
    return args


def to_counts(theta: float) -> int:
    return round(theta * COUNTS_PER_RAD)


def to_theta(counts: int) -> float:
    return counts / COUNTS_PER_RAD


class Move:
    """θ(t) = θ0 + A·(1 − cos(π t / T)) / 2 per motor for 0 ≤ t ≤ T: rest to rest,
    smooth; θ0 before, θ0 + A after."""

    def __init__(self, start: np.ndarray, amplitude: np.ndarray, duration: float) -> None:
        self.start, self.amplitude, self.duration = start, amplitude, duration
        self.end = start + amplitude

    def position(self, t: float) -> np.ndarray:
        t = min(max(t, 0.0), self.duration)
        return self.start + self.amplitude * (1 - math.cos(math.pi * t / self.duration)) / 2

    def velocity(self, t: float) -> np.ndarray:
        t = min(max(t, 0.0), self.duration)
        w = math.pi / self.duration
        return self.amplitude * w * math.sin(w * t) / 2


def test_bridge_and_simulator_on_vcan0(can_channel, candump_records, python_process,
                                       stop_python_process, ros_context, tmp_path):
    import rclpy
    from builtin_interfaces.msg import Duration, Time
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter, parameter_value_to_python
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    t_test = time.time()
    marks: dict[str, float] = {}          # wall-clock (candump) times of the phases
    hil_params = tmp_path / 'hil_timing.yaml'
    hil_params.write_text(HIL_PARAMETERS)
    env = {'ROS_LOG_DIR': str(tmp_path / 'ros_log'), 'RCUTILS_LOGGING_BUFFERED_STREAM': '0'}
    logs = {module: tmp_path / f'{module}.log' for module in ('drive_sim', 'can_bridge')}
    procs = {}

    def start(module: str) -> None:
        with open(logs[module], 'w') as out:
            # A file, not a pipe: a full pipe would block the node.
            procs[module] = python_process(
                node_command(module, module, can_channel, hil_params),
                env=env, stdout=out, stderr=subprocess.STDOUT)

    # The simulator first, the bridge once the drives are on the bus: started together,
    # both import on the guest's single CPU at once, and the bridge's first heartbeats and
    # SYNCs come out starved.
    start('drive_sim')
    deadline = time.monotonic() + STARTUP_TIMEOUT
    while not {0x701, 0x702, 0x703} <= {f.arbitration_id for f in candump_records()
                                       if f.timestamp >= t_test}:
        assert procs['drive_sim'].poll() is None, logs['drive_sim'].read_text()
        assert time.monotonic() < deadline, \
            f'no drive heartbeat on {can_channel}: {logs["drive_sim"].read_text()}'
        time.sleep(0.1)
    marks['sim_up'] = time.time()
    start('can_bridge')

    def output(module: str) -> str:
        return logs[module].read_text(errors='replace')

    def tails() -> str:
        note = ''
        if '0x8130' in output('can_bridge'):
            note = ('\nNOTE: the drives reported EMCY 0x8130 (master heartbeat lost): the '
                    f'guest stalled for more than {MASTER_HEARTBEAT_TIMEOUT_MS} ms, so the '
                    'host is overloaded; the scenario cannot keep its timing there.')
        return note + ''.join(f'\n--- {m} (exit {procs[m].poll()}) ---\n'
                       + '\n'.join(output(m).splitlines()[-25:]) for m in procs)

    reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    probe = rclpy.create_node('hil_probe', namespace='/canfield', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    lock = threading.Lock()
    states: list[tuple[float, np.ndarray]] = []   # (header stamp [s], measured θ)
    statuses: dict[str, object] = {}
    error_seen: dict[str, str] = {}               # status name -> first ERROR message

    def on_states(msg: JointState) -> None:
        if list(msg.name) != JOINTS:
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with lock:
            states.append((stamp, np.array(msg.position, dtype=float)))

    def on_diagnostics(msg: DiagnosticArray) -> None:
        with lock:
            for status in msg.status:
                statuses[status.name] = status
                if status.level[0] == ERROR:
                    error_seen.setdefault(status.name, status.message)

    probe.create_subscription(JointState, 'joint_states', on_states, qos_profile_sensor_data)
    probe.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, reliable)
    trajectories = probe.create_publisher(JointTrajectory, 'joint_trajectory', reliable)
    bridge_services = {name: probe.create_client(Trigger, f'can_bridge/{name}')
                       for name in ('enable', 'recover')}
    sim_parameters = probe.create_client(SetParameters, 'drive_sim/set_parameters')
    get_parameters = {node: probe.create_client(GetParameters, f'{node}/get_parameters')
                      for node in ('drive_sim', 'can_bridge')}

    def spin_until(predicate, timeout: float, what: str) -> None:
        def alive() -> None:
            dead = [m for m, p in procs.items() if p.poll() is not None]
            if dead:
                pytest.fail(f'{what}: {dead} exited early{tails()}')
        if not harness.spin_until(executor, predicate, timeout, period=0.02, check=alive):
            pytest.fail(f'{what}: not within {timeout:g} s{tails()}')

    def spin_for(seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)

    def measured() -> np.ndarray:
        with lock:
            return states[-1][1].copy() if states else np.full(3, np.nan)

    def level(motor: int) -> int | None:
        with lock:
            status = statuses.get(f'canfield/can_bridge: motor{motor}')
        return None if status is None else status.level[0]

    def message(motor: int) -> str:
        with lock:
            status = statuses.get(f'canfield/can_bridge: motor{motor}')
        return '' if status is None else status.message

    def levels() -> list[int | None]:
        return [level(i) for i in (1, 2, 3)]

    def call(client, request, what: str):
        spin_until(client.service_is_ready, STARTUP_TIMEOUT, f'service {client.srv_name}')
        future = client.call_async(request)
        spin_until(future.done, STATE_CHANGE_TIMEOUT + 10.0,
                   f'answer from {client.srv_name} ({what})')
        return future.result()

    def trigger(name: str) -> None:
        response = call(bridge_services[name], Trigger.Request(), name)
        assert response.success, f'{name}: {response.message}{tails()}'

    def set_faults(**values) -> None:
        request = SetParameters.Request()
        # Angles first: a blockage set in the same request then uses them.
        for name in ('blockage_angle', 'blockage'):
            if name in values:
                request.parameters.append(Parameter(f'fault.{name}',
                                                    value=values[name]).to_parameter_msg())
        results = call(sim_parameters, request, f'set {values}').results
        assert all(r.successful for r in results), [r.reason for r in results]

    def publish(points: list[tuple[float, list[float], list[float] | None]],
                start_in: float = 0.0) -> float:
        """Publish a trajectory; return its start (ROS/wall time, s)."""
        msg = JointTrajectory(joint_names=JOINTS)
        start = 0.0
        if start_in > 0:
            start = time.time() + start_in
            msg.header.stamp = Time(sec=int(start), nanosec=int((start % 1) * 1e9))
        for t, positions, velocities in points:
            point = JointTrajectoryPoint(positions=[float(p) for p in positions],
                                         time_from_start=Duration(
                                             sec=int(t), nanosec=int(round((t % 1) * 1e9))))
            if velocities is not None:
                point.velocities = [float(v) for v in velocities]
            msg.points.append(point)
        trajectories.publish(msg)
        return start if start_in > 0 else time.time()

    def wait_for_bridge_subscription() -> None:
        # Volatile topic: a trajectory published before the bridge matched it is lost.
        spin_until(lambda: trajectories.get_subscription_count() >= 1, STARTUP_TIMEOUT,
                   'can_bridge subscribed to joint_trajectory')

    def standing_still(index: int, hold: float = 0.5, tol: float = 0.002):
        """Predicate: motor ``index`` (0-based) moved less than ``tol`` rad over the
        joint_states of the last ``hold`` s (by their stamps), at least 5 of them."""
        def predicate() -> bool:
            with lock:
                if not states or states[-1][0] - states[0][0] < hold:
                    return False
                last = states[-1][0]
                recent = []
                for stamp, position in reversed(states):
                    if stamp < last - hold:
                        break
                    recent.append(position[index])
            return len(recent) >= 5 and max(recent) - min(recent) < tol
        return predicate

    def reaches(target, atol: float = 0.002):
        return lambda: bool(np.allclose(measured(), target, atol=atol))

    home = np.array([2.0, 2.0, 2.0])          # config/drive_sim.yaml initial_angles
    bridge_exit = sim_exit = None
    try:
        # ---- start-up -------------------------------------------------------------
        spin_until(lambda: bool(np.all(np.isfinite(measured()))), STARTUP_TIMEOUT,
                   'joint_states with all three drives from the bridge process')
        marks['up'] = time.time()
        np.testing.assert_allclose(measured(), home, atol=1e-4)
        spin_until(lambda: None not in levels(), REACTION_TIMEOUT, 'per-motor /diagnostics')
        assert all(lv != ERROR for lv in levels()), [message(i) for i in (1, 2, 3)]
        # Both run with the bus and timing the command line and files asked for.
        bus = {'can_interface': 'socketcan', 'can_channel': can_channel}
        for node, wanted in (
                ('drive_sim', bus),
                ('can_bridge', {**bus, 'master_heartbeat_timeout_ms': MASTER_HEARTBEAT_TIMEOUT_MS,
                                'state_change_timeout': STATE_CHANGE_TIMEOUT,
                                'sdo_timeout': 10.0,
                                'boot_timeout': 30.0})):
            answer = call(get_parameters[node], GetParameters.Request(names=list(wanted)), 'get')
            values = dict(zip(wanted, map(parameter_value_to_python, answer.values)))
            assert values == wanted, f'{node} runs with {values}'
        wait_for_bridge_subscription()

        # ---- 1. enable, stream trajectories, joint_states follow them -----------------
        trigger('enable')
        marks['enabled'] = time.time()
        spin_until(lambda: levels() == [OK, OK, OK], REACTION_TIMEOUT,
                   'all motors OK after enable')
        # Out to the extremes and, once there, back: each trajectory ends at rest, so the
        # joint reaches its end however far the starved guest's stream lags behind the
        # plan (the bridge restarts its setpoints at rest after skipped SYNC cycles).
        amplitude = np.array([-0.4, 0.4, 0.25])
        for move in (Move(home, amplitude, 1.5), Move(home + amplitude, -amplitude, 1.5)):
            samples = np.arange(0.0, move.duration + 1e-9, 0.1)
            start = publish([(t, move.position(t), move.velocity(t)) for t in samples],
                            start_in=0.5)
            with lock:
                first_sample = len(states)
            spin_until(reaches(move.end), MOVE_TIMEOUT, f'at {move.end} after the trajectory')
            with lock:
                run = [(s - start, p) for s, p in states[first_sample:]]
            check_follows(move, run)
        marks['followed'] = time.time()
        # /diagnostics comes at its own period, possibly from before the joint settled.
        spin_until(lambda: levels() == [OK, OK, OK], REACTION_TIMEOUT,
                   'all motors OK at rest after the trajectories')

        # ---- 2. reported blockage of motor 2 while it moves ---------------------------
        # An obstacle at OBSTACLE rad, armed at rest: the motor jams when the trajectory
        # takes it there, wherever the guest's timing puts the probe at that moment.
        marks['blockage_reported'] = time.time()
        set_faults(blockage_angle=[math.nan, OBSTACLE, math.nan], blockage=[0, 1, 0])
        publish([(2.0, [2.0, 2.9, 2.0], None)])
        spin_until(lambda: level(2) == ERROR, MOVE_TIMEOUT,
                   'motor2 ERROR after a reported blockage')
        assert 'EMCY 0x7121' in message(2) or 'FAULT' in message(2), message(2)
        # The guest's simulator may still be working through a backlog (~0.7 s seen) of
        # SYNCs from before the jam: wait until its TPDOs have caught up with the blockage
        # (a condition, not a fixed sleep). That it stood still from its EMCY on is checked
        # in the candump log below.
        spin_until(standing_still(1), REACTION_TIMEOUT,
                   'motor 2 standing still after the blockage')
        blocked_at = measured()[1]
        assert abs(blocked_at - OBSTACLE) < 0.01, f'motor 2 stopped at {blocked_at}'
        assert level(1) != ERROR and level(3) != ERROR, [message(i) for i in (1, 2, 3)]
        with lock:
            diag_values = {kv.key: kv.value
                           for kv in statuses['canfield/can_bridge: motor2'].values}
        assert diag_values['last EMCY'].startswith('0x7121'), diag_values

        marks['blockage_cleared'] = time.time()
        set_faults(blockage=[0, 0, 0])
        trigger('recover')
        marks['recovered'] = time.time()
        spin_until(lambda: levels() == [OK, OK, OK], REACTION_TIMEOUT,
                   'all OK after clear + recover')
        publish([(1.0, list(home), None)])
        spin_until(reaches(home), REACTION_TIMEOUT, 'home again after the recovery')

        # ---- 3. silent blockage of motor 3 while it moves -----------------------------
        marks['blockage_silent'] = time.time()
        set_faults(blockage_angle=[math.nan, math.nan, OBSTACLE], blockage=[0, 0, 2])
        publish([(2.0, [2.0, 2.0, 3.0], None)])
        spin_until(lambda: level(3) == ERROR, MOVE_TIMEOUT,
                   'motor3 ERROR after a silent blockage')
        spin_until(standing_still(2), REACTION_TIMEOUT, 'motor 3 standing still')
        assert abs(measured()[2] - OBSTACLE) < 0.01, f'motor 3 stopped at {measured()[2]}'
        assert 'following error' in message(3), message(3)
        assert level(1) != ERROR and level(2) != ERROR, [message(i) for i in (1, 2, 3)]
        with lock:
            assert 'canfield/can_bridge: motor3' in error_seen
        spin_for(0.3)
    except AssertionError as error:
        # The nodes' own output (in a temporary folder that a UML guest does not keep).
        raise AssertionError(f'{error}{tails()}') from None
    finally:
        executor.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        # ---- 4. SIGINT: bridge first (halt, disable), then the simulator ---------------
        marks['sigint'] = time.time()
        bridge_exit = stop_python_process(procs['can_bridge'])
        marks['bridge_exited'] = time.time()
        sim_exit = stop_python_process(procs['drive_sim'])
    for module, code in (('can_bridge', bridge_exit), ('drive_sim', sim_exit)):
        assert code == 0, f'{module} exit code {code} after SIGINT{tails()}'
        assert 'Traceback' not in output(module), output(module)
    assert f"on socketcan channel '{can_channel}'" in output('drive_sim'), output('drive_sim')

    # ---- 5. what the bus carried (candump -L vcan0) ---------------------------------
    time.sleep(0.2)  # candump flushes per line; let it catch up
    frames = [f for f in candump_records() if f.timestamp >= t_test and f.channel == can_channel]
    check_candump(frames, marks)


def check_follows(move: Move, run: list[tuple[float, np.ndarray]], max_lead: float = 0.3,
                  tolerance: float = 0.02) -> None:
    """``joint_states`` (time from the trajectory's start, measured θ) follow ``move``.

    - before the trajectory's ``header.stamp`` the motors stay at its start;
    - each motor's sample lies within ``tolerance`` rad of its planned angle at some time
      no later than ``max_lead`` s after the sample's stamp: on its planned course and
      never ahead of the plan (the bridge samples the plan one SYNC period ahead; the
      lead allows for the stamps);
    - the last sample is at the end.

    How far behind the plan the joint is, is not asserted: that is timing, for the
    benchmarks. On an idle host the lag is the drive model's 20 ms plus a SYNC or two. In
    the UML guest the two nodes alone want more than its one CPU (each ~15 % of a host
    core, syscalls ~3.5x dearer there): the bridge skips many of its SYNC cycles and
    restarts its setpoints at rest after each gap (the drives held their last targets),
    so the stream falls far behind the plan (over 2.5 s seen with the host's cores
    saturated); the simulator answers SYNCs in bursts up to ~0.7 s late. Each motor is
    checked on its own for the same reason: the setpoints re-accelerate after a gap under
    per-motor limits, so the motors do not keep the plan's common time law.
    """
    before = [p for t, p in run if t < 0.0]
    during = [(t, p) for t, p in run if t >= 0.0]
    assert len(during) >= 5, f'only {len(during)} joint_states during the trajectory'
    for p in before:
        np.testing.assert_allclose(p, move.start, atol=0.005,
                                   err_msg="moved before the trajectory's start stamp")
    taus = np.arange(0.0, move.duration + 0.0025, 0.005)
    planned = np.array([move.position(tau) for tau in taus])
    for t, p in during:
        window = taus <= t + max_lead
        distance = np.abs(planned[window] - p).min(axis=0)
        assert np.all(distance < tolerance), (
            f'at t = {t:.2f} s measured {p} is {distance} rad from each motor\'s planned '
            f'course up to {max_lead} s after (planned at t: {move.position(t)})')
    np.testing.assert_allclose(during[-1][1], move.end, atol=tolerance,
                               err_msg='the end of the trajectory was not reached')


def check_candump(frames, marks: dict[str, float]) -> None:
    """Protocol checks on the frames of the run (see the module docstring, step 5)."""
    def of(cob_id: int, after: float = -math.inf, before: float = math.inf):
        return [f for f in frames if f.arbitration_id == cob_id and after <= f.timestamp < before]

    assert frames, 'the candump log has no frame of this test'
    # SYNC: 0x080, no counter, every sync_period while the bridge runs.
    syncs = of(0x080, marks['up'], marks['sigint'])
    assert all(f.data == b'' for f in syncs), {f.data for f in syncs}
    span = syncs[-1].timestamp - syncs[0].timestamp
    gaps = np.diff([f.timestamp for f in syncs])
    # The SYNC thread keeps a 10 ms grid and skips the cycles it misses (a starved single
    # CPU misses many): the gaps are whole periods (one, or several when cycles were
    # skipped; how many are skipped depends on the host's load, so it is not asserted),
    # off by the thread's wake-up jitter, and no burst makes them shorter.
    whole = np.maximum(1, np.round(gaps / SYNC_PERIOD)) * SYNC_PERIOD
    residual = float(np.median(np.abs(gaps - whole)))
    assert residual <= SYNC_PERIOD / 4, (
        f'SYNC gaps are {residual * 1e3:.1f} ms (median) off whole periods: not a 10 ms grid')
    assert np.percentile(gaps, 5) >= 0.004, \
        f'SYNC bursts: 5 % of the gaps below {np.percentile(gaps, 5) * 1e3:.1f} ms'
    # The guest has one CPU for both nodes: the bridge sends a fraction of its SYNCs when
    # starved (seen 26-60 %); that is timing, for benchmarks. SYNC must keep coming.
    assert len(syncs) >= 0.1 * span / SYNC_PERIOD, \
        f'{len(syncs)} SYNC in {span:.1f} s (expected ~{span / SYNC_PERIOD:.0f})'

    for node in NODE_IDS:
        # RPDO1 0x200+n: controlword u16, target position i32 -- 6 bytes.
        rpdo = of(0x200 + node, marks['up'], marks['sigint'])
        assert rpdo and all(len(f.data) == 6 for f in rpdo), f'RPDO1 0x{0x200 + node:03X}'
        words = [struct.unpack('<Hi', f.data) for f in rpdo]
        enabled = [target for word, target in words if word == 0x000F]
        assert enabled, f'node {node}: no RPDO1 with controlword 0x000F (enable operation)'
        # RPDO2 0x300+n: velocity offset i32 (feed-forward) -- 4 bytes, one per RPDO1 (a
        # mark may fall between the two frames of one cycle).
        rpdo2 = of(0x300 + node, marks['up'], marks['sigint'])
        assert abs(len(rpdo2) - len(rpdo)) <= 1 and all(len(f.data) == 4 for f in rpdo2), \
            f'RPDO2 0x{0x300 + node:03X}: {len(rpdo2)} frames for {len(rpdo)} RPDO1'
        # TPDO1 0x180+n: statusword u16, position actual i32, torque actual i16 -- 8 bytes,
        # one per SYNC. No TPDO2: velocity is not in the default layout.
        tpdo1 = of(0x180 + node, marks['up'], marks['sigint'])
        assert len(tpdo1) >= 0.5 * len(syncs), \
            f'node {node}: {len(tpdo1)} TPDO1 for {len(syncs)} SYNC'
        assert all(len(f.data) == 8 for f in tpdo1), f'node {node}: TPDO1 length'
        assert not of(0x280 + node), f'node {node}: TPDO2 sent, the layout has none'
        status_position = [struct.unpack('<Hih', f.data)[:2] for f in tpdo1]
        assert any(sw & 0x6F == 0x27 for sw, _ in status_position), \
            f'node {node}: no TPDO1 statusword in OPERATION ENABLED'
        # Heartbeat 0x700+n: one byte, 0x05 operational once started.
        beats = of(0x700 + node)
        assert beats and all(len(f.data) == 1 for f in beats)
        assert b'\x05' in {f.data for f in beats}, f'node {node}: never operational'

    # The first trajectory, seen in the bytes: targets and measured positions of motor 1
    # and 2 swing by ~0.4 rad, and the streamed setpoint never jumps.
    follow = (marks['enabled'], marks['followed'])
    for node, sign in ((1, -1), (2, +1)):
        targets = [struct.unpack('<Hi', f.data)[1] for f in of(0x200 + node, *follow)]
        actual = [struct.unpack('<Hih', f.data)[1] for f in of(0x180 + node, *follow)]
        for name, values in (('target', targets), ('position actual', actual)):
            swing = sign * (to_theta(max(values) if sign > 0 else min(values)) - 2.0)
            assert swing > 0.35, f'node {node}: {name} swings only {swing:.3f} rad'
        steps = np.abs(np.diff(targets))
        assert steps.max() <= MAX_VELOCITY * 2 * SYNC_PERIOD * COUNTS_PER_RAD, \
            f'node {node}: setpoint jump of {to_theta(steps.max()):.4f} rad in one RPDO1'
        first = [struct.unpack('<Hi', f.data) for f in of(0x200 + node, *follow)][0]
        assert abs(first[1] - to_counts(2.0)) <= 2, f'node {node}: first target {first}'

    # Torque actual (TPDO1 bytes 6-7) rises while moving, saturates when blocked.
    torques = [struct.unpack('<Hih', f.data)[2] for f in of(0x181, *follow)]
    assert any(torques), 'TPDO1 torque actual stays 0 while moving'
    blocked_torque = [struct.unpack('<Hih', f.data)[2]
                      for f in of(0x183, marks['blockage_silent'] + 0.3, marks['sigint'])]
    assert blocked_torque and max(abs(t) for t in blocked_torque) >= 1000, \
        f'motor 3 torque while silently blocked: {blocked_torque[-5:]}'

    # Master heartbeat 0x77F (node 127), operational, about every 100 ms.
    master = of(0x700 + MASTER_NODE_ID, marks['up'], marks['sigint'])
    assert master and {f.data for f in master} == {b'\x05'}, {f.data for f in master}
    master_gaps = np.diff([f.timestamp for f in master])
    assert 0.08 <= statistics.median(master_gaps) <= 0.2, statistics.median(master_gaps)

    # Reported blockage: EMCY 0x082, error code 0x7121 (LE "21 71"), 8 bytes.
    emcy2 = of(0x082, marks['blockage_reported'], marks['recovered'])
    assert any(len(f.data) == 8 and f.data[:2] == b'\x21\x71' for f in emcy2), \
        f'no EMCY 0x7121 from node 2: {[f.data.hex() for f in emcy2]}'
    faulted = [sw for sw, _, _ in (struct.unpack('<Hih', f.data) for f in
                                of(0x182, marks['blockage_reported'], marks['recovered']))]
    assert any(sw & 0x4F == 0x08 for sw in faulted), 'node 2 TPDO1 never showed FAULT'
    # Jammed before it reported: from the EMCY on, position actual does not change.
    emcy_time = next(f.timestamp for f in emcy2 if f.data[:2] == b'\x21\x71')
    frozen = {struct.unpack('<Hih', f.data)[1]
              for f in of(0x182, emcy_time, marks['blockage_cleared'])}
    assert len(frozen) == 1, f'node 2 moved while blocked: {sorted(frozen)[:5]}...'
    # Silent blockage: no EMCY from node 3 at all, the drive stays OPERATION ENABLED.
    assert not of(0x083, marks['blockage_silent']), 'silent blockage sent an EMCY'
    silent = [struct.unpack('<Hih', f.data)[0] for f in
              of(0x183, marks['blockage_silent'], marks['sigint'])]
    assert silent and all(sw & 0x6F == 0x27 for sw in silent), \
        f'node 3 left OPERATION ENABLED: {sorted({hex(s) for s in silent})}'

    # Shutdown: after SIGINT the bridge halts (controlword bit 8) then disables voltage
    # (0x0000) on every drive, then SYNC and the master heartbeat stop.
    for node in NODE_IDS:
        words = [struct.unpack('<Hi', f.data)[0] for f in of(0x200 + node, marks['sigint'])]
        assert any(w & 0x0100 for w in words), f'node {node}: no halt after SIGINT {words[-5:]}'
        halt_index = next(k for k, w in enumerate(words) if w & 0x0100)
        assert 0x0000 in words[halt_index:], f'node {node}: not disabled after the halt'
    assert not of(0x080, marks['bridge_exited']), 'SYNC after the bridge exited'
    assert not of(0x77F, marks['bridge_exited']), 'master heartbeat after the bridge exited'
