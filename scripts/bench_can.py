#!/usr/bin/env python3
r"""Benchmark of the CAN bridge's bus master: SYNC jitter, command latency, bus load.

Not a test: it prints figures. Every run streams a trajectory to three simulated drives
(:class:`~canfield_ros.fieldbus.drive_simulator.DriveSimulator`) through
:class:`~canfield_ros.fieldbus.bridge_master.BridgeMaster`, the CAN core of the ``can_bridge``
node, and measures

- **SYNC period jitter**: |interval between consecutive SYNC sends − period|, p50, p99
  and max over ``--cycles`` cycles (default 10⁴), plus missed (skipped) cycles; at
  100 Hz, 500 Hz and 1 kHz in one process (``virtual`` bus), and across processes
  (``udp_multicast``: master here, simulator and a SYNC listener in two subprocesses;
  the listener gives the jitter as received in another process);
- **command → RPDO latency**: from a command accepted by the master (``submit_target``)
  to the first RPDO that carries it, p50 and p99; with ``--ros`` (inside the network
  namespace) also from a ``joint_command`` published by another ROS node to that RPDO on
  the bus, through a ``CanBridgeNode`` in this process (the simulated drives in their own
  process on udp_multicast, as hardware would be), and from the command's reception by
  the bridge's middleware (message info) to that RPDO;
- **frames per second** on the bus against the ~8,000 frames/s of a 1 Mbit/s bus, and
  the bus load from worst-case frame lengths;
- **boot** (``--no-boot`` skips it): three simulated drives at their factory defaults,
  from ``BridgeMaster.start()`` (NMT reset communication of every drive) until
  ``wait_for_boot`` says all are configured and started, the first TPDO of all three
  drives, each drive's own ``boot_duration`` and its SDO transfers; ``--boots`` boots
  (default 10) in one process on the ``virtual`` bus and across processes on
  ``udp_multicast`` (a fresh simulator process per boot, as a power-on);
- **bus load of the PDO layout** (``--no-bus-load`` skips it): frames/s measured with
  three drives streaming at 500 Hz and 1 kHz, for the default layout (RPDO1 6 bytes,
  RPDO2 velocity offset 4 bytes, TPDO1 8 bytes: 10 frames per SYNC), the same without
  the velocity offset (7 frames) and the old one (RPDO1 + TPDO1 + TPDO2, 6 bytes each:
  10 frames) in the same run, and the worst-case load in % of 1 Mbit/s with bit stuffing
  (:func:`~canfield_ros.fieldbus.bridge_master.frame_bits`), heartbeats included.

Usage (udp_multicast and ``--ros`` only inside a private network namespace)::

    unshare -n sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; \
        CANFIELD_NETNS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
        .venv/bin/python scripts/bench_can.py --ros'
    .venv/bin/python scripts/bench_can.py --cycles 2000 --no-multiprocess   # quick look
    unshare -rn sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; \
        CANFIELD_NETNS=1 .venv/bin/python scripts/bench_can.py --only-boot-and-load'
"""
from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import subprocess
import sys
import tempfile
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig, frame_bits  # noqa: E402
from canfield_ros.fieldbus.canopen_protocol import MotorUnits  # noqa: E402
from canfield_ros.fieldbus.drive_description import (DEFAULT_PDO_LAYOUT, PdoLayout,  # noqa: E402
                                            simulated_drive_object_dictionary)
from canfield_ros.nodes.drive_sim import DriveSimulator  # noqa: E402
from canfield_ros.core.setpoint_stream import MotionLimits  # noqa: E402

UNITS = MotorUnits(1048576, 100.0, 1, 0.0)  # config/drives.yaml
DRIVES = [DriveConfig(node, UNITS) for node in (1, 2, 3)]
FRAME_BUDGET = 8000       # frames/s of a 1 Mbit/s bus with 8-byte frames, roughly
BITRATE = 1_000_000
#: The layout before issue 10: TPDO1 statusword + position, TPDO2 velocity + torque.
OLD_PDO_LAYOUT = PdoLayout.from_strings([['0x6040', '0x607A']],
                                        [['0x6041', '0x6064'], ['0x606C', '0x6077']])
