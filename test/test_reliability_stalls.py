"""Issue 11, items 1-3 across processes: an observer's own stall is never evidence against
a drive, and a drive fault is reported as one (not a stuck motor) to the controller.

Every node is its own process (test/harness.py's NodeProcesses). Stalls are made
deterministically: SIGSTOP a process for 0.3 s or 0.9 s mid-slew, then SIGCONT. Runs only
inside the private network namespace (see conftest.py)::

    CANFIELD_RUN_HIL=0 bash scripts/run_tests.sh test/test_reliability_stalls.py -q
"""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

import harness
from harness import MODULES, NAMESPACE, wait_for, wait_for_services
from test_system_multiprocess import enable, start_system

pytestmark = pytest.mark.ros


def fault_values(message) -> dict[str, str]:
    return {kv.key: kv.value for kv in message.values}


def level(message) -> int:
    return message.level[0] if isinstance(message.level, bytes) else int(message.level)


def call_retrying(client, service: str, attempts: int = 3, timeout: float = 4.0):
    """Call an idempotent Trigger service, again when no answer comes.

    Right after a server process starts, DDS may report its service ready before the
    server's reply writer has matched this client's reader: the reply is then lost (seen
    with a bridge restarted 0.1 s earlier). The request itself is harmless to repeat.
    """
    for attempt in range(attempts):
        try:
            return client.call(service, timeout=timeout)
        except RuntimeError as error:
            if 'did not answer' not in str(error) or attempt == attempts - 1:
                raise


def controller_mode(client) -> str:
    """The mode in the controller's latest status ('' before any)."""
    statuses = list(client.statuses)  # a snapshot: the client only appends to it
    latest = statuses[-1][1] if statuses else None
    return '' if latest is None else fault_values(latest).get('mode', '')


def slew_with_a_stall(client, probe, nodes, process: str, target, stall: float) -> bool:
    """Command ``target``; SIGSTOP ``process`` for ``stall`` s once the joint moves; wait
    until the joint is at the target, or until the drives fault (see below) and the
    system had time to judge. True when the joint reached the target.

    On resuming after a bridge stall mid-slew, the bridge's setpoint stream goes on at the
    speed it had while the drives stood still, and a drive may trip its own following-error
    monitor (EMCY 0x8611, FAULT): a real drive fault caused by the bridge
    (/tmp/issue11_bridge_requests.md, item 8), recovered here before the next slew.
    """
    start = probe.truth()
    client.command('base_angles', target)
    status = client.wait_status()
    assert status['result'] == 'accepted', status
    wait_for(lambda: np.max(np.abs(probe.truth() - start)) > 0.1, 5.0, 'the slew', nodes.check_alive)
    pid = nodes.running[process].pid
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(stall)
    finally:
        os.kill(pid, signal.SIGCONT)

    def settled() -> bool:
        message = probe.latest('fault')
        return np.allclose(probe.truth(), target, atol=1e-4) or (
            message is not None and level(message) != 0 and probe.truth_still())
    wait_for(settled, 10.0, f'the joint at {target} or held after the {process} stall', nodes.check_alive)
    # Longer than any time-out of the monitor (heartbeat 0.35 s, evidence 0.03 s): a
    # false alarm has had every chance to show.
    time.sleep(1.0)
    return bool(np.allclose(probe.truth(), target, atol=1e-4))


