"""The cyclic exchange of the master: the SYNC thread (absolute-deadline schedule,
missed cycles skipped, never sent in a burst), each cycle's RPDOs from the setpoint
stream, and the decoding of the TPDOs; mixed into
:class:`~canfield_ros.fieldbus.bridge_master.BridgeMaster`.
"""
from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus.drive_description import PdoMapping
from canfield_ros.core.setpoint_stream import JOINT_NAMES
from canfield_ros.fieldbus.bridge_state import (CONTROLWORD, CW_HOMING_START, STALE_PERIODS,
                                       TARGET_POSITION, TPDO_FIELDS, VELOCITY_ACTUAL,
                                       VELOCITY_OFFSET, CycleSample, DriveState,
                                       angle_from_counts, counts_from_angle)

if TYPE_CHECKING:
    from canfield_ros.core.setpoint_stream import SetpointStream
    from canfield_ros.fieldbus.bridge_state import Throttle
    from canfield_ros.fieldbus.bridge_statistics import CycleStatistics
    from canfield_ros.fieldbus.bus_link import BusLink

__all__ = ['CyclicExchange', 'drive_controlword', 'describe_missed_syncs',
           'velocity_offset_counts']

# Spin (instead of sleep) for the last part of a wait: sleep overshoots by ~0.1 ms.
SPIN_SECONDS = 0.0003


# How long before its deadline a cycle is computed (at most a quarter period).
COMPUTE_LEAD_SECONDS = 0.0004
# A SYNC gap at least this long restarts the setpoints from where the drives stand (s):
# about three time constants of a drive's position loop, after which it has stopped.
RESEAT_GAP_SECONDS = 0.05


def drive_controlword(state: cp.Cia402State | None, *, enable: bool, fault_reset: bool,
                      previous_controlword: int, halt: bool) -> int:
    """Controlword the master sends a drive this cycle.

    Parameters
    ----------
    state : Cia402State or None
        State the drive reports (None: not reported yet).
    enable : bool
        The drive is wanted in OPERATION ENABLED (walk up one step per cycle).
    fault_reset : bool
        A fault reset was asked for: in FAULT, make 0→1 edges of bit 7.
    previous_controlword : int
        What was sent last (for the edge).
    halt : bool
        Set bit 8 (halt).

    Returns
    -------
    int
        Controlword (u16).
    """
    if state is None:
        word = cp.CW_DISABLE_VOLTAGE
    elif state is cp.Cia402State.FAULT:
        if fault_reset:
            word = cp.controlword_toward(state, previous_controlword=previous_controlword)
        else:
            word = cp.CW_DISABLE_VOLTAGE
    elif enable:
        word = cp.controlword_toward(state, cp.Cia402State.OPERATION_ENABLED,
                                     previous_controlword=previous_controlword)
    else:
        # Disable voltage is legal from every state and ends in SWITCH ON DISABLED.
        word = cp.CW_DISABLE_VOLTAGE
    if halt:
        word |= cp.CW_HALT_BIT
    return word


def velocity_offset_counts(counts_per_radian: float, velocity: float) -> int:
    """Velocity offset 0x60B1 (counts/s, saturated to i32) for a setpoint velocity in
    rad/s of θ (``counts_per_radian`` signed, as :class:`~canfield_ros.fieldbus.canopen_protocol.
    MotorUnits`); 0 for a non-finite velocity."""
    counts = velocity * counts_per_radian
    if not math.isfinite(counts):
        return 0
    return max(cp.INT32_MIN, min(cp.INT32_MAX, round(counts)))


def describe_missed_syncs(late: float, period: float, skipped: int, total: int) -> str:
    """Log text of skipped SYNC cycles. ``late`` (s) is how late the SYNC thread woke for
    its deadline; below half a period the cycle was skipped because the previous SYNC went
    out late and this one would have followed it too closely."""
    if late >= period / 2:
        cause = f'SYNC thread woke {late * 1e3:.1f} ms late'
    else:
        cause = ('the previous SYNC went out late and this one would have followed it '
                 f'within {period / 4 * 1e3:.2g} ms')
    return f'{cause}: {skipped} SYNC cycle(s) skipped ({total} in total)'


