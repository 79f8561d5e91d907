"""Timing statistics of the bridge's SYNC cycle: pure bookkeeping, no bus, no ROS.

:class:`CycleStatistics` keeps ring buffers (about 100 s at 1 kHz) of when each SYNC
went out and how long each cycle took from SYNC to its last RPDO, the command → RPDO
latencies, and the number of cycles skipped because the SYNC thread was late. The SYNC
thread writes, any thread reads; a read is a copy.
"""
from __future__ import annotations

import collections

import numpy as np

from canfield_ros.core.validation import show

__all__ = ['CycleStatistics', 'TIMING_SAMPLES']

#: Ring-buffer length for SYNC times and cycle durations (about 100 s at 1 kHz).
TIMING_SAMPLES = 100_000
_LATENCY_SAMPLES = 10_000


class CycleStatistics:
    """SYNC send times, cycle durations, command latencies and missed cycles."""

    def __init__(self, samples: int = TIMING_SAMPLES) -> None:
        if not (isinstance(samples, int) and samples > 1):
            raise ValueError(f'samples = {show(samples)} must be an integer > 1')
        self._samples = samples
        self._sync_times = np.full(samples, np.nan)
        self._durations = np.full(samples, np.nan)
        self._latencies: collections.deque[float] = collections.deque(
            maxlen=_LATENCY_SAMPLES)
        self.missed = 0

    def record_sync(self, cycle: int, sent_at: float) -> None:
        """SYNC of ``cycle`` went out at ``sent_at`` (:func:`time.monotonic` s)."""
        self._sync_times[cycle % self._samples] = sent_at

    def record_duration(self, cycle: int, seconds: float) -> None:
        """Cycle ``cycle`` took ``seconds`` from SYNC to its last RPDO."""
        self._durations[cycle % self._samples] = seconds

    def record_latency(self, seconds: float) -> None:
        """One command's reception → its first RPDO."""
        self._latencies.append(seconds)

    def record_missed(self, cycles: int) -> None:
        """``cycles`` cycles skipped because the SYNC thread was late."""
        self.missed += cycles

    def sync_intervals(self, cycles: int) -> np.ndarray:
        """Intervals between consecutive SYNC sends (s, oldest first), after ``cycles``
        cycles have run."""
        count = min(cycles, self._samples)
        index = cycles % self._samples
        ordered = np.concatenate((self._sync_times[index:], self._sync_times[:index]))[-count:]
        return np.diff(ordered[np.isfinite(ordered)])

    def cycle_durations(self) -> np.ndarray:
        """Recorded cycle durations, s."""
        return self._durations[np.isfinite(self._durations)].copy()

    def command_latencies(self) -> np.ndarray:
        """Recorded command → RPDO latencies, s."""
        return np.array(self._latencies, dtype=np.float64)

    def reset(self) -> None:
        """Forget every sample and the missed count (for benchmarks)."""
        self._sync_times[:] = np.nan
        self._durations[:] = np.nan
        self._latencies.clear()
        self.missed = 0
