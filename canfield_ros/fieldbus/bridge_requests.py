"""Request sequencing of the master: enable, disable, halt, recover, carried out by the
SYNC thread between cycles; mixed into :class:`~canfield_ros.fieldbus.bridge_master.BridgeMaster`.

A caller's thread submits a request and waits for its outcome; the SYNC thread applies
requests one at a time, in order, so a halt reaches every drive in the same cycle.
"""
from __future__ import annotations

import collections
import math
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus.bridge_state import DriveState, PendingRequest, RequestOutcome

if TYPE_CHECKING:
    from canfield_ros.core.setpoint_stream import SetpointStream

__all__ = ['RequestSequencing']


class RequestSequencing:
    """State-change requests (a part of :class:`BridgeMaster`; uses its state)."""

    if TYPE_CHECKING:
        # Declared for the type checker only: BridgeMaster.__init__ sets these, the
        # master or its other parts define the methods.
        following_error_fault: float
        _lock: threading.RLock
        _drives: list[DriveState]
        _stream: SetpointStream
        _requests: collections.deque[PendingRequest]
        _running: bool
        _cycle: int
        @property
        def running(self) -> bool:
            """True between the master's start and stop."""
        def _boot_refusal(self, kind: str) -> str: ...
        def _boots_settling(self) -> bool: ...
        def _nmt_start(self, d: DriveState, now: float) -> None: ...
        def _start_boot(self, d: DriveState, reason: str) -> None: ...

    # ------------------------------------------------------------------ state requests
    def _submit(self, kind: str, timeout: float) -> PendingRequest:
        request = PendingRequest(kind, time.monotonic() + timeout)
        with self._lock:
            if kind in ('enable', 'recover'):
                self._enable_timeout = float(timeout)
            if not self.running or not self._running:
                request.finish(False, 'the CAN master is not running')
            else:
                self._requests.append(request)
        return request

    def _wait(self, kind: str, timeout: float) -> RequestOutcome:
        request = self._submit(kind, timeout)
        request.done.wait(timeout + 1.0)
        if request.outcome is None:
            return RequestOutcome(False, f'{kind}: no answer from the SYNC thread')
        return request.outcome

    def enable(self, timeout: float = 2.0) -> RequestOutcome:
        """NMT start where needed, walk every drive to OPERATION ENABLED, clear a halt.

        The setpoint of each drive starts at its measured position. Drives in FAULT are
        not reset (use :meth:`recover`). Blocks the caller (not the SYNC thread) up to
        ``timeout`` seconds.
        """
        return self._wait('enable', timeout)

    def disable(self, timeout: float = 2.0) -> RequestOutcome:
        """Take every drive to SWITCH ON DISABLED (disable voltage)."""
        return self._wait('disable', timeout)

    def halt(self, timeout: float = 1.0) -> RequestOutcome:
        """Set the halt bit (8) of every drive in the same SYNC cycle; the setpoint stops."""
        return self._wait('halt', timeout)

    def recover(self, timeout: float = 3.0) -> RequestOutcome:
        """Fault-reset faulted drives (0→1 edge of bit 7) and re-enable all from measured."""
        return self._wait('recover', timeout)

    def request_enable(self, timeout: float = 2.0) -> threading.Event:
        """Start an :meth:`enable` without waiting; returns an event set when it is done."""
        return self._submit('enable', timeout).done

    # ------------------------------------------------------------------ requests
    def _process_requests(self, now: float) -> None:
        while self._requests:
            request = self._requests[0]
            if not request.applied:
                self._apply(request, now)
                request.applied = True
            if request.outcome is None:
                self._check_done(request, now)
            if request.outcome is None:
                return  # later requests wait until this one finishes
            self._requests.popleft()

    def _apply(self, request: PendingRequest, now: float) -> None:
        stream = self._stream
        if request.kind == 'halt':
            self._halt = True
            if stream.initialized:
                stream.halt()
            request.finish(True, f'halt bit set on nodes '
                           f'{[d.config.node_id for d in self._drives]} in SYNC cycle '
                           f'{self._cycle}; setpoints stop and hold')
        elif request.kind == 'disable':
            self._halt = False
            for d in self._drives:
                d.wanted = d.reached = d.reset_requested = False
                d.dropped_out = ''
            if stream.initialized:
                stream.hold()
        elif request.kind in ('enable', 'recover'):
            if request.kind == 'recover':
                for d in self._drives:
                    if d.boot_state in ('error', 'waiting'):
                        self._start_boot(d, 'recover')
            if self._boots_settling():
                # Boots under way (start-up, a reboot, recover): enable once they end and
                # the drives have reported their state (a fault to reset, a position).
                request.phase = 'boot'
                return
            self._apply_enable(request, now)

    def _apply_enable(self, request: PendingRequest, now: float) -> None:
        refusal = self._boot_refusal(request.kind)
        if refusal:
            request.finish(False, refusal)
            return
        stream = self._stream
        was_halted = self._halt
        self._halt = False
        recover = request.kind == 'recover'
        for d in self._drives:
            self._nmt_start(d, now)
            if d.cia402_state is cp.Cia402State.FAULT and not recover:
                request.notes.append(f'node {d.config.node_id} is in FAULT'
                                     + (f' (EMCY 0x{d.last_emcy.error_code:04X} '
                                        f'{d.last_emcy.description})' if d.last_emcy
                                        and d.emcy_active else '')
                                     + ': call recover')
                continue
            if recover:
                d.reset_requested = d.cia402_state in (cp.Cia402State.FAULT,
                                                       cp.Cia402State.FAULT_REACTION_ACTIVE)
                if not d.reset_requested:
                    # An EMCY the drive did not fault on (it stayed enabled) is
                    # acknowledged by recover, as a fault reset clears a faulted one; the
                    # drive sends a new EMCY if the cause is still there.
                    d.emcy_active = False
                if d.running and abs(d.previous_setpoint - d.measured) \
                        > self.following_error_fault:
                    # Enabled but not following (e.g. an unreported blockage):
                    # restart it from where it is.
                    d.reached = False
                    stream.reset_motor(d.motor, d.measured)
            d.wanted = True
            d.dropped_out = ''
        if stream.initialized:
            measured = np.array([d.measured for d in self._drives])
            if was_halted or not any(d.running for d in self._drives):
                if np.all(np.isfinite(measured)):
                    stream.reset(measured)
            else:
                # A motor that is not running was stepped toward the old goal this cycle
                # after its reset to the measured position; hold it where it stands, not
                # where that step would brake to (2·a·dt² further).
                for d in self._drives:
                    if not d.running and math.isfinite(d.measured):
                        stream.reset_motor(d.motor, d.measured)
                stream.hold()

    def _check_done(self, request: PendingRequest, now: float) -> None:
        if request.kind == 'disable':
            left = [d for d in self._drives
                    if d.cia402_state is cp.Cia402State.OPERATION_ENABLED]
            if not left:
                request.finish(True, 'all drives disabled (voltage disabled)')
            elif now > request.deadline:
                request.finish(False, 'still in OPERATION ENABLED after the time-out: nodes '
                               f'{[d.config.node_id for d in left]}')
            return
        if request.kind in ('enable', 'recover') and request.phase == 'boot':
            if self._boots_settling():
                if now > request.deadline:
                    request.finish(False, f'{request.kind} timed out while drives boot: '
                                   + '; '.join(
                                       f'node {d.config.node_id}: {d.boot_message}'
                                       if d.boot_state == 'booting' else
                                       f'node {d.config.node_id}: configured, but sends no '
                                       'PDOs (check its TPDO configuration)'
                                       for d in self._drives
                                       if d.boot_state == 'booting' or (
                                           d.boot_state == 'configured'
                                           and d.cia402_state is None)))
                return
            request.phase = ''
            self._apply_enable(request, now)
            return
        if request.kind in ('enable', 'recover'):
            wanted = [d for d in self._drives if d.wanted]
            for d in self._drives:
                if d.reset_requested and d.cia402_state not in (
                        cp.Cia402State.FAULT, cp.Cia402State.FAULT_REACTION_ACTIVE):
                    d.reset_requested = False
                    d.emcy_active = False
                if d.wanted and d.cia402_state is cp.Cia402State.OPERATION_ENABLED:
                    d.reached = True
            pending = [d for d in wanted if not d.running]
            if not pending:
                enabled = [d.config.node_id for d in wanted]
                verb = 'recovered and enabled' if request.kind == 'recover' else 'enabled'
                if request.notes:
                    request.finish(False, f'nodes {enabled} {verb}; ' + '; '.join(request.notes))
                else:
                    request.finish(True, f'nodes {enabled} {verb} (OPERATION ENABLED); '
                                   'setpoints start at the measured positions')
            elif now > request.deadline:
                states = ', '.join(self._describe_drive(d) for d in pending)
                request.finish(False, f'{request.kind} timed out: {states}'
                               + ('; ' + '; '.join(request.notes) if request.notes else ''))

    def _describe_drive(self, d: DriveState) -> str:
        if d.boot_state != 'configured':
            return (f'node {d.config.node_id} not configured ({d.boot_state}: '
                    f'{d.boot_message})')
        if d.position_counts is None:
            nmt = d.nmt_state.name if d.nmt_state is not None else 'no heartbeat'
            return f'node {d.config.node_id} sends no PDOs (NMT {nmt})'
        state = d.cia402_state.name if d.cia402_state is not None else 'unknown'
        text = f'node {d.config.node_id} in {state}'
        if d.last_emcy is not None and d.emcy_active:
            text += f' (EMCY 0x{d.last_emcy.error_code:04X} {d.last_emcy.description})'
        return text
