"""Running one node as a process: init, spin, clean shutdown on Ctrl-C or SIGTERM."""

from __future__ import annotations

from typing import Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

__all__ = ["run_node"]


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
