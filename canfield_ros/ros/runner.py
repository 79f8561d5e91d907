"""Running one node as a process: init, spin, clean shutdown on Ctrl-C or SIGTERM.

Only rclpy's public API is used: a custom executor built on
:meth:`rclpy.executors.Executor.wait_for_ready_callbacks` (the documented way to write
one), and signal handling that never raises into rclpy.

Why the signal handling: with rclpy's default handlers, SIGINT ends in Python's
``KeyboardInterrupt``, raised at whatever bytecode the main thread runs next. When that
is inside rclpy's conversion of a taken message to Python (the generated message setters
are Python code), the conversion returns NULL and pybind11 reports
``RuntimeError: Unable to convert call argument '0' to Python object`` from
``Subscription.take_message`` instead: the crash seen in the fault monitor (it takes
some 200 messages a second) when it was stopped. Here SIGINT and SIGTERM are blocked in
handled by a Python handler that does nothing, while the interpreter's wake-up pipe tells
a watcher thread, which completes a future that the spinning thread waits for: nothing
is ever raised asynchronously, and the executor stops between callbacks.
"""

from __future__ import annotations

import os
import signal
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import (
    ConditionReachedException,
    Executor,
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
    TimeoutException,
)
from rclpy.node import Node
from rclpy.service import Service
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

__all__ = ["run_node", "ServiceWorkerExecutor", "STOP_SIGNALS"]

#: The signals that stop a node process cleanly.
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


class ServiceWorkerExecutor(Executor):
    """Single-threaded, except that service callbacks run in worker threads.

    For a node whose services wait (for another thread, up to seconds) while its
    subscriptions and timers must go on: rclpy's MultiThreadedExecutor would serve it
    too, but its hand-over to a thread pool costs every callback, milliseconds at p99
    on a loaded machine. Here subscriptions, timers and clients run in the spinning
    thread as with :class:`~rclpy.executors.SingleThreadedExecutor`; only services go
    to the pool (give them a reentrant callback group to run several at once). The
    spinning thread blocks in the wait set between callbacks: no busy loop.

    Parameters
    ----------
    context : rclpy.context.Context, optional
    service_threads : int
        Worker threads for service callbacks.
    """

    def __init__(self, *, context: Context | None = None, service_threads: int = 2) -> None:
        super().__init__(context=context)
        self._service_pool = ThreadPoolExecutor(max_workers=service_threads,
                                                thread_name_prefix="service")
        self._service_tasks: list[Any] = []

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait for one ready callback (at most ``timeout_sec``) and run or dispatch it."""
        self._run_one(timeout_sec, lambda: False)

    def spin_once_until_future_complete(self, future: Future,
                                        timeout_sec: Any = None) -> None:
        """As :meth:`spin_once`, returning early once ``future`` is done."""
        future.add_done_callback(lambda _: self.wake())
        self._run_one(timeout_sec, future.done)

    def _run_one(self, timeout_sec: Any, condition: Callable[[], bool]) -> None:
        try:
            handler, entity, _ = self.wait_for_ready_callbacks(timeout_sec, None, condition)
        except (ShutdownException, TimeoutException, ConditionReachedException):
            return
        if isinstance(entity, Service):
            if handler not in self._service_tasks:  # a queued task is offered again
                self._service_tasks.append(handler)
                self._service_pool.submit(handler)
        else:
            handler()
            if handler.exception() is not None:
                raise handler.exception()
        for task in self._service_tasks[:]:
            if task.done():
                self._service_tasks.remove(task)
                task.result()  # raise what a service raised

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Shut down like the base executor, then stop the service workers."""
        done = super().shutdown(timeout_sec)
        self._service_pool.shutdown(wait=False, cancel_futures=True)
        return done


def _ignore(signum: int, frame: Any) -> None:
    """The Python-level handler of the stop signals: nothing (it must never raise)."""


def _stop_on_signals(stop: Future) -> None:
    """Complete ``stop`` when one of :data:`STOP_SIGNALS` arrives, raising nothing.

    Python's own handler of a signal runs in the main thread at its next bytecode (which
    may be inside rclpy); here it does nothing. The signal number also goes to a wake-up
    pipe (written by the interpreter's C-level handler, whichever thread the kernel chose),
    read by a watcher thread that completes ``stop``; that wakes the executor.
    """
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    for stop_signal in STOP_SIGNALS:
        signal.signal(stop_signal, _ignore)

    def watch() -> None:
        while True:
            data = os.read(read_fd, 1)
            if data and data[0] in STOP_SIGNALS:
                break
        if not stop.done():
            stop.set_result(signal.Signals(data[0]).name)

    threading.Thread(target=watch, name="stop-signals", daemon=True).start()


def run_node(
    make_node: Callable[[], Node],
    args: list[str] | None = None,
    *,
    make_executor: Callable[[], Executor] = SingleThreadedExecutor,
    before_spin: Callable[[Node], None] | None = None,
) -> None:
    """Run a node until SIGINT or SIGTERM, then tear it down cleanly.

    Parameters
    ----------
    make_node : callable
        Builds the node (after ``rclpy.init``).
    args : list of str, optional
        Command-line arguments for ``rclpy.init`` (``--ros-args ...``).
    make_executor : callable
        Builds the executor (default single-threaded).
    before_spin : callable, optional
        Called with the node just before spinning (e.g. ``gc.freeze``).

    Notes
    -----
    Call it from the main thread (Python installs signal handlers only there). rclpy's own
    signal handlers are not installed: they end in ``KeyboardInterrupt``.
    """
    stop = Future()
    _stop_on_signals(stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = make_executor()
    try:
        node = make_node()
        executor.add_node(node)
        if before_spin is not None:
            before_spin(node)
        executor.spin_until_future_complete(stop)
    except ExternalShutdownException:
        pass  # the context was shut down from elsewhere
    finally:
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