#: The default layout without the velocity offset (RPDO2): no feed-forward streamed.
NO_FEEDFORWARD_PDO_LAYOUT = PdoLayout.from_strings([['0x6040', '0x607A']],
                                                   [['0x6041', '0x6064', '0x6077']])
BOOT_TARGET = 0.5         # s, three drives from reset to all operational (issue 10)
BUS_LOAD_TARGET = 80.0    # % of 1 Mbit/s at 1 kHz with three drives, worst case (issue 10)
HEARTBEAT_PERIOD = 0.1    # config/drives.yaml: drives' and master's heartbeat period [s]

# A SYNC listener for another process: records SYNC arrival times on udp_multicast.
LISTENER = textwrap.dedent('''
    import json, os, sys, time
    from canfield_ros.fieldbus.can_bus import open_bus
    if int(sys.argv[4]) > 0:
        # Like the master's SYNC thread (sync_thread_priority); refused: normal scheduling.
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(sys.argv[4])))
        except OSError:
            pass
    bus = open_bus('udp_multicast', sys.argv[1])
    stamps, frames, deadline = [], 0, time.monotonic() + float(sys.argv[2])
    print('ready', flush=True)
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.1)
        if msg is None:
            continue
        frames += 1
        if msg.arbitration_id == 0x080:
            stamps.append(time.monotonic())
    bus.shutdown()
    json.dump({'sync': stamps, 'frames': frames}, open(sys.argv[3], 'w'))
''')
SIMULATOR = textwrap.dedent('''
    import sys, time
    from canfield_ros.fieldbus.drive_simulator import DriveSimulator
    sim = DriveSimulator(interface='udp_multicast', channel=sys.argv[1]).start()
    print('ready', flush=True)
    time.sleep(float(sys.argv[2]))
    sim.stop()
''')


#: A simulator process for the boot benchmark: factory defaults at start (a power-on),
#: stopped when its stdin closes.
BOOT_SIMULATOR = textwrap.dedent('''
    import sys
    from canfield_ros.fieldbus.drive_simulator import DriveSimulator
    sim = DriveSimulator(interface='udp_multicast', channel=sys.argv[1]).start()
    print('ready', flush=True)
    sys.stdin.read()
    sim.stop()
''')


def jitter_stats(intervals: np.ndarray, period: float) -> dict[str, float]:
    """p50/p99/max of |interval − period| in ms."""
    deviation = np.abs(np.asarray(intervals) - period) * 1e3
    if deviation.size == 0:
        return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan')}
    return {'p50': float(np.percentile(deviation, 50)),
            'p99': float(np.percentile(deviation, 99)), 'max': float(deviation.max())}


SYNC_PRIORITY = 0  # --sync-priority: the bridge's sync_thread_priority


#: Logger of the masters of the boot and bus-load runs: their missed-SYNC warnings are
#: summarised in the tables ("SYNC sent"), errors still show.
QUIET = logging.getLogger('bench_can.quiet_master')
QUIET.setLevel(logging.ERROR)


def make_master(interface: str, channel: str, period: float,
                max_acceleration: float = 10.0,
                pdo_layout: PdoLayout = DEFAULT_PDO_LAYOUT,
                logger: logging.Logger | None = None) -> BridgeMaster:
    return BridgeMaster(interface=interface, channel=channel, bitrate=BITRATE, drives=DRIVES,
                        limits=MotionLimits.uniform(0.35, 3.05, 2.0, max_acceleration),
                        sync_period=period, sync_priority=SYNC_PRIORITY,
                        pdo_layout=pdo_layout, logger=logger)


