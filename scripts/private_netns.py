"""Re-run a benchmark script inside a private network namespace (no ROS or CAN traffic
leaves the machine), as scripts/run_tests.sh does for the tests."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def reexec_in_private_netns(script: str) -> None:
    """Re-run ``script`` (with this process's arguments) in a fresh network namespace with
    only loopback, and exit with its code; return at once when already inside one."""
    if os.environ.get('CANFIELD_NETNS') == '1':
        return
    outer = os.readlink('/proc/self/ns/net')
    unshare = ['unshare', '-n'] if os.geteuid() == 0 else ['unshare', '-rn']
    inner = ('source "$CANFIELD_REPO_DIR/scripts/env.sh" && canfield_setup_netns && '
             'exec "$0" "$@"')
    env = dict(os.environ, CANFIELD_OUTER_NETNS=outer, CANFIELD_REPO_DIR=str(REPO))
    completed = subprocess.run([*unshare, 'bash', '-c', inner, sys.executable,
                                str(Path(script).resolve()), *sys.argv[1:]], env=env)
    sys.exit(completed.returncode)
