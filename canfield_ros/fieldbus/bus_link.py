"""The bridge's link to its CAN bus: open, send, receive, health and re-open; no CANopen.

:class:`BusLink` owns the python-can bus and its one
:class:`~canfield_ros.fieldbus.can_bus.FrameDispatcher`. It counts what goes over the wire (frames
and worst-case bits each way, :func:`frame_bits`), turns send and receive errors into a
:class:`BusState`, and re-opens a lost bus with exponential back-off. What the frames
mean is the master's business: it registers its handlers in :meth:`BusLink.open`.
"""
from __future__ import annotations

import collections
import enum
import errno
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from canfield_ros.fieldbus.can_bus import FrameDispatcher, open_bus
from canfield_ros.core.validation import show

__all__ = ['BusState', 'BusLink', 'frame_bits']

# Consecutive send errors (or seconds of receive errors) after which the bus is lost.
_SEND_ERRORS_LOST = 20
_RECEIVE_ERROR_SECONDS = 0.3
_LOST_ERRNOS = {errno.ENODEV, errno.ENXIO, errno.ENETDOWN, errno.EBADF, errno.ENETUNREACH}


class BusState(enum.Enum):
    """Health of the CAN bus as seen by the master."""

    STOPPED = 'stopped'      # not started, or shut down
    ACTIVE = 'active'        # open, no recent errors
    ERROR = 'error'          # open, recent send/receive errors or error frames
    LOST = 'lost'            # closed after failures; reopening with back-off


def frame_bits(data_length: int) -> int:
    """Worst-case bits on the wire of a standard CAN 2.0A data frame.

    ``44 + 8·n`` frame bits plus worst-case bit stuffing of the 34 + 8·n stuffed bits,
    plus 3 bits of interframe space.

    Parameters
    ----------
    data_length : int
        Data bytes, 0..8.

    Returns
    -------
    int
        Bits, e.g. 135 for 8 data bytes.
    """
    if not 0 <= data_length <= 8:
        raise ValueError(f'data_length = {show(data_length)} must be 0..8')
    return 44 + 8 * data_length + (34 + 8 * data_length - 1) // 4 + 3


