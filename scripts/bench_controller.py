#!/usr/bin/env python3
"""Benchmark of the controller node: command -> trajectory latency, and a 1 kHz storm.

Not a test: it prints figures. Every run measures its own baseline, a bare rclpy echo
(JointState in -> the same message out) in a separate process, with the same probe, so the
ratio controller / echo is meaningful on any machine.

Layout (three processes, DDS over loopback inside a private network namespace; the script
enters one itself with ``unshare -rn`` unless ``CANFIELD_NETNS=1``):

* the controller, ``python -m canfield_ros.nodes.controller`` (namespace /canfield);
* the echo node, for the baseline;
* this probe: a fake CAN bridge (executes each joint_trajectory perfectly and publishes
  joint_states every 10 ms) and the user, who publishes one command at a time and
  records when the trajectory (or the echo) arrives.

Two measures of each latency, for the echo and the controller alike:

* **round trip**: probe publish -> reply received by the probe (two DDS hops and the
  probe's own executor included);
* **in node**: the message's reception by the middleware in the node (rclpy message
  info ``received_timestamp``) -> the reply's ``publish()`` returned, i.e. "command
  received -> trajectory published"; the controller reports it in ``status``
  (``command_latency_ms``), the echo on ``echo/latency``.

Phases
------
1. Echo baseline: N messages, one at a time.
2. Controller: N commands cycling through all four schemes, one at a time, while the
   joint moves (so most plans replace a motion in progress).
3. Storm: base-angle commands at 1 kHz for ``--storm-seconds`` (default 60). Every target
   is unique, so each trajectory names the command it answers: latency and staleness per
   second, the controller's resident memory each second, and whether the last command won.

Usage::

    .venv/bin/python scripts/bench_controller.py [--samples 500] [--storm-seconds 60]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

ECHO_CODE = """
import time
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
rclpy.init()
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)
node = Node('echo', namespace='/canfield')
publisher = node.create_publisher(JointState, 'echo/out', qos)
report = node.create_publisher(Float64, 'echo/latency', 10)
def echo(message, info):
    publisher.publish(message)
    # Reported after the echo, as the controller reports in status after the trajectory.
    report.publish(Float64(data=(time.time_ns() - info['received_timestamp']) * 1e-6))
