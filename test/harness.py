"""The shared test harness: waiting for conditions, calling services, node processes.

Every test that starts nodes or processes uses these (``import harness``; test/ is on
``sys.path`` through test/conftest.py, and scripts/soak_reliability.py puts it there),
so a fix to how a process is stopped or a wait fails reaches every one of them:

* :func:`wait_for` (wall clock, a background executor spins) and :func:`spin_until`
  (spin an executor here until a condition holds);
* :func:`call_service`: one ROS service call with a time-out, spinning an executor;
* :func:`start_logged_process`, :func:`stop_process`: a process whose output goes to a
  file, stopped with SIGINT and killed after a grace time -- its whole process group when
  it leads one (``own_group=True``);
* :class:`NodeProcesses`: the package's nodes, each ``python -m canfield_ros.nodes.<node>``
  with the config/*.yaml files, on one CAN channel (udp_multicast);
* :class:`Spinner`: a multi-threaded executor spun in a background thread.

The ROS imports are inside the functions: this module is imported by pure tests too.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / 'config'
NAMESPACE = '/canfield'
#: The nodes :class:`NodeProcesses` starts (modules of canfield_ros).
MODULES = ('drive_sim', 'can_bridge', 'controller', 'fault_monitor')
#: The drives' consumer heartbeat time of the multi-process tests, ms (config/drives.yaml:
#: 1000). On a loaded 2-core machine the bridge's SYNC/heartbeat thread was seen stalled
#: for 334 ms while other node processes started, which faults the drives before a test
#: begins; the mechanism is the same with a longer time.
MASTER_HEARTBEAT_TIMEOUT_MS = 1000


def unique_channel(prefix: str = 'canfield-test') -> str:
    """A CAN channel name (virtual or udp_multicast) no other test or process uses."""
    return f'{prefix}-{os.getpid()}-{uuid.uuid4().hex[:8]}'


# ======================================================================================
# Waiting
# ======================================================================================
def wait_for(predicate: Callable[[], Any], timeout: float, what: str,
             check: Callable[[], None] | None = None, period: float = 0.005) -> float:
    """Wait (sleeping ``period`` s between tries) until ``predicate()`` is true.

    Parameters
    ----------
    predicate : callable () -> bool
    timeout : float
        Wall-clock limit, s.
    what : str
        What is waited for, for the failure message.
    check : callable () -> None, optional
        Called between tries; raises to fail at once (e.g. :meth:`NodeProcesses.check_alive`).
    period : float
        Sleep between tries, s.

    Returns
    -------
    float
        The ``time.monotonic()`` at which the predicate held.

    Raises
    ------
    AssertionError
        On the time-out, naming ``what``.
    """
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return time.monotonic()
        if check is not None:
            check()
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(period)


def spin_until(executor, predicate: Callable[[], Any], timeout: float,
               period: float = 0.05, check: Callable[[], None] | None = None) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` seconds pass.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        Executor whose nodes' callbacks should run.
    predicate : callable () -> bool
        Checked before each spin; spinning stops as soon as it holds.
    timeout : float
        Wall-clock limit in seconds.
    period : float
        Longest single wait for work, in seconds.
    check : callable () -> None, optional
        Called between spins; raises to fail at once (e.g. a node process that died).

    Returns
    -------
    bool
        The final value of ``predicate()`` (False means the timeout was reached).
    """
    deadline = time.monotonic() + timeout
    while not predicate():
        if check is not None:
            check()
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return bool(predicate())
        executor.spin_once(timeout_sec=min(period, remaining))
    return True


def call_service(executor, client, request=None, timeout: float = 10.0,
                 period: float = 0.02) -> Any:
    """Call a ROS service and wait for the answer, spinning ``executor``.

    Parameters
    ----------
    executor : rclpy.executors.Executor or None
        Spun while waiting; None when a background executor (:class:`Spinner`) spins the
        client's node.
    client : rclpy.client.Client
    request : optional
        The request; default an empty one of the client's type.
    timeout : float
        Limit for the service to appear and, again, for the answer, s.

    Returns
    -------
    The response.

    Raises
    ------
    AssertionError
        When the service does not appear or does not answer in time, naming it.
    """
    if request is None:
        request = client.srv_type.Request()

    def wait(predicate: Callable[[], Any]) -> bool:
        if executor is None:
            deadline = time.monotonic() + timeout
            while not predicate() and time.monotonic() < deadline:
                time.sleep(period)
            return bool(predicate())
        return spin_until(executor, predicate, timeout, period)

    assert wait(client.service_is_ready), f'service {client.srv_name} not available after {timeout} s'
    future = client.call_async(request)
    assert wait(future.done), f'no answer from {client.srv_name} within {timeout} s'
    return future.result()


