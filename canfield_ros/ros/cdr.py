"""Bounded reading of serialized (CDR) ROS messages the CAN bridge subscribes to.

Why: rclpy deserializes a message in C while holding the GIL. A JointTrajectory of 10^5
points takes about 1 s to deserialize, and during that second no other thread of the
process runs: the bridge's SYNC thread stops, and the drives fault on the lost master
heartbeat. The bridge therefore takes its command topics serialized (``raw=True``) and
reads them here, in Python: the size of the message is checked before anything else, the
point count before a single point is read, and the reading itself is bytecode, so the
interpreter hands the GIL to the SYNC thread every switch interval.

Format: XCDR1 (what Fast DDS and Cyclone DDS use for ROS 2 messages): a 4-byte
encapsulation header (``00 01`` little-endian, ``00 00`` big-endian), then every primitive
aligned to its own size relative to the end of the header; strings and sequences are a
u32 count followed by the elements (strings NUL-terminated, the count including the NUL).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

__all__ = ['CdrError', 'JointTrajectoryData', 'JointStateData', 'read_joint_trajectory',
           'read_joint_state']


class CdrError(ValueError):
    """A serialized message is malformed or larger than allowed (the text says which)."""


class _Reader:
    def __init__(self, data: bytes) -> None:
        if len(data) < 4:
            raise CdrError(f'{len(data)} bytes: shorter than the CDR encapsulation header')
        kind = data[1]
        if data[0] != 0 or kind not in (0, 1):
            raise CdrError(f'encapsulation 0x{data[0]:02X}{data[1]:02X} is not plain CDR')
        self._endian = '<' if kind == 1 else '>'
        self._data = memoryview(data)[4:]
        self._pos = 0
        self._u32 = struct.Struct(self._endian + 'I')
        self._i32 = struct.Struct(self._endian + 'i')

    def _align(self, size: int) -> None:
        self._pos += -self._pos % size

    def _need(self, size: int, what: str) -> None:
        if self._pos + size > len(self._data):
            raise CdrError(f'message ends inside {what}')

    def u32(self, what: str) -> int:
        self._align(4)
        self._need(4, what)
        (value,) = self._u32.unpack_from(self._data, self._pos)
        self._pos += 4
        return value

    def i32(self, what: str) -> int:
        self._align(4)
        self._need(4, what)
        (value,) = self._i32.unpack_from(self._data, self._pos)
        self._pos += 4
        return value

    def string(self, what: str, max_length: int) -> str:
        length = self.u32(what)
        if length > max_length + 1:
            raise CdrError(f'{what}: {length - 1} characters, at most {max_length}')
        self._need(length, what)
        raw = bytes(self._data[self._pos:self._pos + length])
        self._pos += length
        if length == 0:
            return ''
        if raw[-1] != 0:
            raise CdrError(f'{what} is not NUL-terminated')
        try:
            return raw[:-1].decode('utf-8')
        except UnicodeDecodeError:
            raise CdrError(f'{what} is not UTF-8') from None

    def strings(self, what: str, max_count: int, max_length: int) -> list[str]:
        count = self.u32(what)
        if count > max_count:
            raise CdrError(f'{what}: {count} names, at most {max_count}')
        return [self.string(what, max_length) for _ in range(count)]

    def doubles(self, what: str, max_count: int) -> np.ndarray:
        count = self.u32(what)
        if count > max_count:
            raise CdrError(f'{what}: {count} values, at most {max_count}')
        if count == 0:
            return np.empty(0)
        self._align(8)
        self._need(8 * count, what)
        values = np.frombuffer(self._data, dtype=self._endian + 'f8', count=count,
                               offset=self._pos).astype(np.float64)
        self._pos += 8 * count
        return values


@dataclass(frozen=True)
class JointTrajectoryData:
    """The parts of a trajectory_msgs/JointTrajectory the bridge uses.

    Attributes
    ----------
    stamp_sec, stamp_nanosec : int
        ``header.stamp``.
    joint_names : list of str
    times : numpy.ndarray, shape (N,)
        ``time_from_start`` of each point, s.
    positions : list of numpy.ndarray
        Per point (any length: the caller checks).
    velocities : list of numpy.ndarray
        Per point (empty where the point has none).
    """

    stamp_sec: int
    stamp_nanosec: int
    joint_names: list[str]
    times: np.ndarray
    positions: list[np.ndarray]
    velocities: list[np.ndarray]


@dataclass(frozen=True)
class JointStateData:
    """The parts of a sensor_msgs/JointState the bridge uses."""

    names: list[str]
    position: np.ndarray


def _check_size(data: bytes, max_bytes: int, what: str) -> None:
    if len(data) > max_bytes:
        raise CdrError(f'{what} of {len(data)} bytes: at most {max_bytes} bytes are read')


def _header(reader: _Reader) -> tuple[int, int]:
    sec = reader.i32('header.stamp.sec')
    nanosec = reader.u32('header.stamp.nanosec')
    reader.string('header.frame_id', 256)
    return sec, nanosec


def read_joint_trajectory(data: bytes, *, max_points: int, max_bytes: int,
                          max_values: int = 16) -> JointTrajectoryData:
    """Read a serialized trajectory_msgs/JointTrajectory, refusing oversized ones early.

    Parameters
    ----------
    data : bytes
        The serialized message (as a ``raw=True`` subscription delivers it).
    max_points : int
        Most points accepted; checked before the first point is read.
    max_bytes : int
        Most bytes accepted; checked first.
    max_values : int
        Most values per field of a point (positions, velocities, ...).

    Raises
    ------
    CdrError
        Too large or malformed; the text names the problem, never the payload.
    """
    _check_size(data, max_bytes, 'trajectory')
    reader = _Reader(data)
    sec, nanosec = _header(reader)
    names = reader.strings('joint_names', max_values, 64)
    count = reader.u32('points')
    if count > max_points:
        raise CdrError(f'{count} points: at most {max_points} per trajectory')
    times = np.empty(count)
    positions, velocities = [], []
    for k in range(count):
        what = f'point {k}'
        positions.append(reader.doubles(f'{what} positions', max_values))
        velocities.append(reader.doubles(f'{what} velocities', max_values))
        reader.doubles(f'{what} accelerations', max_values)
        reader.doubles(f'{what} effort', max_values)
        times[k] = reader.i32(f'{what} time_from_start') + reader.u32(f'{what} time_from_start') * 1e-9
    return JointTrajectoryData(sec, nanosec, names, times, positions, velocities)


def read_joint_state(data: bytes, *, max_bytes: int, max_values: int = 16) -> JointStateData:
    """Read a serialized sensor_msgs/JointState (names and positions), bounded likewise."""
    _check_size(data, max_bytes, 'joint state')
    reader = _Reader(data)
    _header(reader)
    names = reader.strings('name', max_values, 64)
    position = reader.doubles('position', max_values)
    return JointStateData(names, position)