class BusLink:
    """One CAN bus of the master, with its dispatcher, counters and health.

    Parameters
    ----------
    interface, channel : str
        As for :func:`canfield_ros.fieldbus.can_bus.open_bus`.
    bitrate : int
        Nominal bit rate, bit/s.
    logger : logging.Logger-like
        ``warning``/``error`` calls.
    throttle : callable
        ``throttle(key) -> bool``: whether a repeating message may be logged now.
    bus_factory : callable
        ``bus_factory(interface, channel, bitrate) -> can.BusABC``.
    reopen_backoff : tuple of float
        First and largest wait (s) between attempts to reopen a lost bus.
    """

    def __init__(self, interface: str, channel: str, bitrate: int, *, logger: Any,
                 throttle: Callable[[str], bool],
                 bus_factory: Callable[[str, str, int], can.BusABC] = open_bus,
                 reopen_backoff: tuple[float, float] = (0.1, 5.0)) -> None:
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self._logger = logger or logging.getLogger(__name__)
        self._throttle = throttle
        self._bus_factory = bus_factory
        self._backoff_first, self._backoff_max = reopen_backoff
        self._lock = threading.Lock()
        self.bus: can.BusABC | None = None
        self.dispatcher: FrameDispatcher | None = None
        self.state = BusState.STOPPED
        self.last_error = ''
        self.send_errors = 0
        self.receive_errors = 0
        self.reopen_count = 0
        self.frames_rx = 0
        self.frames_tx = 0
        self.bits_tx = 0
        self.bits_rx = 0
        self.last_rx_time = -math.inf
        self._consecutive_send_errors = 0
        self._receive_error_since: float | None = None
        self._ever_opened = False
        self._next_reopen = 0.0
        self._backoff = self._backoff_first
        self._error_until = 0.0
        self._error_frames_seen = 0
        self._counts_base: collections.Counter[str] = collections.Counter()

    @property
    def up(self) -> bool:
        """Open and not lost."""
        return self.bus is not None and self.state is not BusState.LOST

    # ------------------------------------------------------------------ open / close
    def open(self, register: Callable[[FrameDispatcher], None]) -> bool | None:
        """Open the bus and start receiving, after ``register(dispatcher)`` added the
        handlers. Returns None if it cannot be opened (the link is LOST and retried by
        :meth:`check_health`), else whether this was a re-open."""
        try:
            bus = self._bus_factory(self.interface, self.channel, self.bitrate)
        except (can.CanError, OSError, ValueError) as error:
            # ValueError: bad configuration; still retried, but reported every time.
            self.mark_lost(f'cannot open {self.interface} bus {self.channel!r}: {error}')
            return None
        dispatcher = FrameDispatcher(bus, on_error=self.on_receive_error)
        register(dispatcher)
        with self._lock:
            self.bus = bus
            self.dispatcher = dispatcher
            self.state = BusState.ACTIVE
            self._consecutive_send_errors = 0
            self._receive_error_since = None
            self._backoff = self._backoff_first
            reopened = self._ever_opened
            self._ever_opened = True
            if reopened:
                self.reopen_count += 1
        dispatcher.start()
        if reopened:
            self._logger.warning(f'CAN bus {self.interface}:{self.channel} reopened '
                                 f'(reopen #{self.reopen_count})')
        return reopened

    def close(self) -> None:
        """Stop receiving and shut the bus down (the state is left to the caller)."""
        with self._lock:
            dispatcher, self.dispatcher = self.dispatcher, None
            bus, self.bus = self.bus, None
        if dispatcher is not None:
            dispatcher.stop()
            # Keep the dispatcher's own counts (extended/remote/error frames) across reopens.
            self._counts_base.update(dispatcher.counts())
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError) as error:
                self._logger.warning(f'CAN bus shutdown failed: {error}')

    def mark_lost(self, reason: str) -> None:
        """Declare the bus lost; it is re-opened after the back-off."""
        with self._lock:
            first_time = self.state is not BusState.LOST
            self.state = BusState.LOST
            self.last_error = reason
            self._next_reopen = time.monotonic() + self._backoff
            backoff = self._backoff
            self._backoff = min(self._backoff * 2.0, self._backoff_max)
        if first_time or self._throttle('bus-lost'):
            self._logger.error(f'CAN bus lost: {reason}; reopening in {backoff:.2g} s')

    # ------------------------------------------------------------------ traffic
    def send(self, msg: can.Message) -> bool:
        """Send one frame without blocking; False (counted, logged throttled) on error."""
        bus = self.bus
        if bus is None:
            return False
        try:
            bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as error:
            self.send_errors += 1
            self._consecutive_send_errors += 1
            self.last_error = f'send: {error}'
            self._error_until = time.monotonic() + 1.0
            code = getattr(error, 'error_code', None) or getattr(error, 'errno', None)
            if code in _LOST_ERRNOS or self._consecutive_send_errors >= _SEND_ERRORS_LOST:
                self.mark_lost(f'send failed: {error}')
            elif self._throttle('tx-error'):
                self._logger.warning(f'CAN send error on {self.interface}:{self.channel}: '
                                     f'{error}')
            return False
        self._consecutive_send_errors = 0
        self.frames_tx += 1
        self.bits_tx += frame_bits(msg.dlc)
        return True

    def count_rx(self, msg: can.Message) -> None:
        """Count one received frame (receiving works: a receive-error spell ends)."""
        self.frames_rx += 1
        self.bits_rx += frame_bits(min(msg.dlc, 8))
        self.last_rx_time = time.monotonic()
        if self._receive_error_since is not None:
            self._receive_error_since = None

    def on_receive_error(self, error: Exception) -> None:
        """The dispatcher's receive-error callback."""
        with self._lock:
            self.receive_errors += 1
            self.last_error = f'receive: {error}'
            self._error_until = time.monotonic() + 1.0
            if self._receive_error_since is None:
                self._receive_error_since = time.monotonic()
        if self._throttle('rx-error'):
            self._logger.warning(f'CAN receive error on {self.interface}:{self.channel}: '
                                 f'{error}')

    # ------------------------------------------------------------------ health
    def check_health(self, now: float, reopen: Callable[[], object]) -> None:
        """Update :attr:`state`; when LOST and the back-off is over, close and call
        ``reopen()`` (the master's open, which registers its handlers)."""
        if self.state is BusState.LOST:
            if now >= self._next_reopen:
                self.close()
                reopen()
            return
        since = self._receive_error_since
        if since is not None and now - since > _RECEIVE_ERROR_SECONDS:
            self.mark_lost(f'receive failing for {now - since:.2f} s: {self.last_error}')
            return
        dispatcher = self.dispatcher
        if dispatcher is not None:
            error_frames = dispatcher.counts(include_bus=False).get('error_frame', 0)
            if error_frames != self._error_frames_seen:
                self._error_frames_seen = error_frames
                self._error_until = now + 1.0
        self.state = BusState.ERROR if now < self._error_until else BusState.ACTIVE

    def counts(self) -> collections.Counter[str]:
        """The dispatchers' counts over every (re)open (see ``FrameDispatcher.counts``)."""
        counts = collections.Counter(self._counts_base)
        dispatcher = self.dispatcher
        if dispatcher is not None:
            counts.update(dispatcher.counts())
        return counts
