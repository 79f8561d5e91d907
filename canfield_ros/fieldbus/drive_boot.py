"""Boot of one CiA 402 drive by the bridge: NMT reset, checks and configuration over SDO.

:class:`SdoChannel` is an SDO client for one node on a bus the bridge already owns: the
``canopen`` library's :class:`canopen.sdo.SdoClient` (expedited and segmented transfers,
time-out and retries) with its requests sent through the bridge's own send function
(counted like every frame) and its responses fed from the bridge's frame dispatcher, so
the bus keeps its one Notifier. Every failure raises :class:`BootError` whose text names
the object, the value and, for an abort, the code with its CiA 301 meaning.

:func:`run_boot` carries out one drive's boot: NMT reset communication, wait for the
boot-up frame, then the :class:`~canfield_ros.fieldbus.drive_description.BootPlan` (device type
and identity checks, the writes, the read-back), then NMT start. It blocks its calling
thread (never the dispatcher's: that thread delivers the SDO responses); the master runs
one boot thread per drive so that the drives boot in parallel.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
from canopen import objectdictionary as cod
from canopen.sdo import SdoAbortedError, SdoClient, SdoCommunicationError

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus.drive_description import (BootPlan, SdoRead, SdoWrite, describe_sdo_abort,
                                            format_address)
from canfield_ros.core.validation import show

__all__ = ['BootError', 'BootResult', 'SdoChannel', 'run_boot']


# SDO server command specifiers (bits 5-7) of answers that name their object.
_INITIATE_OR_ABORT = frozenset({0x40, 0x60, 0x80})


class BootError(RuntimeError):
    """A drive's boot failed; the message says what, on which object, and why."""


class BootCancelled(BootError):
    """The boot was superseded (the drive booted again, the bus closed)."""


@dataclass(frozen=True)
class BootResult:
    """Outcome of one boot.

    Attributes
    ----------
    success : bool
        The drive is configured and NMT started.
    message : str
        What was done, or the error.
    transfers : int
        SDO transfers completed.
    duration : float
        Seconds from the NMT reset to the end.
    """

    success: bool
    message: str
    transfers: int
    duration: float


class _Network:
    """The part of :class:`canopen.Network` an :class:`SdoClient` uses: sending."""

    def __init__(self, send: Callable[[int, bytes], bool]) -> None:
        self._send = send

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if not self._send(can_id, bytes(data)):
            raise can.CanError(f'SDO request on COB-ID 0x{can_id:03X} could not be sent')


class SdoChannel:
    """SDO client of one drive over the bridge's bus.

    Parameters
    ----------
    node_id : int
        The drive (requests on 0x600 + id, responses on 0x580 + id).
    od : canopen.ObjectDictionary
        The drive's dictionary (sizes of uploads).
    send : callable
        ``send(cob_id, data) -> bool``, the bridge's sender.
    timeout : float
        Response time-out of one request, s.
    attempts : int
        Attempts per request (1 = no retry) before a time-out is reported.
    """

    def __init__(self, node_id: int, od: cod.ObjectDictionary,
                 send: Callable[[int, bytes], bool], *, timeout: float = 0.3,
                 attempts: int = 3) -> None:
        self.node_id = cp.validate_node_id(node_id)
        if not (isinstance(attempts, int) and attempts >= 1):
            raise ValueError(f'sdo attempts = {show(attempts)} must be an integer >= 1')
        if not (isinstance(timeout, (int, float)) and 0 < timeout <= 10):
            raise ValueError(f'sdo_timeout = {show(timeout)} s must be in (0, 10]')
        self._client = SdoClient(cp.sdo_rx_cob_id(node_id), cp.sdo_tx_cob_id(node_id), od)
        self._client.network = _Network(send)  # type: ignore[assignment]
        self._client.RESPONSE_TIMEOUT = float(timeout)
        self._client.MAX_RETRIES = attempts
        self._client.RETRY_DELAY = 0.0
        self._lock = threading.Lock()
        self.transfers = 0
        self.active = False
        self.stale_responses = 0
        self._current: tuple[int, int] | None = None

    def on_response(self, msg: can.Message) -> None:
        """Feed one frame of 0x580 + id (from the dispatcher thread).

        An initiate response or abort that names another object than the transfer under
        way is a late answer to an earlier, retried request: it is dropped (and counted in
        :attr:`stale_responses`). canopen's client does not check the object of an
        expedited download's answer, so such an answer would acknowledge the next write,
        and every answer after it would be one transfer off.
        """
        data = bytes(msg.data)
        current = self._current
        if current is not None and len(data) >= 4 and data[0] & 0xE0 in _INITIATE_OR_ABORT:
            if (int.from_bytes(data[1:3], 'little'), data[3]) != current:
                self.stale_responses += 1
                return
        self._client.on_response(msg.arbitration_id, data, msg.timestamp)

    def _describe(self, error: Exception, what: str) -> BootError:
        if isinstance(error, SdoAbortedError):
            return BootError(f'{what} aborted by node {self.node_id}: abort code '
                             f'0x{error.code:08X} ({describe_sdo_abort(error.code)})')
        if isinstance(error, SdoCommunicationError):
            return BootError(f'{what}: no SDO answer from node {self.node_id} after '
                             f'{self._client.MAX_RETRIES} attempt(s) of '
                             f'{self._client.RESPONSE_TIMEOUT:g} s ({error})')
        return BootError(f'{what} failed: {type(error).__name__}: {error}')

    def upload(self, read: SdoRead) -> int:
        """Read one integer object (expedited or segmented, as the drive answers)."""
        what = f'SDO read of {read.address} ({read.purpose})'
        data = self.upload_bytes(read.address.index, read.address.subindex, what)
        if len(data) < read.size:
            raise BootError(f'{what}: node {self.node_id} answered {len(data)} bytes, '
                            f'expected {read.size}')
        return read.value(data)

    def upload_bytes(self, index: int, subindex: int, what: str | None = None) -> bytes:
        """Read any object as raw bytes (segmented for long ones)."""
        what = what or f'SDO read of {format_address(index, subindex)}'
        with self._lock:
            self._begin(index, subindex)
            try:
                data = self._client.upload(index, subindex)
            except (SdoAbortedError, SdoCommunicationError, can.CanError, OSError) as error:
                raise self._describe(error, what) from error
            finally:
                self._end()
            self.transfers += 1
        return data

    def download(self, write: SdoWrite) -> None:
        """Write one integer object."""
        what = f'SDO write of {write.address} = {write.value} ({write.purpose})'
        self.download_bytes(write.address.index, write.address.subindex, write.data(), what)

    def download_bytes(self, index: int, subindex: int, data: bytes,
                       what: str | None = None, *, force_segment: bool = False) -> None:
        """Write raw bytes (expedited up to 4 bytes, segmented above or when forced)."""
        what = what or f'SDO write of {format_address(index, subindex)}'
        with self._lock:
            self._begin(index, subindex)
            try:
                self._client.download(index, subindex, data, force_segment=force_segment)
            except (SdoAbortedError, SdoCommunicationError, can.CanError, OSError) as error:
                raise self._describe(error, what) from error
            finally:
                self._end()
            self.transfers += 1

    def _begin(self, index: int, subindex: int) -> None:
        self._current = (index, subindex)
        self.active = True

    def _end(self) -> None:
        self.active = False
        self._current = None