@pytest.mark.parametrize('process', ['can_bridge', 'fault_monitor'])
def test_a_stalled_observer_is_no_evidence_against_a_drive(nodes, spinner, ros_context,
                                                           monkeypatch, process):
    """SIGSTOP the bridge (or the monitor) for 0.3 s and for 0.9 s mid-slew: no stuck
    motor, no heartbeat fault, no workspace change. (Before: every drive "heartbeat lost,
    stuck", the joint "fixed".) The slews complete, unless the drives fault on their own
    following error after a bridge stall (see :func:`slew_with_a_stall`)."""
    # The drives' consumer heartbeat time above the longest stall: this test is about the
    # observers, not about drives that really lose their master (the kill test below).
    monkeypatch.setattr(harness, 'MASTER_HEARTBEAT_TIMEOUT_MS', 3000)
    client, probe = start_system(nodes, spinner, ros_context, MODULES)
    wait_for(lambda: probe.latest('fault') is not None and probe.latest('workspace')
             is not None, 10.0, 'the nominal fault and workspace', nodes.check_alive)
    enable(client)
    began = time.monotonic()
    clouds = len(probe.since('workspace'))
    for stall, target in ((0.3, [2.6, 1.4, 2.5]), (0.9, [1.5, 2.6, 1.6])):
        reached = slew_with_a_stall(client, probe, nodes, process, np.array(target), stall)
        faults = [fault_values(m) for _, m in probe.since('fault', began) if level(m) != 0]
        # Never a stuck motor, never a lost heartbeat (the stalled observer's own lateness).
        assert not [f for f in faults if f['stuck_motors'] or f['fault_class'] == 'stuck'], faults
        assert not [f for f in faults if 'heartbeat' in f['drive_faults']], faults
        assert len(probe.since('workspace')) == clouds, 'the workspace changed'
        if not reached:
            # Only the drives' own following-error FAULT (issue11_bridge_requests.md items
            # 8 and 12: after a bridge stall, or a simulator starved on a loaded machine);
            # the controller held on it. Recover for the next slew.
            assert faults and all('0x8611' in f['drive_faults'] for f in faults), faults
            client.call('can_bridge/recover', timeout=10.0)
            wait_for(lambda: level(probe.latest('fault')) == 0, 5.0, 'the fault to clear',
                     nodes.check_alive)
            time.sleep(0.2)
        began = time.monotonic()
    # The controller is not degraded and accepts the next command.
    client.command('base_angles', [2.0, 2.0, 2.0])
    status = client.wait_status()
    assert status['result'] == 'accepted' and status['mode'] != 'fixed', status
    nodes.stop_all()
    nodes.assert_clean_exits()


def test_drives_faulted_by_a_killed_bridge_are_drive_faults_not_stuck_motors(
        nodes, spinner, ros_context):
    """Issue 11, item 2: after the bridge is killed the drives fault on the lost master
    heartbeat; the restarted bridge reports them in FAULT. That is a drive fault of every
    motor (the controller holds and refuses commands, the workspace stays nominal), not
    "motors 1,2,3 stuck: the joint is fixed"; recover is the remedy."""
    client, probe = start_system(nodes, spinner, ros_context, MODULES)
    wait_for(lambda: probe.latest('workspace') is not None, 10.0, 'the nominal workspace',
             nodes.check_alive)
    enable(client)
    clouds = len(probe.since('workspace'))
    start = probe.truth()
    client.command('base_angles', [2.7, 2.7, 2.7])
    assert client.wait_status()['result'] == 'accepted'
    wait_for(lambda: np.max(np.abs(probe.truth() - start)) > 0.1, 5.0, 'the slew', nodes.check_alive)
    nodes.kill('can_bridge')
    wait_for(probe.truth_still, 3.0 + harness.MASTER_HEARTBEAT_TIMEOUT_MS / 1000.0,
             'the drives to stop', nodes.check_alive)
    time.sleep(harness.MASTER_HEARTBEAT_TIMEOUT_MS / 1000.0)  # they fault meanwhile

    restarted_at = time.monotonic()
    nodes.start('can_bridge')
    wait_for_services(probe.node, [f'{NAMESPACE}/can_bridge/recover'], nodes.check_alive)

    def all_faulted() -> bool:
        message = probe.latest('fault')
        return message is not None and level(message) == 2 and \
            fault_values(message)['faulted_motors'] == '1,2,3'
    wait_for(all_faulted, 10.0, 'a drive fault of every motor', nodes.check_alive)
    values = fault_values(probe.latest('fault'))
    assert values['stuck_motors'] == '' and values['fault_class'] in ('drive fault',
                                                                      'communication'), values
    stuck = [fault_values(m) for _, m in probe.since('fault', restarted_at)
             if fault_values(m)['stuck_motors']]
    assert not stuck, stuck
    assert len(probe.since('workspace')) == clouds, 'the workspace changed'
    # The controller holds: a command is refused with the reason.
    wait_for(lambda: client.pointing_log and client.pointing_log[-1][0] > restarted_at,
             10.0, 'the controller to hear the new bridge', nodes.check_alive)
    wait_for(lambda: controller_mode(client) == 'fault', 5.0, 'the controller to hold', nodes.check_alive)
    client.command('base_angles', [2.0, 2.0, 2.0])
    status = client.wait_status()
    assert status['result'] == 'rejected' and 'drive fault' in status['reason'], status
    # Recover: the drives report healthy, the fault clears, commands are accepted again.
    call_retrying(client, 'can_bridge/recover')
    wait_for(lambda: level(probe.latest('fault')) == 0, 5.0, 'the fault to clear', nodes.check_alive)
    time.sleep(0.2)
    client.command('base_angles', [2.0, 2.0, 2.0])
    status = client.wait_status()
    assert status['result'] == 'accepted', status
    wait_for(lambda: np.allclose(probe.truth(), [2.0, 2.0, 2.0], atol=1e-4), 5.0,
             'the joint at the new target', nodes.check_alive)
    nodes.stop_all()
    nodes.assert_clean_exits()


