#!/usr/bin/env python3
"""Benchmark: steady-state lag of one drive behind a ramp, feed-forward on against off.

Not a test: it prints figures. Two measurements of motor 1 following a ramp of
``--velocity`` rad/s (default 0.05):

- **simulated time** (exact, no bus, no threads): one
  :class:`~canfield_ros.fieldbus.drive_model.SimulatedDrive`, booted with the bridge's boot plan,
  fed SYNC and the RPDOs the bridge would send: the ramp sampled at D + lead after the
  SYNC at D, and with feed-forward its velocity as velocity offset 0x60B1. The lag is
  θ_true − ramp at each SYNC over the last second of a 3 s ramp; it is compared with the
  analytic lag of the first-order position loop (τ = ``lag_time_constant``);
- **real time** on python-can's ``virtual`` bus (in-process): a
  :class:`~canfield_ros.fieldbus.bridge_master.BridgeMaster` streams a linear
  ``submit_trajectory`` ramp to a :class:`~canfield_ros.fieldbus.drive_simulator.DriveSimulator`; the
  drive's true angle, brought up to the simulator's clock under its lock
  (``DriveSimulator.with_drive``), is compared with the trajectory at that time, every few
  ms over the steady part of the ramp. It also prints the bridge's own following error
  (setpoint sent last cycle − measured) in the same window: what the diagnostics see.

Usage::

    .venv/bin/python scripts/bench_tracking_drive.py [--velocity 0.05] [--seconds 4]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
import uuid
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from canfield_ros import canopen_protocol as cp  # noqa: E402
from canfield_ros import drive_description as dd  # noqa: E402
from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig  # noqa: E402
from canfield_ros.fieldbus.drive_model import MotorModelParameters, SimulatedDrive  # noqa: E402
from canfield_ros.nodes.drive_sim import DriveSimulator  # noqa: E402
from canfield_ros.core.setpoint_stream import MotionLimits  # noqa: E402

UNITS = cp.MotorUnits(1048576, 100.0, 1, 0.0)      # config/drives.yaml
PERIOD = 0.01                                       # config/can_bridge.yaml sync_period
TAU = MotorModelParameters().lag_time_constant
THETA0 = 2.0
NODE = 1
MASTER = 127
QUIET = logging.getLogger('bench_tracking_drive')
QUIET.addHandler(logging.NullHandler())
QUIET.propagate = False
#: The default layout without RPDO2: a drive whose velocity offset is not mapped.
NO_OFFSET_LAYOUT = dd.PdoLayout.from_strings([['0x6040', '0x607A']],
                                             [['0x6041', '0x6064', '0x6077']])


# ====================================================================== simulated time
def simulated_lag(velocity: float, lead: float, feed_forward: bool,
                  layout: dd.PdoLayout = dd.DEFAULT_PDO_LAYOUT, seconds: float = 3.0
                  ) -> np.ndarray:
    """θ_true − ramp at each SYNC of the last second of the ramp (rad)."""
    drive = SimulatedDrive(NODE, UNITS, initial_angle=THETA0)
    settings = dd.BootSettings(
        master_node_id=MASTER, master_heartbeat_timeout_ms=300, heartbeat_period_ms=100,
        sync_period=PERIOD, following_error_window=round(0.1 * UNITS.counts_per_radian),
        following_error_timeout_ms=100, position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))
    plan = dd.boot_plan(drive.object_dictionary, NODE, settings, layout)
    for write in plan.writes:
        drive.write_object(write.address.index, write.address.subindex, write.value)
    now = 0.0
    drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START, NODE), now)
    feedback: dict[tuple[int, int], int] = {}
    controlword = 0

    def sync() -> float:
        nonlocal now
        now = round(now + PERIOD, 9)
        drive.poll(now)
        drive.on_frame(cp.heartbeat_cob_id(MASTER), b'\x05', now)
        for cob_id, data in drive.on_frame(cp.SYNC_COB_ID, b'', now):
            for tpdo in plan.tpdos:
                if cob_id == tpdo.cob_id(NODE):
                    feedback.update(zip(((a.index, a.subindex) for a in tpdo.addresses),
                                        tpdo.decode(data)))
        return now

    def send(target: int | None, offset: int) -> None:
        nonlocal controlword
        state = cp.state_from_statusword(feedback.get((0x6041, 0), 0))
        controlword = cp.controlword_toward(state, cp.Cia402State.OPERATION_ENABLED,
                                            previous_controlword=controlword)
        values = {(0x6040, 0): controlword, (0x60B1, 0): offset,
                  (0x607A, 0): feedback.get((0x6064, 0), 0) if target is None else target}
        for rpdo in plan.rpdos:
            drive.on_frame(rpdo.cob_id(NODE), rpdo.encode(
                [values[(a.index, a.subindex)] for a in rpdo.addresses]), now)

    for _ in range(10):
        sync()
        send(None, 0)
    start = sync()
    errors = []
    for _ in range(round(seconds / PERIOD)):
        sample = now + lead
        ramp = THETA0 + velocity * max(0.0, sample - start)
        offset = round(velocity * UNITS.counts_per_radian) if feed_forward else 0
        send(UNITS.counts_from_angle(ramp), offset)
        t = sync()
        errors.append(drive.true_angle - (THETA0 + velocity * max(0.0, t - start)))
    return np.array(errors[-round(1.0 / PERIOD):])


def print_simulated(velocity: float) -> None:
    print(f'Simulated time: one drive (tau = {TAU * 1e3:g} ms, SYNC and interpolation period '
          f'{PERIOD * 1e3:g} ms) behind a {velocity} rad/s ramp; lag = ramp - theta over the '
          'last second of 3 s')
    print(f'{"bridge":<58}{"mean lag":>15}{"max |lag|":>15}{"analytic":>15}')
    rows = (
        ('feedforward false: sample D+T, no velocity offset', PERIOD, False,
         dd.DEFAULT_PDO_LAYOUT, velocity * (TAU + PERIOD)),
        ('feedforward true: sample D+2T, velocity offset 0x60B1', 2 * PERIOD, True,
         dd.DEFAULT_PDO_LAYOUT, 0.0),
        ('feedforward true, 0x60B1 not mapped, drive_lag_time = tau', 2 * PERIOD + TAU,
         False, NO_OFFSET_LAYOUT, 0.0),
        ('feedforward true, 0x60B1 not mapped, drive_lag_time = 0', 2 * PERIOD, False,
         NO_OFFSET_LAYOUT, velocity * TAU))
    for name, lead, feed_forward, layout, analytic in rows:
        lag = -simulated_lag(velocity, lead, feed_forward, layout)
        print(f'{name:<58}{np.mean(lag) * 1e6:>10.3f} urad{np.max(np.abs(lag)) * 1e6:>10.3f} '
              f'urad{analytic * 1e6:>10.3f} urad')


# ====================================================================== real time
def real_time_lag(velocity: float, feedforward: bool, seconds: float) -> dict:
    channel = f'track-{uuid.uuid4().hex[:8]}'
    sim = DriveSimulator(interface='virtual', channel=channel).start()
    master = BridgeMaster(interface='virtual', channel=channel, bitrate=1_000_000,
                          drives=[DriveConfig(n, UNITS) for n in (1, 2, 3)],
                          limits=MotionLimits.uniform(0.35, 3.05, 2.0, 10.0),
                          sync_period=PERIOD, feedforward=feedforward, logger=QUIET)
    master.start()
    try:
        if not master.wait_for_boot(10.0):
            raise RuntimeError('boot failed')
        outcome = master.enable(5.0)
        if not outcome.success:
            raise RuntimeError(f'enable failed: {outcome.message}')
        time.sleep(0.3)
        start = time.monotonic() + 0.1
        hold = [THETA0, THETA0, THETA0]
        end = [THETA0 + velocity * seconds, THETA0, THETA0]
        master.submit_trajectory([0.0, seconds], [hold, end], None, start_time=start)
        lags, following = [], []
        window = (start + 1.0, start + seconds - 0.2)
        while time.monotonic() < window[1]:
            now, angle = sim.with_drive(0, lambda d, t: (d.update(t), t, d.true_angle)[1:])
            if window[0] <= now:
                lags.append(THETA0 + velocity * (now - start) - angle)
                following.append(master.drive_snapshots()[0].following_error)
            time.sleep(0.003)
        return {'lag': np.array(lags), 'following': np.array(following),
                'missed': master.bus_snapshot().missed_syncs}
    finally:
        master.stop()
        sim.stop()


def print_real_time(velocity: float, seconds: float) -> None:
    print(f'\nReal time, virtual bus: BridgeMaster + DriveSimulator, motor 1 on a {velocity} '
          f'rad/s trajectory for {seconds:g} s; lag = trajectory(t) - true angle(t), sampled '
          'every ~3 ms from 1 s after the start')
    print(f'{"bridge":<22}{"samples":>9}{"mean lag":>14}{"median |lag|":>15}{"p99 |lag|":>14}'
          f'{"bridge following error":>26}{"missed SYNC":>13}')
    for feedforward in (False, True):
        r = real_time_lag(velocity, feedforward, seconds)
        lag = r['lag']
        print(f'{"feedforward " + str(feedforward).lower():<22}{len(lag):>9}'
              f'{np.mean(lag) * 1e3:>10.4f} mrad{np.median(np.abs(lag)) * 1e3:>10.4f} mrad'
              f'{np.percentile(np.abs(lag), 99) * 1e3:>10.4f} mrad'
              f'{np.mean(r["following"]) * 1e3:>21.3f} mrad{r["missed"]:>13}')
    print('bridge following error: mean of the setpoint sent last cycle - measured '
          '(the diagnostics\' figure) in the same window.')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--velocity', type=float, default=0.05, help='ramp, rad/s')
    parser.add_argument('--seconds', type=float, default=4.0,
                        help='length of the real-time ramp, s')
    parser.add_argument('--no-real-time', action='store_true',
                        help='only the simulated-time figures')
    args = parser.parse_args(argv)
    print_simulated(args.velocity)
    if not args.no_real_time:
        print_real_time(args.velocity, args.seconds)
    return 0


if __name__ == '__main__':
    sys.exit(main())