class CyclicExchange:
    """SYNC, RPDOs and TPDOs of every cycle (a part of :class:`BridgeMaster`)."""

    if TYPE_CHECKING:
        # Declared for the type checker only: BridgeMaster.__init__ sets these, the
        # master or its other parts define the methods.
        sync_period: float
        master_node_id: int
        master_heartbeat_period: float
        setpoint_lead: float
        streams_velocity_offset: bool
        sync_priority: int
        _logger: Any
        _lock: threading.RLock
        _drives: list[DriveState]
        _stream: SetpointStream
        _halt: bool
        _throttle: Throttle
        _link: BusLink
        _running: bool
        _cycle: int
        _statistics: CycleStatistics
        _enable_timeout: float
        _cycle_condition: threading.Condition
        _pending_command_time: float | None
        _last_sample: CycleSample | None
        _worst_lateness: float
        _next_heartbeat: float
        _resume_after_gap: bool
        _sync_scheduling: str
        def _send(self, msg: can.Message) -> bool: ...
        def _count_rx(self, msg: can.Message) -> None: ...
        def _bad_frame(self, kind: str, msg: can.Message, detail: str) -> None: ...
        def _try_open_bus(self) -> bool: ...
        def _process_requests(self, now: float) -> None: ...

    def _make_tpdo_handler(self, d: DriveState, mapping: PdoMapping
                           ) -> Callable[[can.Message], None]:
        mapped = [(TPDO_FIELDS.get(entry.address), i) for i, entry in enumerate(mapping.entries)]
        fields = [(name, i) for name, i in mapped if name is not None]
        status_at = next((i for name, i in fields if name == 'statusword'), None)
        has_position = any(name == 'position_counts' for name, _ in fields)
        estimate_velocity = has_position and all(
            VELOCITY_ACTUAL not in m.addresses for m in (d.plan.tpdos if d.plan else ()))
        period = self.sync_period

        def on_tpdo(msg: can.Message) -> None:
            self._count_rx(msg)
            try:
                values = mapping.decode(msg.data)
            except cp.ProtocolError as error:
                self._bad_frame('wrong_length', msg, str(error))
                return
            state = None
            if status_at is not None:
                try:
                    state = cp.state_from_statusword(values[status_at])
                except cp.ProtocolError as error:
                    self._bad_frame('invalid_statusword', msg, str(error))
                    return
            now = time.monotonic()
            with self._lock:
                for name, i in fields:
                    setattr(d, name, values[i])
                if state is not None:
                    d.cia402_state = state
                    d.pdo_time = now
                if estimate_velocity:
                    # No velocity actual mapped: the difference of two positions, over
                    # the whole number of SYNC periods between them. The frames' own
                    # timestamps (taken when they reached the bus or the socket), not when
                    # this thread got to them: a receive thread held up handles two TPDOs
                    # back to back that the drive sampled a stall apart.
                    stamp = msg.timestamp if msg.timestamp > 0 else time.time()
                    previous, d.previous_pdo_counts = d.previous_pdo_counts, d.position_counts
                    elapsed, d.previous_pdo_time = stamp - d.previous_pdo_time, stamp
                    if previous is None or d.position_counts is None:
                        d.velocity_counts = None
                    else:
                        periods = max(1, round(elapsed / period))
                        d.velocity_counts = (d.position_counts - previous) / (periods * period)
        return on_tpdo

    def _apply_sync_priority(self) -> None:
        """Ask for SCHED_FIFO for the calling (SYNC) thread when configured."""
        if self.sync_priority == 0:
            self._sync_scheduling = 'normal'
            return
        try:
            # pid 0 is the calling thread on Linux: only the SYNC thread changes.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.sync_priority))
        except (AttributeError, OSError) as error:  # AttributeError: not Linux
            reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
            self._sync_scheduling = f'normal (SCHED_FIFO {self.sync_priority} refused: {reason})'
            self._logger.warning(
                f'SYNC thread: SCHED_FIFO priority {self.sync_priority} refused ({reason}); '
                'running with normal scheduling (grant CAP_SYS_NICE or an rtprio limit, '
                'or set sync_thread_priority to 0)')
            return
        self._sync_scheduling = f'SCHED_FIFO priority {self.sync_priority}'

    def _sync_loop(self) -> None:
        self._apply_sync_priority()
        period = self.sync_period
        clock = time.monotonic
        # The cycle is computed just before its deadline, so that SYNC and the RPDOs go
        # out back to back at the deadline, before the receivers wake up and compete
        # for the GIL; a command is carried by the next SYNC at most one period later.
        lead = min(COMPUTE_LEAD_SECONDS, period / 4.0)
        deadline = clock() + period
        last_sent = -math.inf
        while self._running:
            remaining = deadline - lead - clock()
            if remaining > SPIN_SECONDS:
                time.sleep(remaining - SPIN_SECONDS)
            now = clock()
            late = now - deadline
            if late > self._worst_lateness:
                self._worst_lateness = late
            if late >= period / 2 or deadline < last_sent + period / 4:
                # Too late for this cycle: skip to the next deadline on the same grid
                # (never drift) that is not too close to the last SYNC (never burst),
                # and count the cycles left out.
                earliest = max(now, last_sent + period / 4)
                skipped = max(1, math.ceil((earliest - deadline) / period))
                self._statistics.record_missed(skipped)
                if skipped * period >= RESEAT_GAP_SECONDS:
                    # Long enough for the drives to have slowed down at their last
                    # targets: the next cycle restarts the stream from there. Shorter gaps
                    # (a busy machine skips one or two cycles often) leave it alone, or
                    # every slew would crawl from rest again and again.
                    self._resume_after_gap = True
                deadline += skipped * period
                if self._throttle('missed-sync'):
                    self._logger.warning(describe_missed_syncs(late, period, skipped,
                                                           self._statistics.missed))
                continue
            try:
                self._link.check_health(clock(), self._try_open_bus)
                messages, sample, carried = self._compute_cycle(deadline)
                while clock() < deadline:
                    pass
                last_sent = clock()
                self._emit_cycle(last_sent, messages, sample, carried)
            except Exception as error:  # noqa: BLE001 - the SYNC thread must survive
                # Never let one bad cycle stop the bus master; report it loudly.
                if self._throttle('cycle-error'):
                    self._logger.error(f'SYNC cycle failed: {type(error).__name__}: {error}')
            deadline += period

    def _emit_cycle(self, now: float, messages: list[can.Message], sample: CycleSample,
                    carried: float | None) -> None:
        """Send SYNC, the cycle's RPDOs and (when due) the master heartbeat."""
        bus_up = self._link.up
        sent = False
        if bus_up:
            sent = self._send(can.Message(arbitration_id=cp.SYNC_COB_ID, is_extended_id=False,
                                          data=b''))
            if sent:
                self._statistics.record_sync(self._cycle, now)
            for msg in messages:
                self._send(msg)
            if carried is not None and messages:
                self._statistics.record_latency(time.monotonic() - carried)
            if now >= self._next_heartbeat:
                self._next_heartbeat = now + self.master_heartbeat_period
                self._send(can.Message(arbitration_id=cp.heartbeat_cob_id(self.master_node_id),
                                       is_extended_id=False,
                                       data=cp.encode_heartbeat(cp.NmtState.OPERATIONAL)))
            self._statistics.record_duration(self._cycle, time.monotonic() - now)
        self._cycle += 1
        if not sent:
            return  # no SYNC, no feedback: nothing new to publish
        with self._cycle_condition:
            self._last_sample = sample
            self._cycle_condition.notify_all()

    def _compute_cycle(self, deadline: float
                       ) -> tuple[list[can.Message], CycleSample, float | None]:
        """Process requests, walk drives and step the stream.

        Returns the RPDOs to send, the cycle sample, and the receive time of the command
        these RPDOs are the first to carry (or None).
        """
        now = time.monotonic()
        with self._lock:
            carried, self._pending_command_time = self._pending_command_time, None
            self._process_requests(now)
            stream = self._stream
            measured = np.array([d.measured for d in self._drives])
            if not stream.initialized and np.all(np.isfinite(measured)):
                stream.reset(measured)
            for d in self._drives:
                # The target the drive works on now is the one sent last cycle.
                d.previous_setpoint = (angle_from_counts(d.units, d.target_counts)
                                       if d.target_counts is not None else math.nan)
                if d.nmt_state is cp.NmtState.PRE_OPERATIONAL:
                    self._nmt_start(d, now)
                if d.wanted and d.reached \
                        and d.cia402_state is not cp.Cia402State.OPERATION_ENABLED:
                    self._drop_out(d)
                if d.wanted and d.cia402_state is cp.Cia402State.OPERATION_ENABLED:
                    d.reached = True
                if not d.wanted or d.reached:
                    d.wanted_since = math.inf
                elif d.wanted_since == math.inf:
                    d.wanted_since = now
                elif now - d.wanted_since > self._enable_timeout and not d.dropped_out \
                        and not d.homing:
                    # Wanted enabled, never got there: the controller must know.
                    state = d.cia402_state.name if d.cia402_state else 'no state reported'
                    d.dropped_out = (f'not OPERATION ENABLED {now - d.wanted_since:.1f} s '
                                     f'after enable ({state}): call recover')
                if not d.running and math.isfinite(measured[d.motor]):
                    stream.reset_motor(d.motor, float(measured[d.motor]))
            if self._resume_after_gap:
                # The SYNC thread was stopped (the process late): the drives held their
                # last targets and slowed down, or stopped, there. Restart each setpoint
                # at that target with the velocity the drive has now, so the stream
                # accelerates under the limits instead of going on at the speed it had
                # and leaving the drives a following error behind (and, after a short
                # gap, does not brake a drive that is still moving).
                self._resume_after_gap = False
                for d in self._drives:
                    if d.running and math.isfinite(d.previous_setpoint):
                        velocity = (d.velocity_counts / d.units.counts_per_radian
                                    if d.velocity_counts is not None
                                    and now - d.pdo_time <= STALE_PERIODS * self.sync_period
                                    else 0.0)
                        stream.reset_motor(d.motor, d.previous_setpoint, velocity)
            if stream.initialized:
                # The RPDO sent now takes effect at the next SYNC; with feed-forward the
                # drive reaches it one interpolation period later (setpoint_lead).
                setpoint, setpoint_velocity = stream.step(deadline + self.setpoint_lead)
            else:
                setpoint = stream.position
                setpoint_velocity = stream.velocity
            messages = []
            for d in self._drives:
                word = drive_controlword(d.cia402_state, enable=d.wanted,
                                         fault_reset=d.reset_requested,
                                         previous_controlword=d.controlword or 0,
                                         halt=self._halt)
                if d.homing == 'start' and d.cia402_state is cp.Cia402State.OPERATION_ENABLED:
                    word |= CW_HOMING_START
                if d.position_counts is None or not math.isfinite(setpoint[d.motor]):
                    d.target_counts = None
                    continue
                offset = 0
                if d.running:
                    target = counts_from_angle(d.units, float(setpoint[d.motor]))
                    if self.streams_velocity_offset and not self._halt:
                        offset = velocity_offset_counts(d.units.counts_per_radian,
                                                        float(setpoint_velocity[d.motor]))
                else:
                    # Not following targets yet: stream exactly what the drive reports.
                    target = d.position_counts
                d.target_counts = target
                d.controlword = word
                assert d.plan is not None  # a drive without a plan reports no position
                node = d.config.node_id
                values = {CONTROLWORD: word, TARGET_POSITION: target, VELOCITY_OFFSET: offset}
                for mapping in d.plan.rpdos:
                    messages.append(can.Message(
                        arbitration_id=mapping.cob_id(node), is_extended_id=False,
                        data=mapping.encode([values[a] for a in mapping.addresses])))
            streamed = np.array([
                angle_from_counts(d.units, d.target_counts) if d.target_counts is not None
                else math.nan for d in self._drives])
            # A drive whose last TPDO is older than 2.5 periods has not answered the last
            # two SYNCs: its velocity and torque are unknown now (NaN), not "at rest"
            # (stale values are no evidence of a stall).
            fresh = [now - d.pdo_time <= STALE_PERIODS * self.sync_period
                     for d in self._drives]
            sample = CycleSample(
                cycle=self._cycle + 1, time=now, measured_position=measured,
                measured_velocity=np.array([
                    d.velocity_counts / d.units.counts_per_radian
                    if d.velocity_counts is not None and fresh[d.motor] else math.nan
                    for d in self._drives]),
                torque_per_mille=np.array([
                    d.torque_per_mille if d.torque_per_mille is not None and fresh[d.motor]
                    else math.nan for d in self._drives], dtype=np.float64),
                setpoint=streamed,
                setpoint_velocity=np.where(np.isfinite(streamed), setpoint_velocity, np.nan))
            return messages, sample, carried

    def _drop_out(self, d: DriveState) -> None:
        d.wanted = d.reached = False
        emcy = ''
        if d.last_emcy is not None and d.emcy_active:
            emcy = f'; last EMCY 0x{d.last_emcy.error_code:04X} {d.last_emcy.description}'
        state = d.cia402_state.name if d.cia402_state else 'unknown'
        d.dropped_out = f'left OPERATION ENABLED ({state}): call recover'
        self._logger.error(f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}) left OPERATION '
                           f'ENABLED, now {state}{emcy}: its setpoint follows the measured '
                           'position until recover')

    def _nmt_start(self, d: DriveState, now: float) -> None:
        """NMT start a configured drive that is not OPERATIONAL (at most every 0.5 s)."""
        if d.boot_state != 'configured':
            return  # only its boot starts it
        if d.nmt_state is not cp.NmtState.OPERATIONAL and now - d.nmt_start_time > 0.5:
            d.nmt_start_time = now
            self._send(can.Message(arbitration_id=cp.NMT_COB_ID, is_extended_id=False,
                                   data=cp.encode_nmt(cp.NmtCommand.START, d.config.node_id)))