def test_a_quick_drive_reboot_reaches_fault_and_the_controller(nodes, spinner, ros_context):
    """Issue 11, item 3: motor 2's drive power-cycled for 0.15 s mid-slew drops out of
    control in the bridge. Before, ``fault`` stayed OK and the controller kept accepting
    commands (the motor ended 0.5 rad short); now the monitor reports a reboot and the
    controller holds and refuses commands until recover."""
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client, probe = start_system(nodes, spinner, ros_context, MODULES)
    setter = client.create_client(SetParameters, 'drive_sim/set_parameters')
    assert setter.wait_for_service(timeout_sec=10.0)
    future = setter.call_async(SetParameters.Request(parameters=[ParameterMsg(
        name='fault.power_off_time', value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=0.15))]))
    wait_for(future.done, 5.0, 'the power-off time', nodes.check_alive)
    assert future.result().results[0].successful, future.result().results[0].reason
    enable(client)
    start = probe.truth()
    client.command('base_angles', [2.0, 2.9, 2.0])
    assert client.wait_status()['result'] == 'accepted'
    wait_for(lambda: abs(probe.truth()[1] - start[1]) > 0.15, 5.0, 'the slew', nodes.check_alive)
    client.call('drive_sim/power_cycle_motor2', timeout=5.0)

    # Another drive fault of motor 2 may be reported first (e.g. an EMCY it sent before it
    # lost power, seen once in four clean CI runs); the reboot must follow, and nothing is
    # ever a stuck motor.
    def rebooted() -> bool:
        message = probe.latest('fault')
        return message is not None and '2: reboot:' in fault_values(message)['drive_faults']
    wait_for(rebooted, 5.0, 'the reboot reported', nodes.check_alive)
    values = fault_values(probe.latest('fault'))
    assert values['fault_class'] == 'reboot' and values['stuck_motors'] == '', values
    assert all(fault_values(m)['stuck_motors'] == '' for _, m in probe.since('fault')), \
        'a stuck motor was reported'
    # The controller got it too (its own subscription; delivery order across subscribers
    # is not guaranteed): it holds.
    wait_for(lambda: controller_mode(client) == 'fault', 5.0, 'the controller to hold', nodes.check_alive)
    client.command('base_angles', [2.0, 2.0, 2.0])
    status = client.wait_status()
    assert status['result'] == 'rejected' and 'reboot' in status['reason'], status
    client.call('can_bridge/recover', timeout=10.0)
    wait_for(lambda: level(probe.latest('fault')) == 0, 5.0, 'the fault to clear', nodes.check_alive)
    time.sleep(0.2)
    client.command('base_angles', [2.0, 2.9, 2.0])
    assert client.wait_status()['result'] == 'accepted'
    wait_for(lambda: np.allclose(probe.truth(), [2.0, 2.9, 2.0], atol=1e-4), 5.0,
             'the joint at the target after recover', nodes.check_alive)
    nodes.stop_all()
    nodes.assert_clean_exits()