node.create_subscription(JointState, 'echo/in', echo, qos)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
"""


def enter_private_netns() -> None:
    """Re-run this script in a fresh network namespace with only loopback."""
    if os.environ.get("CANFIELD_NETNS") == "1":
        return
    inner = "ip link set lo up; ip route add 224.0.0.0/4 dev lo; exec \"$0\" \"$@\""
    env = dict(os.environ, CANFIELD_NETNS="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_LOG_DIR", "/tmp/canfield-bench-log")
    os.makedirs(env["ROS_LOG_DIR"], exist_ok=True)
    result = subprocess.run(["unshare", "-rn", "sh", "-c", inner, sys.executable, *sys.argv], env=env)
    sys.exit(result.returncode)


def percentiles(values_ms: list[float]) -> str:
    import numpy as np

    if not values_ms:
        return "no samples"
    a = np.asarray(values_ms)
    return (f"p50 {np.percentile(a, 50):.3f} ms  p99 {np.percentile(a, 99):.3f} ms  "
            f"max {a.max():.3f} ms  (n={a.size})")


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=500, help="commands per latency phase")
    parser.add_argument("--storm-seconds", type=float, default=60.0, help="length of the 1 kHz storm [s]")
    parser.add_argument("--storm-rate", type=float, default=1000.0, help="storm command rate [Hz]")
    arguments = parser.parse_args()
    enter_private_netns()

    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from geometry_msgs.msg import Vector3Stamped
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory

    from canfield_ros.ros.qos import COMMAND_QOS, FEEDBACK_QOS, LATCHED_QOS, TRAJECTORY_QOS
    from canfield_ros.core.kinematics import Geometry, Limits, base_angles_from_pointing
    from canfield_ros.ros.ros_conversions import seconds_from_time
    from canfield_ros.core.setpoint_stream import Trajectory as BridgeTrajectory

    geometry = Geometry(0.08, 0.12)
    limits = Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)
    home = base_angles_from_pointing(geometry, [0.0, 0.0, 0.09], limits=limits).base_angles

    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    controller = subprocess.Popen([sys.executable, "-m", "canfield_ros.nodes.controller"], env=env, cwd=REPO,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    echo = subprocess.Popen([sys.executable, "-c", ECHO_CODE], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    rclpy.init()
    probe = Node("bench_probe", namespace="/canfield")
    lock = threading.Lock()
    state = {"trajectory": None, "position": home.copy()}
    received: list[tuple[float, JointTrajectory]] = []
    echoed: dict[str, float] = {}
    arrival = threading.Event()

    def on_trajectory(message: JointTrajectory) -> None:
        now = time.perf_counter()
        times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in message.points])
        trajectory = BridgeTrajectory(
            seconds_from_time(message.header.stamp), times,
            np.array([list(p.positions) for p in message.points]),
            np.array([list(p.velocities) for p in message.points]))
        with lock:
            state["trajectory"] = trajectory
            received.append((now, message))
        arrival.set()

    def on_echo(message: JointState) -> None:
        echoed[message.header.frame_id] = time.perf_counter()
        arrival.set()

    echo_in_node: list[float] = []
    status_latency: list[float] = []  # command_latency_ms of accepted commands, in order

    def on_echo_latency(message: Float64) -> None:
        echo_in_node.append(message.data)

    def on_status(message: DiagnosticStatus) -> None:
        values = {kv.key: kv.value for kv in message.values}
        if values.get("result") == "accepted" and "command_latency_ms" in values:
            with lock:
                status_latency.append(float(values["command_latency_ms"]))

    def tick() -> None:
        with lock:
            trajectory = state["trajectory"]
        if trajectory is not None:
            state["position"] = trajectory.sample(probe.get_clock().now().nanoseconds * 1e-9)
        message = JointState(name=["theta1", "theta2", "theta3"], position=[float(v) for v in state["position"]])
        message.header.stamp = probe.get_clock().now().to_msg()
        joint_states.publish(message)

    echo_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)
    joint_states = probe.create_publisher(JointState, "joint_states", FEEDBACK_QOS)
    commands = {scheme: probe.create_publisher(JointState, f"command/{scheme}", COMMAND_QOS)
                for scheme in ("base_angles", "tpp", "pointing")}
    direction = probe.create_publisher(Vector3Stamped, "command/direction", COMMAND_QOS)
    echo_in = probe.create_publisher(JointState, "echo/in", echo_qos)
    probe.create_subscription(JointTrajectory, "joint_trajectory", on_trajectory, TRAJECTORY_QOS)
    probe.create_subscription(JointState, "echo/out", on_echo, echo_qos)
    probe.create_subscription(Float64, "echo/latency", on_echo_latency, 10)
    probe.create_subscription(DiagnosticStatus, "status", on_status, LATCHED_QOS)
    probe.create_timer(0.01, tick)
    enable = probe.create_client(Trigger, "enable")
    executor = SingleThreadedExecutor()
    executor.add_node(probe)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()

    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (
                probe.count_subscribers("/canfield/command/pointing") == 0
                or probe.count_subscribers("/canfield/echo/in") == 0
                or not enable.service_is_ready()):
            time.sleep(0.1)
        time.sleep(1.0)  # joint_states reach the controller
        future = enable.call_async(Trigger.Request())
        while not future.done():
            time.sleep(0.01)
        if not future.result().success:
            print(f"bench: cannot enable the controller: {future.result().message}")
            return 1

        # ---------------- phase 1: echo baseline
        echo_latency = []
        for index in range(arguments.samples):
            message = JointState(name=["tilt", "azimuth", "plunge"], position=[0.3, 0.01 * index, 0.09])
            message.header.frame_id = str(index)
            arrival.clear()
            sent = time.perf_counter()
            echo_in.publish(message)
            arrival.wait(1.0)
            if str(index) in echoed:
                echo_latency.append((echoed[str(index)] - sent) * 1e3)
            time.sleep(0.01)

        # ---------------- phase 2: controller, one command at a time, all schemes
        def pointing(index: int) -> None:
            commands["pointing"].publish(JointState(
                name=["tilt", "azimuth", "plunge"],
                position=[0.2 + 0.3 * (index % 3) / 2.0, -math.pi + 2.0 * math.pi * ((index * 7) % 20) / 20.0, 0.09]))

        def slew(index: int) -> None:
            message = Vector3Stamped()
            message.header.frame_id = "canfield_base"
            azimuth = 2.0 * math.pi * ((index * 3) % 16) / 16.0
            message.vector.x, message.vector.y, message.vector.z = 0.4 * math.cos(azimuth), 0.4 * math.sin(azimuth), 1.0
            direction.publish(message)

        def base(index: int) -> None:
            offset = 0.15 * math.sin(index)
            target = home + [offset, -offset, 0.5 * offset]
            commands["base_angles"].publish(JointState(position=[float(v) for v in target]))

        def tpp(index: int) -> None:
            commands["tpp"].publish(JointState(name=["theta", "p", "phi"],
                                               position=[2.2 + 0.1 * math.sin(index), 0.088, 0.3 * math.cos(index)]))

        senders = [("pointing", pointing), ("direction", slew), ("base_angles", base), ("tpp", tpp)]
        latency: dict[str, list[float]] = {name: [] for name, _ in senders}
        in_node: dict[str, list[float]] = {name: [] for name, _ in senders}
        missing = 0
        for index in range(arguments.samples):
            name, send = senders[index % len(senders)]
            with lock:
                count = len(received)
                status_before = len(status_latency)
            arrival.clear()
            sent = time.perf_counter()
            send(index)
            got = False
            end = sent + 0.5
            while time.perf_counter() < end:
                arrival.wait(0.05)
                arrival.clear()
                with lock:
                    if len(received) > count:
                        latency[name].append((received[count][0] - sent) * 1e3)
                        got = True
                        break
            missing += not got
            time.sleep(0.03)  # the joint keeps moving: most commands replace a motion
            with lock:
                # The first "accepted" status after the send is this command's.
                if got and len(status_latency) > status_before:
                    in_node[name].append(status_latency[status_before])

        def report(title: str, echo_values: list[float], per_scheme: dict[str, list[float]]) -> None:
            every = [v for values in per_scheme.values() for v in values]
            print(title)
            print(f"echo baseline       : {percentiles(echo_values)}")
            for name, values in per_scheme.items():
                print(f"controller {name:<9}: {percentiles(values)}")
            print(f"controller all      : {percentiles(every)}")
            if every and echo_values:
                ratio50 = np.percentile(every, 50) / np.percentile(echo_values, 50)
                ratio99 = np.percentile(every, 99) / np.percentile(echo_values, 99)
                print(f"ratio controller/echo: p50 {ratio50:.2f}x  p99 {ratio99:.2f}x")

        report("== round trip: probe publish -> reply received by the probe (ms) ==", echo_latency, latency)
        print(f"(no answer: {missing}, i.e. rejected or timed out)")
        report("== in node: received by the middleware -> reply published (ms) ==", echo_in_node[-len(echo_latency):],
               in_node)
        print("targets: command received -> trajectory published p99 <= 2 ms, and <= 2x the bare rclpy echo")

        # ---------------- phase 3: storm
        period = 1.0 / arguments.storm_rate
        targets: dict[int, tuple[int, float]] = {}
        with lock:
            first = len(received)
            first_status = len(status_latency)
        memory: list[tuple[float, int]] = [(0.0, rss_kib(controller.pid))]
        start = time.perf_counter()
        next_send = start
        index = 0
        next_memory = start + 1.0
        while time.perf_counter() - start < arguments.storm_seconds:
            now = time.perf_counter()
            if now >= next_send:
                # Unique targets (a 1e-9 rad step per command) on a slow sine of +-0.1 rad.
                offset = 0.1 * math.sin(2.0 * math.pi * index / 2000.0)
                target = home + np.array([offset, -0.5 * offset, 0.5 * offset])
                target[0] += index * 1e-9
                targets[int(round(target[0] * 1e9))] = (index, now)
                commands["base_angles"].publish(JointState(position=[float(v) for v in target]))
                index += 1
                next_send += period
            if now >= next_memory:
                memory.append((now - start, rss_kib(controller.pid)))
                next_memory += 1.0
            time.sleep(max(0.0, min(next_send, next_memory) - time.perf_counter()))
        sent_count = index
        last_index = sent_count - 1
        time.sleep(1.0)
        with lock:
            storm = received[first:]
        answered = []
        for when, message in storm:
            key = int(round(message.points[-1].positions[0] * 1e9))
            if key in targets:
                command, sent = targets[key]
                answered.append((when - start, command, (when - sent) * 1e3))
        final_key = int(round(storm[-1][1].points[-1].positions[0] * 1e9)) if storm else None
        latest_wins = final_key is not None and targets.get(final_key, (None,))[0] == last_index
        print(f"== storm: {sent_count} base-angle commands at {arguments.storm_rate:.0f} Hz for "
              f"{arguments.storm_seconds:.0f} s ==")
        print(f"trajectories published: {len(storm)} ({len(storm) / max(sent_count, 1):.1%} of the commands; "
              "the rest were superseded before being read: latest wins)")
        print(f"last command answered last (latest wins): {latest_wins}")
        if answered:
            data = np.array(answered)
            seconds = np.floor(data[:, 0]).astype(int)
            windows = [data[seconds == k, 2] for k in range(int(arguments.storm_seconds))]
            windows = [w for w in windows if w.size]
            early = np.concatenate(windows[: max(1, len(windows) // 6)])
            late = np.concatenate(windows[-max(1, len(windows) // 6):])
            print(f"latency command -> its trajectory, whole storm: {percentiles(list(data[:, 2]))}")
            print(f"  first sixth: p50 {np.percentile(early, 50):.3f} ms p99 {np.percentile(early, 99):.3f} ms; "
                  f"last sixth: p50 {np.percentile(late, 50):.3f} ms p99 {np.percentile(late, 99):.3f} ms")
            with lock:
                storm_in_node = status_latency[first_status:]
            print(f"in node (received -> trajectory published), whole storm: {percentiles(storm_in_node)}")
            print(f"  per-second p99 range: {min(np.percentile(w, 99) for w in windows):.3f} .. "
                  f"{max(np.percentile(w, 99) for w in windows):.3f} ms")
        rss = np.array([m for _, m in memory if m > 0])
        if rss.size:
            print(f"controller RSS: start {rss[0] / 1024:.1f} MiB, end {rss[-1] / 1024:.1f} MiB, "
                  f"max {rss.max() / 1024:.1f} MiB; growth over the last half "
                  f"{(rss[-1] - rss[rss.size // 2]) / 1024:+.2f} MiB")
    finally:
        executor.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        rclpy.try_shutdown()
        for process in (controller, echo):
            process.terminate()
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                process.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
