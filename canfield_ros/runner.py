"""Running one node as a process: init, spin, clean shutdown on Ctrl-C or SIGTERM."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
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

__all__ = ["run_node", "ServiceWorkerExecutor"]


class ServiceWorkerExecutor(SingleThreadedExecutor):
    """Single-threaded, except that service callbacks run in worker threads.

    For a node whose services wait (for another thread, up to seconds) while its
    subscriptions and timers must go on: rclpy's MultiThreadedExecutor would serve it
    too, but its hand-over to a thread pool costs every callback, milliseconds at p99
    on a loaded machine. Here subscriptions, timers and clients run in the spinning
    thread as with :class:`~rclpy.executors.SingleThreadedExecutor`; only services go
    to the pool (give them a reentrant callback group to run several at once).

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

    def _spin_once_impl(self, timeout_sec: Any = None, wait_condition: Callable[[], bool] = lambda: False) -> None:
        try:
            handler, entity, _ = self.wait_for_ready_callbacks(timeout_sec, None, wait_condition)
        except (ShutdownException, TimeoutException, ConditionReachedException):
            return
        if isinstance(entity, Service):
            self._service_pool.submit(handler)
            self._service_tasks.append(handler)
        else:
            handler()
            if handler.exception() is not None:
                raise handler.exception()
            handler.result()
        for task in self._service_tasks[:]:
            if task.done():
                self._service_tasks.remove(task)
                task.result()  # raise what a service raised

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Shut down like the base executor, then stop the service workers."""
        done = super().shutdown(timeout_sec)
        self._service_pool.shutdown(wait=False, cancel_futures=True)
        return done


def run_node(
    make_node: Callable[[], Node],
    args: list[str] | None = None,
    *,
    make_executor: Callable[[], Executor] = SingleThreadedExecutor,
    before_spin: Callable[[Node], None] | None = None,
) -> None:
    """Run a node until the process is interrupted, then tear it down cleanly.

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
    """
    rclpy.init(args=args)
    node = None
    executor = make_executor()
    try:
        node = make_node()
        executor.add_node(node)
        if before_spin is not None:
            before_spin(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # Ctrl-C shuts the context down while the executor builds its wait set; that
        # surfaces as an RCLError, which is only an error while the context is alive.
        if rclpy.ok():
            raise
    finally:
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
