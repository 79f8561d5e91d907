"""The whole system in one process: drive simulator, CAN bridge, controller, fault monitor.

Every node is the same class its own executable runs; here they share one
:class:`~rclpy.executors.MultiThreadedExecutor` spun in a background thread, and the
simulator and bridge share a python-can bus (``virtual`` by default, so nothing leaves the
process). Used by ``canfield-demo`` and by the end-to-end tests.
"""

from __future__ import annotations

import os
import threading
import traceback
from typing import Any, Mapping

from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import Parameter

from canfield_ros.nodes.can_bridge import CanBridgeNode
from canfield_ros.nodes.controller import ControllerNode
from canfield_ros.nodes.drive_sim import DriveSimulatorNode
from canfield_ros.nodes.fault_monitor import FaultMonitorNode

__all__ = ["CanfieldSystem"]

_logger = get_logger("canfield.bringup")


def _parameters(values: Mapping[str, Any] | None) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in (values or {}).items()]


class CanfieldSystem:
    """All nodes of the joint in one process.

    Parameters
    ----------
    context : rclpy.context.Context, optional
        An initialised context (default: the global one, initialised by the caller).
    namespace : str
        Namespace of every node.
    can_interface, can_channel : str
        Bus shared by the simulator and the bridge; the default channel is unique to
        this process so that two systems never meet on one virtual bus.
    simulate : bool
        Start the drive simulator (False: real drives on ``can_interface``).
    parameters : mapping of node name to mapping, optional
        Parameter overrides per node (``"can_bridge"``, ``"controller"``,
        ``"fault_monitor"``, ``"drive_sim"``).
    threads : int
        Executor threads.
    """

    def __init__(
        self,
        *,
        context: Context | None = None,
        namespace: str = "/canfield",
        can_interface: str = "virtual",
        can_channel: str | None = None,
        simulate: bool = True,
        parameters: Mapping[str, Mapping[str, Any]] | None = None,
        threads: int = 4,
    ) -> None:
        self.context = context
        channel = can_channel or f"canfield-{os.getpid()}-{id(self):x}"
        bus = {"can_interface": can_interface, "can_channel": channel}
        overrides = {name: dict(values) for name, values in (parameters or {}).items()}
        common: dict[str, Any] = {"namespace": namespace}
        if context is not None:
            common["context"] = context
        self.nodes: list[Node] = []
        self.drive_sim: DriveSimulatorNode | None = None
        if simulate:
            self.drive_sim = DriveSimulatorNode(
                parameter_overrides=_parameters({**bus, **overrides.get("drive_sim", {})}),
                **common,
            )
            self.nodes.append(self.drive_sim)
        self.bridge = CanBridgeNode(
            parameter_overrides=_parameters({**bus, **overrides.get("can_bridge", {})}), **common
        )
        self.fault_monitor = FaultMonitorNode(
            parameter_overrides=_parameters(overrides.get("fault_monitor")), **common
        )
        self.controller = ControllerNode(
            parameter_overrides=_parameters(overrides.get("controller")), **common
        )
        self.nodes += [self.bridge, self.fault_monitor, self.controller]
        executor_kwargs: dict[str, Any] = {"num_threads": threads}
        if context is not None:
            executor_kwargs["context"] = context
        self.executor = MultiThreadedExecutor(**executor_kwargs)
        for node in self.nodes:
            self.executor.add_node(node)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        #: Callbacks that raised while the system spun (each logged with its traceback).
        self.callback_errors = 0

    def add_node(self, node: Node) -> None:
        """Spin another node (e.g. a client) on the system's executor."""
        self.executor.add_node(node)

    def start(self) -> "CanfieldSystem":
        """Spin the executor in a background thread; returns self."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._spin, name="canfield-executor",
                                            daemon=True)
            self._thread.start()
        return self

    def _spin(self) -> None:
        # spin_once in a loop rather than spin(): shutdown() stops the loop and joins the
        # thread before the executor is torn down, so no callback runs on a dying node.
        while not self._stop.is_set() and self.executor.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:
                return  # the context was shut down under us: normal at exit
            except Exception as error:  # noqa: BLE001 - one node's bug must not stop the others
                if not self.executor.context.ok():
                    # Ctrl-C can shut the context down while the wait set is being built
                    # (rclpy raises its RCLError, a RuntimeError): normal at exit.
                    return
                # The executor re-raises a callback's exception here: in one process that
                # would stop every node (the bridge's services, the drives' setpoints). Log
                # it with its traceback, loudly, and go on spinning the others.
                self.callback_errors += 1
                _logger.error(f"a callback raised {type(error).__name__}: {error}\n"
                              + "".join(traceback.format_exception(error)))

    def spin_forever(self) -> None:
        """Spin in the calling thread until the context shuts down (Ctrl-C)."""
        self._spin()

    def shutdown(self) -> None:
        """Stop spinning, then destroy the controller first and the simulator last.

        The bridge halts and disables the drives in its own teardown, which needs no
        executor.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=2.0)

    def __enter__(self) -> "CanfieldSystem":
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.shutdown()