def scheduling_label(master: BridgeMaster) -> str:
    """', FIFO 50' when the SYNC thread got SCHED_FIFO, '' otherwise."""
    text = master.sync_scheduling
    return f', FIFO {master.sync_priority}' if text.startswith('SCHED_FIFO') else ''


def exercise(master: BridgeMaster, cycles: int, period: float, rng: np.random.Generator
             ) -> tuple[float, int, int, int]:
    """Enable, then keep streaming while submitting new targets at random times.

    Returns the wall time of the measurement, the frames (sent and received), the SYNC
    cycles sent and the worst-case bits (:meth:`BridgeMaster.traffic_bits`) counted in it.
    """
    outcome = master.enable(timeout=5.0)
    if not outcome.success:
        raise RuntimeError(f'enable failed: {outcome.message}')
    gc.freeze()    # as can_bridge's main() does once set up
    master.reset_statistics()
    start = time.monotonic()
    before = master.bus_snapshot()
    bits_before = sum(master.traffic_bits())
    end = start + cycles * period
    while time.monotonic() < end:
        # Commands land at random phases of the SYNC cycle (for the latency figure).
        time.sleep(rng.uniform(0.02, 0.06))
        master.submit_target(rng.uniform(1.5, 2.5, 3))
    after = master.bus_snapshot()
    bits = sum(master.traffic_bits()) - bits_before
    frames = (after.frames_tx - before.frames_tx) + (after.frames_rx - before.frames_rx)
    return time.monotonic() - start, frames, after.sync_cycles - before.sync_cycles, bits


def lone_thread_floor(rate: float, cycles: int) -> dict:
    """The machine's own floor: a thread that only wakes up on the SYNC schedule.

    Same sleep-then-spin scheme and scheduling (``--sync-priority``) as the SYNC thread,
    nothing else running in the process: its jitter and its wake-ups half a period late or
    later (which the SYNC thread would count as missed) are what the OS and the machine
    cost before any CAN work is done. At most 10 s of cycles.
    """
    import threading

    period = 1.0 / rate
    count = max(100, min(cycles, int(10.0 * rate)))
    intervals = np.empty(count)
    late_counts = [0]
    applied = ['']

    def loop() -> None:
        if SYNC_PRIORITY > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(SYNC_PRIORITY))
                applied[0] = f', FIFO {SYNC_PRIORITY}'
            except OSError:
                pass
        clock = time.monotonic
        deadline = clock() + period
        last = None
        for k in range(count + 1):
            remaining = deadline - 0.0003 - clock()
            if remaining > 0:
                time.sleep(remaining)
            if clock() - deadline >= period / 2:
                late_counts[0] += 1
            while clock() < deadline:
                pass
            now = clock()
            if last is not None:
                intervals[k - 1] = now - last
            last = now
            deadline += period

    thread = threading.Thread(target=loop)
    thread.start()
    thread.join()
    return {'setup': 'floor: lone wake-up thread' + applied[0], 'rate': rate,
            'cycles': count, 'missed': late_counts[0], 'jitter': jitter_stats(intervals, period),
            'latency': np.full(2, np.nan), 'frames_per_s': 0.0, 'cycle_p99_ms': float('nan')}


def master_figures(master: BridgeMaster, setup: str, rate: float, elapsed: float,
                   frames: int) -> dict:
    """The figures of one run that the master itself measured (call before stopping it)."""
    intervals = master.sync_intervals()
    return {
        'setup': setup + scheduling_label(master), 'rate': rate, 'cycles': len(intervals),
        'missed': master.bus_snapshot().missed_syncs,
        'jitter': jitter_stats(intervals, 1.0 / rate),
        'latency': np.percentile(master.command_latencies(), [50, 99]) * 1e3,
        'frames_per_s': frames / elapsed,
        'cycle_p99_ms': float(np.percentile(master.cycle_durations(), 99) * 1e3),
    }


