"""Opening a CAN bus and dispatching its frames by COB-ID (python-can, no ROS).

:func:`open_bus` gives the same :class:`can.BusABC` behaviour on every supported
interface; in particular, a bus never receives the frames it sent itself. On
``socketcan`` and ``virtual`` that is python-can's default. ``udp_multicast`` loops every
datagram back to all sockets of the group, the sender's included, so :func:`open_bus`
returns an :class:`OwnFrameFilteringUdpMulticastBus` there: it writes a tag unique to the
bus instance into ``Message.channel`` (which the udp_multicast wire format carries) on
send, and drops received frames that carry its own tag.

:class:`FrameDispatcher` owns the one :class:`can.Notifier` a bus may have (python-can ≥ 4.5)
and calls a handler per COB-ID from the notifier's receive thread.
"""
from __future__ import annotations

import collections
import ipaddress
import logging
import os
import threading
import time
import uuid
import zlib
from collections.abc import Callable, Mapping
from typing import Any

import can

from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import unpack_message

from canfield_ros.fieldbus.canopen_protocol import classify_cob_id
from canfield_ros.core.validation import show

__all__ = ['SUPPORTED_INTERFACES', 'UDP_MULTICAST_PORT', 'open_bus', 'multicast_group_for',
           'OwnFrameFilteringUdpMulticastBus', 'FrameDispatcher', 'FrameHandler']

SUPPORTED_INTERFACES = ('socketcan', 'virtual', 'udp_multicast')
UDP_MULTICAST_PORT = 43113

_logger = logging.getLogger(__name__)

FrameHandler = Callable[[can.Message], None]


def multicast_group_for(channel: str) -> str:
    """IPv4 multicast group used for a udp_multicast ``channel``.

    A channel that already is a multicast address (e.g. ``239.74.163.2``) is used as it
    is; any other name (e.g. ``canfield``) maps deterministically to a group in the
    IPv4 local scope 239.255.0.0/16, so that differently named channels do not share
    frames and every process that uses the same name meets on the same group.

    Parameters
    ----------
    channel : str
        Channel name or multicast address.

    Returns
    -------
    str
        A multicast IP address.
    """
    try:
        address = ipaddress.ip_address(channel)
    except ValueError:
        digest = zlib.crc32(channel.encode('utf-8'))
        # .0.0 and .255.255 avoided for tidiness; any host part in 239.255/16 is valid.
        return f'239.255.{(digest >> 8) % 254 + 1}.{digest % 254 + 1}'
    if not address.is_multicast:
        raise ValueError(f'can_channel {show(channel)} is an IP address but not a multicast '
                         'address (224.0.0.0/4 or ff00::/8)')
    return channel