# ======================================================================================
# Processes
# ======================================================================================
def start_logged_process(command: Sequence[str], log_path: Path, *,
                         env: dict[str, str] | None = None, cwd: Path = REPO,
                         own_group: bool = False, append: bool = False,
                         **popen_kwargs: Any) -> subprocess.Popen:
    """Start ``command`` with stdout and stderr to ``log_path`` (unbuffered Python).

    A file, not a pipe: a full pipe would block the process. ``own_group`` starts it in
    a new session (its own process group), which :func:`stop_process` then signals as a
    whole. The process gets ``log_path`` and ``own_group`` attributes.
    """
    child_env = dict(os.environ, PYTHONUNBUFFERED='1')
    if env:
        child_env.update(env)
    with open(log_path, 'a' if append else 'w') as log:
        process = subprocess.Popen(list(command), cwd=cwd, env=child_env, stdout=log,
                                   stderr=subprocess.STDOUT, text=True,
                                   start_new_session=own_group, **popen_kwargs)
    process.log_path = Path(log_path)
    process.own_group = own_group
    return process


def _signal(process: subprocess.Popen, sig: int) -> bool:
    """Send ``sig`` to the process (its group when it leads one); False if it is gone."""
    try:
        if getattr(process, 'own_group', False):
            os.killpg(process.pid, sig)
        elif process.poll() is None:
            process.send_signal(sig)
        else:
            return False
    except ProcessLookupError:
        return False
    return True


def stop_process(process: subprocess.Popen, grace: float = 10.0, first: int = signal.SIGINT,
                 then: Iterable[int] = (signal.SIGKILL,)) -> int:
    """Stop a process: ``first``, wait up to ``grace`` s, then each of ``then`` (5 s each).

    A process that leads its own group (``own_group``) is signalled as a group, and the
    group is killed at the end (the leader may have gone while others of it live on).

    Returns
    -------
    int
        The exit code (negative: the signal that ended it).
    """
    for sig, wait in ((first, grace), *((s, 5.0) for s in then)):
        if process.poll() is not None and not getattr(process, 'own_group', False):
            break
        if not _signal(process, sig):
            break
        try:
            process.wait(timeout=wait)
            break
        except subprocess.TimeoutExpired:
            continue
    if getattr(process, 'own_group', False):
        _signal(process, signal.SIGKILL)
    return process.wait()


def process_output(process: subprocess.Popen) -> str:
    """The output so far of a :func:`start_logged_process` process."""
    return process.log_path.read_text(errors='replace')


def node_command(name: str, *params_files: Path, overrides: Sequence[str] = ()) -> list[str]:
    """``python -m canfield_ros.nodes.<name> --ros-args`` with geometry, drives, can_bus and the
    node's own config file, then ``params_files``, then ``-p`` ``overrides``."""
    command = [sys.executable, '-m', f'canfield_ros.nodes.{name}', '--ros-args']
    for config in ('geometry.yaml', 'drives.yaml', 'can_bus.yaml', f'{name}.yaml'):
        command += ['--params-file', str(CONFIG / config)]
    for path in params_files:
        command += ['--params-file', str(path)]
    for override in overrides:
        command += ['-p', override]
    return command


def drive_sim_overrides(folder: Path) -> Path:
    """A parameter file with the simulator's ground truth on (read-only, so set at start).

    The node's own section: a wildcard ``-p`` would lose against the config file's. The
    rate stays at 50 Hz: more would load the simulator, whose timing matters most, on 2
    cores.
    """
    path = folder / 'drive_sim_ground_truth.yaml'
    path.write_text(f'{NAMESPACE}/drive_sim:\n  ros__parameters:\n'
                    '    publish_ground_truth: true\n')
    return path