def run_in_process(rate: float, cycles: int, rng: np.random.Generator) -> dict:
    period = 1.0 / rate
    channel = f'bench-{uuid.uuid4().hex[:8]}'
    sim = DriveSimulator(interface='virtual', channel=channel).start()
    master = make_master('virtual', channel, period)
    master.start()
    try:
        time.sleep(0.3)
        elapsed, frames, _, _ = exercise(master, cycles, period, rng)
        result = master_figures(master, 'one process, virtual', rate, elapsed, frames)
    finally:
        master.stop()
        sim.stop()
    return result


def run_multiprocess(rate: float, cycles: int, rng: np.random.Generator) -> dict:
    period = 1.0 / rate
    channel = f'bench-{uuid.uuid4().hex[:8]}'
    duration = cycles * period + 3.0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'listener.json'
        env = dict(os.environ, PYTHONPATH=str(REPO))
        sim = subprocess.Popen([sys.executable, '-c', SIMULATOR, channel, str(duration + 3)],
                               stdout=subprocess.PIPE, text=True, env=env)
        listener = subprocess.Popen([sys.executable, '-c', LISTENER, channel,
                                     str(duration + 1), str(out), str(SYNC_PRIORITY)],
                                    stdout=subprocess.PIPE, text=True, env=env)
        for process in (sim, listener):
            if process.stdout.readline().strip() != 'ready':
                raise RuntimeError('a subprocess did not start')
        master = make_master('udp_multicast', channel, period)
        master.start()
        try:
            time.sleep(0.5)
            elapsed, frames, _, _ = exercise(master, cycles, period, rng)
            result = master_figures(master, 'processes, udp_multicast', rate, elapsed, frames)
        finally:
            master.stop()
        listener.wait(timeout=duration + 30)
        sim.wait(timeout=duration + 30)
        received = json.loads(out.read_text())
    stamps = np.array(received['sync'])
    remote = np.diff(stamps)
    remote = remote[remote < 5 * period]   # drop the gap before/after the run
    result['remote_jitter'] = jitter_stats(remote[-result['cycles']:], period)
    return result


def boot_once(master: BridgeMaster, timeout: float = 10.0) -> dict:
    """Start ``master`` (its drives at factory defaults) and time their boot.

    ``all``: ``start()`` (bus opened, NMT reset communication of every drive) until
    ``wait_for_boot`` returns True, i.e. every drive configured over SDO and NMT started
    (``wait_for_boot`` polls every 5 ms). ``tpdo``: until the master has a TPDO from all
    three drives, the proof that they are operational (up to one SYNC period later).
    ``drives``: each drive's own ``boot_duration`` (NMT reset to NMT start) and
    ``transfers`` its SDO transfers.
    """
    start = time.monotonic()
    master.start()
    if not master.wait_for_boot(timeout):
        failed = [f'node {d.node_id}: {d.boot_state} {d.boot_message}'
                  for d in master.drive_snapshots()]
        raise RuntimeError(f'boot failed or took over {timeout} s: {failed}')
    booted = time.monotonic() - start
    while any(d.position_counts is None for d in master.drive_snapshots()):
        if time.monotonic() - start > timeout:
            raise RuntimeError('no TPDO from every drive after the boot')
        time.sleep(0.0005)
    tpdo = time.monotonic() - start
    snapshots = master.drive_snapshots()
    return {'all': booted, 'tpdo': tpdo, 'drives': [d.boot_duration for d in snapshots],
            'transfers': [d.boot_transfers for d in snapshots]}


def run_boot_in_process(boots: int) -> list[dict]:
    """``boots`` boots of three fresh simulated drives, all in this process (virtual)."""
    results = []
    for _ in range(boots):
        channel = f'boot-{uuid.uuid4().hex[:8]}'
        sim = DriveSimulator(interface='virtual', channel=channel).start()
        master = make_master('virtual', channel, 0.01, logger=QUIET)
        try:
            results.append(boot_once(master))
        finally:
            master.stop()
            sim.stop()
    return results