class OwnFrameFilteringUdpMulticastBus(UdpMulticastBus):
    """udp_multicast bus that does not receive its own frames.

    Every frame sent is tagged with a per-instance string in ``Message.channel``
    (``canfield:<pid>:<random>``); frames received with that tag are dropped. Received
    frames from other buses keep the sender's tag in ``channel``.

    Anything else on the multicast group is not a receive error: a datagram that is not a
    python-can frame is counted in :attr:`undecodable_datagrams`, a CAN FD frame in
    :attr:`fd_frames`, and both are dropped (python-can raises on the first, which made
    every garbage datagram look like a failing bus).
    """

    def __init__(self, channel: str, port: int = UDP_MULTICAST_PORT, **kwargs: Any) -> None:
        super().__init__(channel=channel, port=port, **kwargs)
        self.own_tag = f'canfield:{os.getpid()}:{uuid.uuid4().hex[:12]}'
        self._send_lock = threading.Lock()
        self.undecodable_datagrams = 0
        self.fd_frames = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` tagged as this bus's own (``msg`` itself is left unchanged)."""
        with self._send_lock:
            original_channel = msg.channel
            msg.channel = self.own_tag
            try:
                super().send(msg, timeout)
            finally:
                msg.channel = original_channel

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # BusABC.recv() keeps waiting for the rest of the timeout after (None, False).
        result = self._multicast.recv(timeout)
        if not result:
            return None, False
        data, _, timestamp = result
        try:
            msg = unpack_message(data, replace={'timestamp': timestamp}, check=True)
        except Exception:  # noqa: BLE001 - msgpack and python-can raise many kinds
            self.undecodable_datagrams += 1
            return None, False
        if msg.is_fd:
            self.fd_frames += 1
            return None, False
        if msg.channel == self.own_tag:
            return None, False
        return msg, False

    def dropped_datagrams(self) -> int | None:
        """Datagrams the kernel dropped on this bus's socket (receive buffer full), from
        the ``drops`` column of /proc/net/udp and udp6; None where it cannot be read."""
        return udp_socket_drops(self._multicast.fileno())


def udp_socket_drops(fileno: int) -> int | None:
    """The kernel's drop counter of the UDP socket ``fileno`` (Linux), or None."""
    try:
        inode = str(os.fstat(fileno).st_ino)
    except OSError:
        return None
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            with open(table, encoding='ascii') as handle:
                lines = handle.readlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            # sl local rem st tx:rx tr:tm retrnsmt uid timeout inode ref pointer drops
            if len(fields) >= 13 and fields[9] == inode:
                try:
                    return int(fields[12])
                except ValueError:
                    return None
    return None


def open_bus(interface: str, channel: str, bitrate: int | None = None, *,
             receive_own_messages: bool = False) -> can.BusABC:
    """Open a CAN bus.

    Parameters
    ----------
    interface : str
        ``'socketcan'`` (e.g. channel ``vcan0``/``can0``), ``'virtual'`` (in-process; all
        buses with the same channel name share frames) or ``'udp_multicast'`` (across
        processes on one host; channel is a name or a multicast address, see
        :func:`multicast_group_for`).
    channel : str
        Interface-specific channel.
    bitrate : int or None
        Nominal bit rate in bit/s. Only checked (> 0): ``virtual`` and ``udp_multicast``
        have no bit rate, and a SocketCAN bit rate is configured with ``ip link``.
    receive_own_messages : bool
        Receive the frames this bus sends. Not available on ``udp_multicast``.

    Returns
    -------
    can.BusABC
        The open bus. The caller shuts it down (after stopping its notifier).

    Raises
    ------
    ValueError
        Unknown interface, empty channel, bad bit rate, or own messages on udp_multicast.
    can.CanError
        Subclasses from python-can unchanged, e.g. :class:`can.CanInitializationError`
        when the SocketCAN interface does not exist.
    """
    if interface not in SUPPORTED_INTERFACES:
        raise ValueError(f'can_interface {show(interface)} is not one of {SUPPORTED_INTERFACES}')
    if not isinstance(channel, str) or not channel:
        raise ValueError(f'can_channel {show(channel)} must be a non-empty string')
    if bitrate is not None and (isinstance(bitrate, bool) or not isinstance(bitrate, int)
                                or bitrate <= 0):
        raise ValueError(f'can_bitrate {show(bitrate)} must be a positive integer (bit/s)')
    if interface == 'udp_multicast':
        if receive_own_messages:
            raise ValueError('receive_own_messages=True is not supported on udp_multicast')
        # hop_limit 1: the datagrams never cross a router.
        return OwnFrameFilteringUdpMulticastBus(multicast_group_for(channel),
                                                port=UDP_MULTICAST_PORT, hop_limit=1, fd=False)
    return can.Bus(interface=interface, channel=channel,
                   receive_own_messages=receive_own_messages)


class _DispatchListener(can.Listener):
    """Adapter so that the notifier reports receive errors instead of dying on them."""

    def __init__(self, dispatcher: FrameDispatcher) -> None:
        self._dispatcher = dispatcher

    def on_message_received(self, msg: can.Message) -> None:
        self._dispatcher._dispatch(msg)

    def on_error(self, exc: Exception) -> None:
        self._dispatcher._on_bus_error(exc)


class FrameDispatcher:
    """Routes the frames of one bus to handlers by COB-ID, from one :class:`can.Notifier`.

    Handlers run in the notifier's receive thread, one frame at a time, so they must be
    quick and must not block; an exception in a handler is logged and counted, never
    propagated. Receive errors of the bus (e.g. a vanished SocketCAN interface) are
    counted, passed to ``on_error`` and throttled (``error_backoff`` seconds), and
    reception continues; the owner decides whether to reopen the bus.

    Only standard (11-bit) data frames are dispatched; extended-id, remote and error
    frames are counted and ignored.

    Parameters
    ----------
    bus : can.BusABC
        The bus. It must not already have a notifier.
    on_error : callable or None
        ``on_error(exc)`` called from the receive thread on a bus receive error.
    logger : logging.Logger or None
        Logger for handler exceptions (default: this module's logger).
    error_backoff : float
        Seconds to wait after a receive error before receiving again.
    """

    def __init__(self, bus: can.BusABC, *, on_error: Callable[[Exception], None] | None = None,
                 logger: logging.Logger | None = None, error_backoff: float = 0.05) -> None:
        if error_backoff < 0:
            raise ValueError(f'error_backoff = {show(error_backoff)} must be >= 0')
        self.bus = bus
        self._handlers: Mapping[int, tuple[FrameHandler, ...]] = {}
        self._fallbacks: tuple[FrameHandler, ...] = ()
        self._lock = threading.Lock()
        self._counts: collections.Counter[str] = collections.Counter()
        self._on_error = on_error
        self._logger = logger or _logger
        self._error_backoff = error_backoff
        self.last_error: Exception | None = None
        self._notifier: can.Notifier | None = None

    # -- registration (safe while running: copy on write) -------------------------------
    def add_handler(self, cob_id: int, handler: FrameHandler) -> None:
        """Call ``handler(msg)`` for every standard data frame with arbitration id ``cob_id``."""
        classify_cob_id(cob_id)  # validates the range
        with self._lock:
            handlers = dict(self._handlers)
            handlers[cob_id] = handlers.get(cob_id, ()) + (handler,)
            self._handlers = handlers

    def remove_handler(self, cob_id: int, handler: FrameHandler) -> None:
        """Remove a handler added with :meth:`add_handler`; ValueError if it is not there."""
        with self._lock:
            current = self._handlers.get(cob_id, ())
            if handler not in current:
                raise ValueError(f'no such handler for COB-ID 0x{cob_id:03X}')
            handlers = dict(self._handlers)
            remaining = tuple(h for h in current if h is not handler)
            if remaining:
                handlers[cob_id] = remaining
            else:
                del handlers[cob_id]
            self._handlers = handlers

    def add_fallback(self, handler: FrameHandler) -> None:
        """Call ``handler(msg)`` for standard data frames whose COB-ID has no handler."""
        with self._lock:
            self._fallbacks = self._fallbacks + (handler,)

    # -- lifetime ------------------------------------------------------------------------
    def start(self) -> FrameDispatcher:
        """Create the notifier and start receiving; returns self."""
        if self._notifier is not None:
            raise RuntimeError('FrameDispatcher already started')
        # A short notifier timeout bounds how long stop() waits for the thread.
        self._notifier = can.Notifier(self.bus, [_DispatchListener(self)], timeout=0.1)
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the notifier and wait for its thread. Call before ``bus.shutdown()``."""
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(timeout)

    @property
    def running(self) -> bool:
        """True between :meth:`start` and :meth:`stop`."""
        return self._notifier is not None

    def __enter__(self) -> FrameDispatcher:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- statistics ----------------------------------------------------------------------
    def counts(self, include_bus: bool = True) -> dict[str, int]:
        """Snapshot of frame counts (``include_bus=False``: without the bus's own counters,
        which read /proc; for the SYNC thread).

        Keys: the :class:`~canfield_ros.fieldbus.canopen_protocol.FrameKind` value of every standard
        data frame received (e.g. ``'tpdo1'``, ``'unknown'``); ``'unhandled'`` (frames with
        no handler for their COB-ID, passed to the fallbacks); ``'extended'``, ``'remote'``,
        ``'error_frame'``, ``'fd_frame'`` (ignored frames); ``'handler_error'``;
        ``'bus_error'``; and what the bus itself dropped: ``'undecodable_datagram'`` and
        ``'fd_frame'`` (udp_multicast), ``'rx_overflow'`` (datagrams the kernel dropped
        for a full receive buffer, udp_multicast on Linux).
        """
        with self._lock:
            counts = dict(self._counts)
        if not include_bus:
            return counts
        bus = self.bus
        undecodable = getattr(bus, 'undecodable_datagrams', 0)
        if undecodable:
            counts['undecodable_datagram'] = undecodable
        fd_frames = getattr(bus, 'fd_frames', 0)
        if fd_frames:
            counts['fd_frame'] = counts.get('fd_frame', 0) + fd_frames
        drops = getattr(bus, 'dropped_datagrams', None)
        dropped = drops() if callable(drops) else None
        if dropped:
            counts['rx_overflow'] = dropped
        return counts

    # -- receive thread ------------------------------------------------------------------
    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self._count('error_frame')
            return
        if msg.is_fd:
            self._count('fd_frame')
            return
        if msg.is_extended_id:
            self._count('extended')
            return
        if msg.is_remote_frame:
            self._count('remote')
            return
        cob_id = msg.arbitration_id
        kind, _node = classify_cob_id(cob_id)
        self._count(kind.value)
        handlers = self._handlers.get(cob_id)
        if not handlers:
            self._count('unhandled')
            handlers = self._fallbacks
        for handler in handlers:
            try:
                handler(msg)
            except Exception:  # a faulty handler must not stop reception
                self._count('handler_error')
                self._logger.exception('CAN frame handler %r failed on COB-ID 0x%03X',
                                       handler, cob_id)

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] += 1

    def _on_bus_error(self, exc: Exception) -> None:
        self._count('bus_error')
        self.last_error = exc
        if self._on_error is not None:
            try:
                self._on_error(exc)
            except Exception:  # the error callback must not kill reception either
                self._logger.exception('CAN bus error callback failed')
        # A vanished interface fails every recv() at once: do not spin.
        time.sleep(self._error_backoff)