def _check(read: SdoRead, value: int, node_id: int) -> None:
    if read.expected is None:
        return
    masked = value & read.mask if read.mask is not None else value
    if masked == read.expected:
        return
    if read.address.index == 0x1000:
        raise BootError(f'node {node_id} is not a CiA 402 drive: device type 0x1000 = '
                        f'0x{value:08X} (device profile {value & 0xFFFF}, expected '
                        f'{read.expected})')
    if read.address.index == 0x1018:
        raise BootError(f'node {node_id}: wrong device, {read.purpose} ({read.address}) is '
                        f'0x{value:08X}, expected 0x{read.expected:08X} (from the device '
                        'file or expected_* parameters; 0 skips the check)')
    raise BootError(f'node {node_id}: {read.purpose} ({read.address}) reads {value}, '
                    f'expected {read.expected}')


def run_boot(plan: BootPlan, sdo: SdoChannel, *, send_nmt: Callable[[cp.NmtCommand], bool],
             bootup: threading.Event, boot_timeout: float,
             cancelled: Callable[[], bool] = lambda: False,
             clock: Callable[[], float] = time.monotonic) -> BootResult:
    """Boot one drive: NMT reset communication, boot-up, checks, writes, read-back, start.

    Parameters
    ----------
    plan : BootPlan
        What to check and write (see :func:`~canfield_ros.fieldbus.drive_description.boot_plan`).
    sdo : SdoChannel
        The drive's SDO client.
    send_nmt : callable
        ``send_nmt(command) -> bool`` sends an NMT command to this drive.
    bootup : threading.Event
        Set by the caller when the drive's boot-up frame arrives; cleared here before the
        reset.
    boot_timeout : float
        Longest wait for the boot-up frame, s.
    cancelled : callable
        Polled between steps; True abandons the boot (:class:`BootCancelled`).

    Returns
    -------
    BootResult
        Never raises for a drive's failure: ``success`` is False with the reason.
    """
    node = sdo.node_id
    start = clock()
    # This boot's own transfers (not sdo.transfers: a superseded boot of the same drive
    # may still complete the transfer it was waiting for).
    done = 0

    def result(success: bool, message: str) -> BootResult:
        return BootResult(success, message, done, clock() - start)

    try:
        bootup.clear()
        if not send_nmt(cp.NmtCommand.RESET_COMMUNICATION):
            raise BootError(f'node {node}: NMT reset communication could not be sent '
                            '(bus down?)')
        if not bootup.wait(boot_timeout):
            raise BootError(f'node {node} did not boot within {boot_timeout:g} s of NMT '
                            f'reset communication (no boot-up frame on 0x'
                            f'{cp.heartbeat_cob_id(node):03X}): check its power, wiring, '
                            'node id and bit rate')
        for read in plan.checks:
            if cancelled():
                raise BootCancelled(f'node {node}: boot superseded')
            value = sdo.upload(read)
            done += 1
            _check(read, value, node)
        for write in plan.writes:
            if cancelled():
                raise BootCancelled(f'node {node}: boot superseded')
            sdo.download(write)
            done += 1
        for read in plan.verify:
            if cancelled():
                raise BootCancelled(f'node {node}: boot superseded')
            value = sdo.upload(read)
            done += 1
            if value != read.expected:
                raise BootError(f'node {node}: {read.purpose} ({read.address}) reads back '
                                f'{value}, {read.expected} was written')
        if cancelled():
            raise BootCancelled(f'node {node}: boot superseded')
        if not send_nmt(cp.NmtCommand.START):
            raise BootError(f'node {node}: NMT start could not be sent (bus down?)')
    except BootError as error:
        return result(False, str(error))
    booted = result(True, '')
    return BootResult(True, f'configured over SDO ({booted.transfers} transfers in '
                      f'{booted.duration * 1e3:.0f} ms) and started', booted.transfers,
                      booted.duration)