class NodeProcesses:
    """Starts node processes on one CAN channel; stops every one of them at the end.

    Each node is ``python -m canfield_ros.nodes.<name>`` with the config files, on
    ``udp_multicast`` channel ``channel``, the master heartbeat time
    :data:`MASTER_HEARTBEAT_TIMEOUT_MS`, its output in ``folder``. ``own_group`` starts
    each in its own process group (signalled as a whole).
    """

    def __init__(self, folder: Path, channel: str, *, own_group: bool = False) -> None:
        self.folder = folder
        self.channel = channel
        self.own_group = own_group
        self.running: dict[str, subprocess.Popen] = {}
        self.finished: list[tuple[str, int, str, bool]] = []  # name, code, log, killed
        self._starts = 0
        self._drive_sim_overrides = drive_sim_overrides(folder)

    def env(self) -> dict[str, str]:
        """The environment of the node processes (beyond the test's own)."""
        return {'ROS_LOG_DIR': str(self.folder / 'ros_log')}

    def start(self, *names: str, log_name: Callable[[int, str], str] | None = None) -> None:
        """Start these nodes (in parallel: Popen does not wait for them); the log of the
        k-th start of ``name`` is ``log_name(k, name)`` (default ``'kk-name.log'``)."""
        for name in names:
            assert name in MODULES and name not in self.running, name
            extra = [self._drive_sim_overrides] if name == 'drive_sim' else []
            # Wildcard overrides after the files: the bus is only in can_bus.yaml's '/**'.
            command = node_command(name, *extra, overrides=(
                'can_interface:=udp_multicast', f'can_channel:={self.channel}',
                f'master_heartbeat_timeout_ms:={MASTER_HEARTBEAT_TIMEOUT_MS}'))
            self._starts += 1
            log = log_name(self._starts, name) if log_name else f'{self._starts:02d}-{name}.log'
            self.running[name] = start_logged_process(
                command, self.folder / log, env=self.env(), own_group=self.own_group,
                append=log_name is not None)

    def log(self, name: str) -> str:
        process = self.running.get(name)
        return process_output(process) if process is not None else ''

    def check_alive(self) -> None:
        """Fail at once (with its output) if a node process died on its own."""
        for name, process in self.running.items():
            if process.poll() is not None:
                raise AssertionError(f'{name} exited with {process.returncode}:\n'
                                     f'{process_output(process)[-4000:]}')

    def kill(self, name: str) -> None:
        """Crash a node: SIGKILL, no clean-up."""
        process = self.running.pop(name)
        stop_process(process, grace=10.0, first=signal.SIGKILL, then=())
        self.finished.append((name, process.returncode, process_output(process), True))

    def stop(self, name: str) -> tuple[int, str]:
        """SIGINT, wait (SIGKILL after 10 s); returns the exit code and the output."""
        process = self.running.pop(name)
        if getattr(process, 'own_group', False):
            _signal(process, signal.SIGCONT)  # never leave one stopped
        stop_process(process, grace=10.0)
        output = process_output(process)
        self.finished.append((name, process.returncode, output, False))
        return process.returncode, output

    def stop_all(self) -> None:
        """Stop the users of the bus first, the bridge (it disables the drives), the
        simulator last."""
        for name in ('controller', 'fault_monitor', 'can_bridge', 'drive_sim'):
            if name in self.running:
                self.stop(name)

    def assert_clean_exits(self) -> None:
        for name, code, output, killed in self.finished:
            if killed:
                assert code == -signal.SIGKILL, (name, code)
                continue
            assert code == 0, f'{name} exited with {code}:\n{output[-4000:]}'
            assert 'Traceback' not in output, f'{name}:\n{output[-4000:]}'


# ======================================================================================
# The test process's ROS side
# ======================================================================================
class Spinner:
    """A MultiThreadedExecutor spun in a background thread (ScenarioClient.call and the
    injector wait on futures, so something else must spin)."""

    def __init__(self, context, num_threads: int = 4) -> None:
        from rclpy.executors import MultiThreadedExecutor
        self.executor = MultiThreadedExecutor(num_threads=num_threads, context=context)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='test-executor', daemon=True)
        self._nodes: list[Any] = []

    def add(self, node):
        self._nodes.append(node)
        self.executor.add_node(node)
        if not self._thread.is_alive():
            self._thread.start()
        return node

    def _spin(self) -> None:
        # spin_once in a loop, not spin(): shutdown() must not pull the executor's guard
        # condition from under a running wait.
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def shutdown(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        for node in self._nodes:
            node.destroy_node()


def wait_for_services(node, names: list[str], check: Callable[[], None] | None = None,
                      timeout: float = 20.0) -> None:
    """Wait until every (Trigger) service in ``names`` is up (a background executor
    spins ``node``)."""
    from std_srvs.srv import Trigger
    clients = [node.create_client(Trigger, name) for name in names]
    try:
        wait_for(lambda: all(c.service_is_ready() for c in clients), timeout,
                 f'the services {names}', check, period=0.05)
    finally:
        for client in clients:
            node.destroy_client(client)


def graph_has(node, topic: str, subscriber: str, publisher: str | None) -> bool:
    """Whether ``subscriber`` subscribes to ``topic`` (and ``publisher`` publishes it)."""
    subscribed = any(info.node_name == subscriber
                     for info in node.get_subscriptions_info_by_topic(topic))
    published = publisher is None or any(info.node_name == publisher
                                         for info in node.get_publishers_info_by_topic(topic))
    return subscribed and published
