"""Fixtures for the hardware-in-the-loop (HIL) tier: tests on real SocketCAN.

These tests need a SocketCAN interface (``vcan0`` by default, or the one named by
``CANFIELD_CAN_CHANNEL``). ``scripts/hil_tier.sh`` runs them with
``CANFIELD_HIL=1``, either on the host's vcan0 or inside a User-Mode Linux guest
that has one (docs/hil.md). In an ordinary ``pytest test/`` run they are skipped,
unless the interface exists where pytest runs. Under ``CANFIELD_HIL=1`` a missing
interface makes them fail, never skip: the tier is not allowed to pass silently.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import NamedTuple

import pytest

import harness  # test/harness.py (test/ is on sys.path through test/conftest.py)

#: SocketCAN interface the HIL tests use.
CAN_CHANNEL = os.environ.get("CANFIELD_CAN_CHANNEL", "vcan0")
#: True when scripts/hil_tier.sh runs the tests.
HIL_REQUESTED = os.environ.get("CANFIELD_HIL") == "1"
REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]


def _interface_present(channel: str) -> bool:
    return pathlib.Path("/sys/class/net", channel).exists()


@pytest.fixture(scope="session", autouse=True)
def _require_socketcan() -> None:
    """Skip outside the HIL tier unless the CAN interface exists here."""
    if not HIL_REQUESTED and not _interface_present(CAN_CHANNEL):
        pytest.skip(
            f"HIL test: needs SocketCAN interface {CAN_CHANNEL!r}; "
            "run scripts/hil_tier.sh (sets CANFIELD_HIL=1)"
        )


@pytest.fixture(scope="session")
def can_channel(_require_socketcan: None) -> str:
    """Name of the SocketCAN interface under test, e.g. ``'vcan0'``."""
    if HIL_REQUESTED and not _interface_present(CAN_CHANNEL):
        pytest.fail(f"CANFIELD_HIL=1 but SocketCAN interface {CAN_CHANNEL!r} does not exist")
    return CAN_CHANNEL


def _wait_for_socket(pid: int, timeout_s: float = 5.0) -> None:
    """Wait until process ``pid`` holds a socket, i.e. candump has opened its CAN socket."""
    fd_dir = pathlib.Path(f"/proc/{pid}/fd")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if any(os.readlink(fd).startswith("socket:") for fd in fd_dir.iterdir()):
                time.sleep(0.1)  # socket() precedes bind(); give bind a moment
                return
        except OSError:
            pass
        time.sleep(0.02)
    raise RuntimeError(f"candump (pid {pid}) opened no socket within {timeout_s} s")


@pytest.fixture(scope="session")
def candump_log(can_channel: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[pathlib.Path]:
    """Path of the ``candump -L`` log that records every frame on the bus.

    Under scripts/hil_tier.sh this is the tier's log (``CANFIELD_HIL_CANDUMP_LOG``,
    kept under ``out/hil/``); otherwise a candump is started for the session.
    candump flushes each line, so the log can be read while tests run.
    """
    tier_log = os.environ.get("CANFIELD_HIL_CANDUMP_LOG")
    if tier_log:
        yield pathlib.Path(tier_log)
        return
    candump = shutil.which("candump")
    if candump is None:
        pytest.fail("candump not found (install can-utils)")
    log_path = tmp_path_factory.mktemp("candump") / f"candump-{can_channel}.log"
    with open(log_path, "wb") as out:
        proc = subprocess.Popen([candump, "-L", can_channel], stdout=out, stderr=subprocess.PIPE)
    try:
        _wait_for_socket(proc.pid)
        yield log_path
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def read_candump_log(path: pathlib.Path) -> list[tuple[str, int, bytes]]:
    """Parse a ``candump -L`` log into ``(channel, arbitration_id, data)`` tuples.

    Lines look like ``(1700000000.123456) vcan0 123#DEADBEEF``; remote frames
    (``R``) and CAN FD frames (``##``) are returned with their payload bytes.
    """
    frames = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        can_id, _, payload = parts[2].partition("#")
        if payload.startswith("#"):  # CAN FD: flags nibble then data
            payload = payload[2:]
        if payload.startswith("R"):
            payload = ""
        frames.append((parts[1], int(can_id, 16), bytes.fromhex(payload)))
    return frames


@pytest.fixture(scope="session")
def candump_frames(candump_log: pathlib.Path) -> Callable[[], list[tuple[str, int, bytes]]]:
    """Callable returning the frames logged so far, parsed by :func:`read_candump_log`."""
    return lambda: read_candump_log(candump_log)


class CandumpFrame(NamedTuple):
    """One frame of a ``candump -L`` log, with its timestamp."""

    #: Reception time, seconds since the epoch (candump's clock: ``time.time()``).
    timestamp: float
    #: Interface name, e.g. ``'vcan0'``.
    channel: str
    #: 11- or 29-bit CAN identifier.
    arbitration_id: int
    #: Payload (empty for remote frames).
    data: bytes


def read_candump_log_timed(path: pathlib.Path) -> list[CandumpFrame]:
    """Parse a ``candump -L`` log into :class:`CandumpFrame` records, in log order.

    Same lines as :func:`read_candump_log`, keeping the ``(seconds.micro)`` timestamp;
    a partly written last line is skipped.
    """
    frames = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2] or not parts[0].startswith("("):
            continue
        try:
            timestamp = float(parts[0].strip("()"))
            can_id, _, payload = parts[2].partition("#")
            if payload.startswith("#"):  # CAN FD: flags nibble then data
                payload = payload[2:]
            if payload.startswith("R"):
                payload = ""
            frames.append(CandumpFrame(timestamp, parts[1], int(can_id, 16),
                                       bytes.fromhex(payload)))
        except ValueError:
            continue
    return frames


@pytest.fixture(scope="session")
def candump_records(candump_log: pathlib.Path) -> Callable[[], list[CandumpFrame]]:
    """Callable returning the frames logged so far as timestamped :class:`CandumpFrame`."""
    return lambda: read_candump_log_timed(candump_log)


def start_python(
    args: Sequence[str],
    *,
    env: dict[str, str] | None = None,
    cwd: os.PathLike[str] | str | None = None,
    **popen_kwargs,
) -> subprocess.Popen:
    """Start ``args`` under this interpreter (the repo's venv python) as a new process.

    ``args`` are the interpreter's arguments, e.g. ``['-m', 'canfield_ros.nodes.drive_sim']``
    or ``['-c', code]``. The child inherits the environment (plus ``env``), runs
    unbuffered, in the repo root unless ``cwd`` is given, and in its own process
    group so that it and its children can be signalled together.
    """
    child_env = dict(os.environ)
    child_env["PYTHONUNBUFFERED"] = "1"
    if env:
        child_env.update(env)
    proc = subprocess.Popen(
        [sys.executable, *args],
        env=child_env,
        cwd=cwd if cwd is not None else REPO_ROOT,
        start_new_session=True,
        **popen_kwargs,
    )
    proc.own_group = True  # harness.stop_process signals the whole group
    return proc


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """Stop ``proc`` and its process group gracefully (SIGINT, then SIGTERM, then
    SIGKILL; :func:`harness.stop_process`); return its exit code."""
    return harness.stop_process(proc, grace=timeout_s, first=signal.SIGINT,
                                then=(signal.SIGTERM, signal.SIGKILL))


@pytest.fixture
def python_process() -> Iterator[Callable[..., subprocess.Popen]]:
    """Factory fixture: ``python_process(args, **kw)`` is :func:`start_python`.

    Every process it started and that is still running at teardown is stopped.
    """
    started: list[subprocess.Popen] = []

    def _start(args: Sequence[str], **kwargs) -> subprocess.Popen:
        proc = start_python(args, **kwargs)
        started.append(proc)
        return proc

    yield _start
    for proc in reversed(started):
        stop_process(proc)


@pytest.fixture
def stop_python_process() -> Callable[..., int]:
    """:func:`stop_process` as a fixture: ``stop_python_process(proc, timeout_s=10.0)``.

    For tests that stop a process themselves and check its exit code (``from conftest
    import ...`` is unreliable, since test/ has a conftest.py too).
    """
    return stop_process