def run_boot_multiprocess(boots: int) -> list[dict]:
    """``boots`` boots across processes (udp_multicast), a fresh simulator process each."""
    results = []
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for _ in range(boots):
        channel = f'boot-{uuid.uuid4().hex[:8]}'
        sim = subprocess.Popen([sys.executable, '-c', BOOT_SIMULATOR, channel],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                               env=env)
        try:
            if sim.stdout.readline().strip() != 'ready':
                raise RuntimeError('the simulator process did not start')
            master = make_master('udp_multicast', channel, 0.01, logger=QUIET)
            try:
                results.append(boot_once(master))
            finally:
                master.stop()
        finally:
            sim.stdin.close()
            sim.wait(timeout=30)
    return results


def print_boot(setup: str, results: list[dict]) -> None:
    def stats(values) -> str:
        values = np.asarray(values, dtype=float) * 1e3
        return f'median {np.median(values):6.1f} ms, max {values.max():6.1f} ms'
    drives = [t for r in results for t in r['drives']]
    transfers = sorted({tuple(r['transfers']) for r in results})
    verdict = 'met' if max(r['all'] for r in results) <= BOOT_TARGET else 'NOT met (max)'
    print(f'{setup}, {len(results)} boots of three drives from factory defaults:')
    print(f'  start() -> wait_for_boot True (all configured, NMT started): '
          f'{stats([r["all"] for r in results])}  [target <= {BOOT_TARGET * 1e3:.0f} ms: '
          f'{verdict}]')
    print(f'  start() -> a TPDO from every drive (operational):             '
          f'{stats([r["tpdo"] for r in results])}')
    print(f'  per drive boot_duration (NMT reset -> NMT start):             {stats(drives)}')
    print(f'  SDO transfers per drive: {", ".join(str(list(t)) for t in transfers)} '
          f'(total {sum(transfers[0])} per boot of three)')


def layout_bits(layout: PdoLayout) -> tuple[int, int, int]:
    """(frames per SYNC cycle with three drives, worst-case bits per cycle, worst-case
    heartbeat bits per second) of ``layout`` on the simulated drive."""
    rpdos, tpdos = layout.mappings(simulated_drive_object_dictionary(1))
    frames = 1 + 3 * (len(rpdos) + len(tpdos))
    bits = frame_bits(0) + 3 * sum(frame_bits(m.length) for m in (*rpdos, *tpdos))
    heartbeats = 4 * frame_bits(1) / HEARTBEAT_PERIOD   # three drives and the master
    return frames, bits, round(heartbeats)


def run_bus_load(rate: float, layout: PdoLayout, cycles: int, rng: np.random.Generator
                 ) -> dict:
    """Three simulated drives streaming with ``layout``, one process (virtual): frames/s
    and worst-case bits/s the master counted (sent and received)."""
    period = 1.0 / rate
    channel = f'load-{uuid.uuid4().hex[:8]}'
    sim = DriveSimulator(interface='virtual', channel=channel).start()
    master = make_master('virtual', channel, period, pdo_layout=layout, logger=QUIET)
    master.start()
    try:
        if not master.wait_for_boot(10.0):
            raise RuntimeError('boot failed before the bus-load run')
        time.sleep(0.3)
        elapsed, frames, sent, bits = exercise(master, cycles, period, rng)
    finally:
        master.stop()
        sim.stop()
    return {'rate': rate, 'frames_per_s': frames / elapsed, 'bits_per_s': bits / elapsed,
            'frames_per_cycle': frames / max(sent, 1), 'sent_fraction': sent / (elapsed * rate)}


