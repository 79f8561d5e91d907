"""Drive boot and homing, the master's side: one boot thread per drive, the boot plans,
the SDO channels, homing runs; mixed into :class:`~canfield_ros.fieldbus.bridge_master.BridgeMaster`.

The boot itself (NMT reset, checks, writes, read-back, start) is
:func:`canfield_ros.fieldbus.drive_boot.run_boot`; what it writes is
:func:`canfield_ros.fieldbus.drive_description.boot_plan`. This class decides when a drive boots
(bus opened, an unexpected boot-up frame, recover), keeps each drive's boot state and
runs CiA 402 homing.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as ddesc
from canfield_ros.fieldbus.drive_boot import BootError, BootResult, SdoChannel, run_boot
from canfield_ros.fieldbus.drive_description import BootPlan, BootSettings, DeviceFileError
from canfield_ros.core.setpoint_stream import JOINT_NAMES
from canfield_ros.fieldbus.bridge_state import (SW_HOMING_ATTAINED, SW_HOMING_ERROR, DriveState,
                                       RequestOutcome, counts_from_angle)

if TYPE_CHECKING:
    from canfield_ros.core.setpoint_stream import SetpointStream
    from canfield_ros.fieldbus.bus_link import BusLink
    from canfield_ros.fieldbus.drive_description import PdoLayout

__all__ = ['BootAndHoming']


class BootAndHoming:
    """Boot and homing of the drives (a part of :class:`BridgeMaster`; uses its state)."""

    if TYPE_CHECKING:
        # Declared for the type checker only: BridgeMaster.__init__ sets these, the
        # master or its other parts define the methods.
        sync_period: float
        master_node_id: int
        master_heartbeat_timeout_ms: int
        heartbeat_period_ms: int
        following_error_window: float
        following_error_timeout_ms: int
        boot_timeout: float
        sdo_timeout: float
        sdo_attempts: int
        pdo_layout: PdoLayout
        _logger: Any
        _lock: threading.RLock
        _drives: list[DriveState]
        _stream: SetpointStream
        _halt: bool
        _link: BusLink
        _running: bool
        _cycle: int
        _limit_writes_lock: threading.Lock
        _limits_generation: int
        def _send(self, msg: can.Message) -> bool: ...
        def _count_rx(self, msg: can.Message) -> None: ...
        def _on_other_frame(self, msg: can.Message) -> None: ...

    def _boot_settings(self, d: DriveState, identity: ddesc.Identity) -> BootSettings:
        units = d.units
        limits = self._stream.limits
        ends = sorted((counts_from_angle(units, float(limits.lower[d.motor])),
                       counts_from_angle(units, float(limits.upper[d.motor]))))
        window = min(cp.UINT32_MAX - 1,
                     max(1, round(self.following_error_window / units.radians_per_count)))
        return BootSettings(
            master_node_id=self.master_node_id,
            master_heartbeat_timeout_ms=self.master_heartbeat_timeout_ms,
            heartbeat_period_ms=self.heartbeat_period_ms, sync_period=self.sync_period,
            following_error_window=window,
            following_error_timeout_ms=self.following_error_timeout_ms,
            position_limits_counts=(ends[0], ends[1]), identity=identity,
            extra_writes=tuple(d.config.extra_writes))

    def _plan_for(self, d: DriveState, od: Any) -> tuple[BootPlan, tuple[ddesc.SdoWrite, ...]]:
        """The boot plan and homing writes of ``d`` from its dictionary ``od`` and the
        settings in force (DeviceFileError/ValueError when they do not fit)."""
        node = d.config.node_id
        identity = ddesc.Identity.from_dictionary(od).overridden(*d.config.expected_identity)
        settings = self._boot_settings(d, identity)
        if d.config.homing.needed:
            # An incremental encoder counts from where it was powered up: limits in
            # counts mean nothing (and move the motor at enable) until it is homed,
            # when home_drives writes them.
            settings = dataclasses.replace(
                settings, position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))
        plan = ddesc.boot_plan(od, node, settings, self.pdo_layout)
        homing = ddesc.homing_plan(od, d.config.homing) if d.config.homing.needed else ()
        return plan, homing

    def _prepare_boot(self, d: DriveState) -> None:
        """Read the drive's description and make its boot plan; a problem makes the drive
        ERROR (reported, never started), not the master."""
        node = d.config.node_id
        source = d.config.device_file or 'the built-in simulated drive'
        try:
            od = ddesc.load_object_dictionary(d.config.device_file, node)
            plan, homing = self._plan_for(d, od)
        except (DeviceFileError, ValueError) as error:
            d.plan = None
            d.plan_error = f'node {node} ({source}): {error}'
            d.boot_state, d.boot_message = 'error', d.plan_error
            self._logger.error(f'{JOINT_NAMES[d.motor]}: {d.plan_error}; the drive will '
                               'not be started')
            return
        d.plan, d.plan_error, d.od, d.homing_writes = plan, '', od, homing
        if d.sdo is None or d.sdo.node_id != node:
            d.sdo = SdoChannel(node, od, self._send_frame, timeout=self.sdo_timeout,
                               attempts=self.sdo_attempts)

    def _send_frame(self, cob_id: int, data: bytes) -> bool:
        return self._send(can.Message(arbitration_id=cob_id, is_extended_id=False, data=data))

    def _start_boot(self, d: DriveState, reason: str) -> None:
        """Boot ``d`` in a thread of its own (drives boot in parallel); supersedes a boot
        under way."""
        if d.plan is None:
            # The device file was unusable: read it again (the user may have fixed it),
            # and receive the TPDOs of the new plan.
            self._prepare_boot(d)
            dispatcher = self._link.dispatcher
            if d.plan is not None and dispatcher is not None:
                for mapping in d.plan.tpdos:
                    dispatcher.add_handler(mapping.cob_id(d.config.node_id),
                                           self._make_tpdo_handler(d, mapping))
        with self._lock:
            d.boot_generation += 1
            generation = d.boot_generation
            # A boot (power loss, reset) loses an incremental encoder's reference.
            d.homed = not d.config.homing.needed
            d.position_counts = d.previous_pdo_counts = None
            d.statusword = d.cia402_state = None
            d.velocity_counts = d.torque_per_mille = None
            d.nmt_start_time = -math.inf
            if d.plan is None:
                d.awaiting_bootup = False
                d.boot_state, d.boot_message = 'error', d.plan_error
                return
            d.boot_state, d.boot_message = 'booting', f'booting ({reason})'
            d.awaiting_bootup = True
        threading.Thread(target=self._boot_thread, args=(d, generation), daemon=True,
                         name=f'canfield-boot-{d.config.node_id}').start()

    def _boot_thread(self, d: DriveState, generation: int) -> None:
        node = d.config.node_id
        plan, sdo = d.plan, d.sdo
        assert plan is not None and sdo is not None

        def send_nmt(command: cp.NmtCommand) -> bool:
            return self._send_frame(cp.NMT_COB_ID, cp.encode_nmt(command, node))

        result: BootResult = run_boot(
            plan, sdo, send_nmt=send_nmt, bootup=d.bootup, boot_timeout=self.boot_timeout,
            cancelled=lambda: d.boot_generation != generation or not self._running)
        with self._lock:
            if d.boot_generation != generation:
                return  # superseded by a newer boot
            d.awaiting_bootup = False
            d.boot_transfers, d.boot_duration = result.transfers, result.duration
            d.boot_message = result.message
            d.boot_state = 'configured' if result.success else 'error'
            if result.success:
                d.nmt_state = cp.NmtState.OPERATIONAL
                d.nmt_start_time = time.monotonic()
        if result.success:
            self._logger.info(f'{JOINT_NAMES[d.motor]} (node {node}): {result.message}')
        else:
            self._logger.error(f'{JOINT_NAMES[d.motor]} (node {node}) boot failed: '
                               f'{result.message}; not started (recover boots it again)')

    def wait_for_boot(self, timeout: float) -> bool:
        """Wait until no drive is booting; True if every drive is configured."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                states = [d.boot_state for d in self._drives]
            if 'booting' not in states and 'waiting' not in states:
                return all(state == 'configured' for state in states)
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def _make_sdo_handler(self, d: DriveState) -> Callable[[can.Message], None]:
        def on_sdo_response(msg: can.Message) -> None:
            sdo = d.sdo
            if sdo is not None and sdo.active:
                self._count_rx(msg)
                sdo.on_response(msg)
            else:
                self._on_other_frame(msg)
        return on_sdo_response

    def _write_position_limits(self, writes: list[tuple[DriveState, tuple]], generation: int) -> None:
        """Write new software position limits; one batch at a time, and only the latest
        (an older batch whose thread runs after a newer one would undo it)."""
        with self._limit_writes_lock:
            if generation != self._limits_generation:
                return  # superseded: the newer batch's thread writes the limits in force
            self._write_limit_batch(writes)

    def _write_limit_batch(self, writes: list[tuple[DriveState, tuple]]) -> None:
        for d, limit_writes in writes:
            sdo = d.sdo
            if sdo is None:
                continue
            try:
                for write in limit_writes:
                    sdo.download(write)
            except BootError as error:
                self._logger.error(f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}): new '
                                   f'software position limits not written: {error}')

    def _boots_settling(self) -> bool:
        """A drive is booting, or was configured and has sent no PDO since."""
        return any(d.boot_state == 'booting'
                   or (d.boot_state == 'configured' and d.cia402_state is None)
                   for d in self._drives)

    def _boot_refusal(self, kind: str) -> str:
        """Why ``kind`` cannot enable the drives now ('' if every drive is configured)."""
        unconfigured = [d for d in self._drives if d.boot_state != 'configured']
        if not unconfigured:
            return ''
        reasons = '; '.join(
            f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}) '
            + ('is still booting' if d.boot_state in ('booting', 'waiting')
               else f'failed to boot: {d.boot_message}')
            for d in unconfigured)
        return (f'{kind} refused: the joint needs all three drives configured; {reasons}'
                + ('' if kind == 'recover' else ' (recover boots failed drives again)'))

    def _homing_refusal(self) -> str:
        refusal = self._boot_refusal('homing')
        if refusal:
            return refusal
        if self._halt:
            return 'homing refused: halted (enable first)'
        if not all(d.running for d in self._drives):
            return ('homing refused: the drives are not all enabled (call enable first; '
                    'homing needs OPERATION ENABLED)')
        stream = self._stream
        if stream.trajectory is not None or np.any(stream.velocity != 0.0) or np.any(
                np.abs(stream.goal_position - stream.position) > 1e-9):
            return 'homing refused: the joint is moving (wait until it holds)'
        if any(d.homing for d in self._drives):
            return 'homing refused: homing is already running'
        return ''

    def home_drives(self, timeout: float = 30.0) -> RequestOutcome:
        """Home every drive whose :attr:`DriveConfig.homing` method is not 0, in parallel.

        CiA 402 homing mode: the homing objects and 0x6060 = 6 over SDO, controlword bit
        4 until the statusword reports homing attained (bit 12 with target reached, bit
        10) or a homing error (bit 13), then 0x6060 = 8 again and the setpoint re-seated
        at the measured (now homed) position. Drives with absolute encoders are left
        alone. Refused while the joint moves, while halted, and unless every drive is
        configured and enabled. Blocks the caller up to ``timeout`` seconds.
        """
        with self._lock:
            refusal = self._homing_refusal()
            if refusal:
                return RequestOutcome(False, refusal)
            homed = [d for d in self._drives if d.config.homing.needed]
            if not homed:
                return RequestOutcome(True, 'no drive needs homing (every homing.method is '
                                      '0: absolute encoders keep zero_offset)')
            for d in homed:
                d.homing = 'configuring'
        deadline = time.monotonic() + timeout
        results: dict[int, str] = {}
        threads = [threading.Thread(target=lambda d=d: results.__setitem__(
            d.motor, self._home_one(d, deadline)), name=f'canfield-home-{d.config.node_id}',
            daemon=True) for d in homed]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()) + 5.0)
        failed = [f'{JOINT_NAMES[d.motor]} (node {d.config.node_id}): {results.get(d.motor)}'
                  for d in homed if results.get(d.motor, 'no result') != '']
        if failed:
            return RequestOutcome(False, 'homing failed: ' + '; '.join(failed))
        return RequestOutcome(True, 'homed nodes '
                              f'{[d.config.node_id for d in homed]} (homing attained); back '
                              'in cyclic synchronous position mode, setpoints at the measured '
                              'positions')

    def _home_one(self, d: DriveState, deadline: float) -> str:
        """Home one drive; '' on success, else the reason. Always leaves homing mode."""
        sdo = d.sdo
        assert sdo is not None
        error = ''
        try:
            for write in d.homing_writes:
                sdo.download(write)
            _, confirm = ddesc.mode_writes(d.od, ddesc.MODE_HOMING)
            if sdo.upload(confirm) != ddesc.MODE_HOMING:
                raise BootError('0x6061 does not report homing mode after 0x6060 = 6')
            with self._lock:
                d.homing = 'start'
                start_cycle = self._cycle
            while True:
                with self._lock:
                    word = d.statusword or 0
                    fresh = self._cycle >= start_cycle + 3  # bit 4 went out, TPDO came back
                    state = d.cia402_state
                if fresh and word & SW_HOMING_ERROR:
                    raise BootError(f'the drive reports a homing error (statusword '
                                    f'0x{word:04X}, method {d.config.homing.method})')
                if fresh and word & SW_HOMING_ATTAINED and word & cp.SW_TARGET_REACHED:
                    break
                if state is not cp.Cia402State.OPERATION_ENABLED and fresh:
                    raise BootError(f'the drive left OPERATION ENABLED while homing '
                                    f'({state.name if state else "no state"})')
                if time.monotonic() > deadline:
                    raise BootError(f'homing not attained before the time-out (statusword '
                                    f'0x{word:04X})')
                time.sleep(self.sync_period)
        except BootError as failure:
            error = str(failure)
        finally:
            with self._lock:
                d.homing = 'finishing'
            try:
                write, confirm = ddesc.mode_writes(d.od, cp.MODE_CYCLIC_SYNCHRONOUS_POSITION)
                sdo.download(write)
                if sdo.upload(confirm) != cp.MODE_CYCLIC_SYNCHRONOUS_POSITION:
                    raise BootError('0x6061 does not report CSP after 0x6060 = 8')
            except BootError as failure:
                error = (error + '; ' if error else '') + f'back to CSP: {failure}'
            if not error:
                # Homed: the counts are the machine's now; limit them (see _prepare_boot).
                try:
                    limits = self._boot_settings(d, ddesc.Identity()).position_limits_counts
                    for write in ddesc.position_limit_writes(d.od, *limits):
                        sdo.download(write)
                        read = ddesc.SdoRead(write.address, write.size, write.signed,
                                             write.purpose, write.value)
                        if sdo.upload(read) != write.value:
                            raise BootError(f'{write.address} does not read back '
                                            f'{write.value} after homing')
                except (BootError, DeviceFileError) as failure:
                    error = f'software position limits after homing: {failure}'
            with self._lock:
                d.homing = ''
                d.homed = d.homed or not error
                d.reached = False  # re-enters from the measured (homed) position
                if math.isfinite(d.measured) and self._stream.initialized:
                    self._stream.reset_motor(d.motor, d.measured)
                    # The goal too: the one from before homing is in the old counts.
                    self._stream.hold()
        return error