def print_bus_load(cycles: int, rng: np.random.Generator) -> None:
    layouts = (('default: RPDO1 6+RPDO2 4, TPDO1 8 B', DEFAULT_PDO_LAYOUT),
               ('no 0x60B1: RPDO1 6 B, TPDO1 8 B', NO_FEEDFORWARD_PDO_LAYOUT),
               ('old: RPDO1, TPDO1, TPDO2 6 B each', OLD_PDO_LAYOUT))
    print(f'\nBus load, three drives streaming (one process, virtual bus, {cycles} SYNC '
          'cycles per run); worst case = every frame at its longest with bit stuffing '
          '(bridge_master.frame_bits: SYNC 0 B = 55 bits, 6 B = 115, 8 B = 135), plus the '
          f'heartbeats of three drives and the master every {HEARTBEAT_PERIOD * 1e3:.0f} ms')
    header = (f'{"layout":<36}{"rate":>7}{"frames/cycle":>14}{"worst bits/cycle":>18}'
              f'{"worst load":>12}{"meas. frames/s":>16}{"nominal":>9}{"meas. frames/cyc":>18}'
              f'{"meas. load":>12}{"SYNC sent":>11}')
    print(header)
    print('-' * len(header))
    worst = {}
    for name, layout in layouts:
        per_cycle_frames, per_cycle_bits, heartbeat_bits = layout_bits(layout)
        for rate in (500.0, 1000.0):
            load = 100 * (rate * per_cycle_bits + heartbeat_bits) / BITRATE
            worst[(name, rate)] = load
            r = run_bus_load(rate, layout, cycles, rng)
            nominal = rate * per_cycle_frames + 4 / HEARTBEAT_PERIOD
            print(f'{name:<36}{rate:>6.0f}H{per_cycle_frames:>14}{per_cycle_bits:>18}'
                  f'{load:>11.1f}%{r["frames_per_s"]:>16.0f}{nominal:>9.0f}'
                  f'{r["frames_per_cycle"]:>18.2f}{100 * r["bits_per_s"] / BITRATE:>11.1f}%'
                  f'{100 * r["sent_fraction"]:>10.0f}%')
    new, old = worst[(layouts[0][0], 1000.0)], worst[(layouts[2][0], 1000.0)]
    print(f'Worst case at 1 kHz: default layout {new:.1f} % of 1 Mbit/s [target <= '
          f'{BUS_LOAD_TARGET:.0f} %: {"met" if new <= BUS_LOAD_TARGET else "NOT met"}], old '
          f'layout (baseline) {old:.1f} %; ratio {new / old:.2f}. Without heartbeats: '
          f'{100 * 1000 * layout_bits(DEFAULT_PDO_LAYOUT)[1] / BITRATE:.1f} % / '
          f'{100 * 1000 * layout_bits(OLD_PDO_LAYOUT)[1] / BITRATE:.1f} %.')
    print('meas.: frames and worst-case bits the master sent and received, per second of '
          'the run; "SYNC sent": SYNC cycles sent / cycles due (the rest were missed).')


def rpdo_angle(msg) -> float:
    """Target position of an RPDO1 frame, rad."""
    return int.from_bytes(msg.data[2:6], 'little', signed=True) * UNITS.radians_per_count


def run_ros_latency(rate: float, commands: int, rng: np.random.Generator) -> dict:
    """joint_command published by another node → first RPDO carrying it, on the bus."""
    import rclpy
    from rclpy.context import Context
    from canfield_ros.ros.runner import ServiceWorkerExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from canfield_ros.nodes.can_bridge import CanBridgeNode

    period = 1.0 / rate
    from canfield_ros.fieldbus.can_bus import open_bus

    channel = f'bench-{uuid.uuid4().hex[:8]}'
    # The drives in their own process, as hardware would be: on udp_multicast the bridge's
    # process holds only the bridge (and this probe, which publishes without spinning).
    env = dict(os.environ, PYTHONPATH=str(REPO))
    sim = subprocess.Popen([sys.executable, '-c', SIMULATOR, channel, '120'],
                           stdout=subprocess.PIPE, text=True, env=env)
    if sim.stdout.readline().strip() != 'ready':
        raise RuntimeError('the simulator process did not start')
    context = Context()
    rclpy.init(context=context)
    recorder = open_bus('udp_multicast', channel)
    bridge = CanBridgeNode(context=context, parameter_overrides=[
        Parameter('can_interface', value='udp_multicast'),
        Parameter('can_channel', value=channel), Parameter('sync_period', value=period),
        Parameter('max_acceleration', value=[1000.0] * 3),
        Parameter('sync_thread_priority', value=SYNC_PRIORITY)])
    probe = rclpy.create_node('bench_probe', namespace='/canfield', context=context)
    publisher = probe.create_publisher(JointState, 'joint_command', 10)
    executor = ServiceWorkerExecutor(context=context)   # as can_bridge's main() spins it
    executor.add_node(bridge)
    import threading
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    latencies = []
    try:
        time.sleep(1.0)
        outcome = bridge.master.enable(timeout=5.0)
        if not outcome.success:
            raise RuntimeError(outcome.message)
        time.sleep(0.5)
        while publisher.get_subscription_count() == 0:
            time.sleep(0.05)
        low = True
        for _ in range(commands):
            # Small steps, far apart: the stream is at rest when the next command comes.
            time.sleep(rng.uniform(0.05, 0.08))
            previous = None
            while (msg := recorder.recv(timeout=0.0)) is not None:
                if msg.arbitration_id == 0x201:
                    previous = rpdo_angle(msg)
            target = 2.0 if low else 2.01
            low = not low
            sent = time.time()
            publisher.publish(JointState(name=['theta1', 'theta2', 'theta3'],
                                         position=[target] * 3))
            # The first RPDO to node 1 whose target moves toward the new goal.
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                msg = recorder.recv(timeout=0.05)
                if msg is None or msg.arbitration_id != 0x201:
                    continue
                position = rpdo_angle(msg)
                if previous is not None and (position - previous) * (target - previous) > 0:
                    latencies.append(msg.timestamp - sent)
                    break
                previous = position
        internal = bridge.master.command_latencies()
    finally:
        executor.shutdown(timeout_sec=2.0)
        bridge.destroy_node()
        probe.destroy_node()
        sim.terminate()
        sim.wait(timeout=10)
        recorder.shutdown()
        context.try_shutdown()
    return {'rate': rate, 'count': len(latencies),
            'ros': np.percentile(latencies, [50, 99]) * 1e3,
            'internal': np.percentile(internal, [50, 99]) * 1e3}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cycles', type=int, default=10_000,
                        help='SYNC cycles per run (default 10000)')
    parser.add_argument('--rates', type=float, nargs='+', default=[100.0, 500.0, 1000.0])
    parser.add_argument('--multiprocess-rates', type=float, nargs='+', default=[100.0, 500.0])
    parser.add_argument('--no-multiprocess', action='store_true',
                        help='skip the udp_multicast runs')
    parser.add_argument('--ros', action='store_true',
                        help='also measure joint_command → RPDO through a CanBridgeNode')
    parser.add_argument('--ros-commands', type=int, default=400,
                        help='joint_command messages per --ros rate (default 400)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--boots', type=int, default=10,
                        help='boots of three drives per setup for the boot figures (default 10)')
    parser.add_argument('--no-boot', action='store_true', help='skip the boot benchmark')
    parser.add_argument('--no-bus-load', action='store_true',
                        help='skip the bus load of the default and the old PDO layout')
    parser.add_argument('--bus-load-cycles', type=int, default=5000,
                        help='SYNC cycles per bus-load run (default 5000)')
    parser.add_argument('--only-boot-and-load', action='store_true',
                        help='only the boot and bus-load figures (no SYNC jitter runs)')
    parser.add_argument('--sync-priority', type=int, default=0, choices=range(0, 100),
                        metavar='0..99',
                        help="the bridge's sync_thread_priority: 0 = normal scheduling, "
                             '1..99 = SCHED_FIFO for the SYNC thread (and the SYNC listener)')
    args = parser.parse_args(argv)
    global SYNC_PRIORITY
    SYNC_PRIORITY = args.sync_priority
    in_netns = os.environ.get('CANFIELD_NETNS') == '1'
    if (not args.no_multiprocess or args.ros) and not in_netns:
        parser.error('udp_multicast and ROS runs must run inside the private network '
                     'namespace (see the usage above), or pass --no-multiprocess')
    rng = np.random.default_rng(args.seed)
    if not args.no_boot:
        print_boot('one process, virtual bus', run_boot_in_process(args.boots))
        if not args.no_multiprocess:
            print_boot('across processes, udp_multicast (simulator in its own process)',
                       run_boot_multiprocess(args.boots))
    if not args.no_bus_load:
        print_bus_load(args.bus_load_cycles, rng)
    if args.only_boot_and_load:
        return 0
    results = []
    for rate in args.rates:
        results += [lone_thread_floor(rate, args.cycles), run_in_process(rate, args.cycles, rng)]
    if not args.no_multiprocess:
        results += [run_multiprocess(rate, args.cycles, rng)
                    for rate in args.multiprocess_rates]

    per_cycle_frames, per_cycle_bits, heartbeat_bits = layout_bits(DEFAULT_PDO_LAYOUT)
    print(f'\nSYNC jitter = |SYNC interval - period| (ms), {args.cycles} cycles per run, '
          'three simulated drives, a trajectory streaming; sync_thread_priority '
          f'{args.sync_priority}')
    header = (f'{"setup":<37}{"rate":>7}{"cycles":>8}{"missed":>8}{"p50":>8}{"p99":>8}'
              f'{"max":>8}{"rx p99":>8}{"rx max":>8}{"cmd p50":>9}{"cmd p99":>9}'
              f'{"cycle p99":>10}{"frames/s":>10}{"budget":>8}')
    print(header)
    print('-' * len(header))
    for r in results:
        remote = r.get('remote_jitter')
        print(f'{r["setup"]:<37}{r["rate"]:>6.0f}H{r["cycles"]:>8}{r["missed"]:>8}'
              f'{r["jitter"]["p50"]:>8.3f}{r["jitter"]["p99"]:>8.3f}{r["jitter"]["max"]:>8.3f}'
              + (f'{remote["p99"]:>8.3f}{remote["max"]:>8.3f}' if remote else f'{"-":>8}{"-":>8}')
              + f'{r["latency"][0]:>9.3f}{r["latency"][1]:>9.3f}{r["cycle_p99_ms"]:>10.3f}'
              f'{r["frames_per_s"]:>10.0f}{100 * r["frames_per_s"] / FRAME_BUDGET:>7.0f}%')
    print('\nrx: SYNC intervals as received by another process. cmd: command accepted by '
          'the master -> first RPDO carrying it (ms). cycle: SYNC -> last RPDO sent (ms).')
    print('floor: a thread of this process that only sleeps and spins to the same schedule '
          '(at most 10 s); its "missed" are wake-ups half a period late or later, what the '
          'machine alone costs.')
    print(f'Frames per SYNC cycle (default layout): 1 SYNC + 3 RPDO1 + 3 RPDO2 + 3 TPDO1 = '
          f'{per_cycle_frames} (+ heartbeats); worst-case {per_cycle_bits} bits, i.e. '
          f'{(per_cycle_bits * 1000 + heartbeat_bits) / BITRATE * 100:.1f} % of 1 Mbit/s '
          'at 1 kHz with the heartbeats.')
    if args.ros:
        for rate in (100.0, 1000.0):
            r = run_ros_latency(rate, args.ros_commands, rng)
            print(f'joint_command -> RPDO on the bus at {rate:.0f} Hz ({r["count"]} commands): '
                  f'p50 {r["ros"][0]:.3f} ms, p99 {r["ros"][1]:.3f} ms '
                  f'(target <= {1e3 / rate + 2:.1f} ms); received by the bridge -> RPDO p50 '
                  f'{r["internal"][0]:.3f} ms, p99 {r["internal"][1]:.3f} ms')
    return 0


if __name__ == '__main__':
    sys.exit(main())
