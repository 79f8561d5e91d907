"""The pure layers type-check: mypy with ``mypy.ini`` over canfield_ros/core and
canfield_ros/fieldbus (the layers without ROS; check_untyped_defs, no implicit
Optional, unused ignores reported).

mypy is pinned in requirements.txt, so scripts/setup_env.sh installs it: a missing mypy
is a broken environment and fails here, it is not skipped.
"""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_mypy_finds_nothing_in_the_pure_layers(tmp_path):
    # python -m mypy: the mypy of this interpreter's environment (the pinned one). Its cache
    # goes to a temporary folder: no .mypy_cache in the checkout (nor in colcon's copy).
    result = subprocess.run(
        [sys.executable, '-m', 'mypy', '--config-file', 'mypy.ini', '--cache-dir', str(tmp_path / 'cache')],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    assert 'No module named mypy' not in result.stderr, (
        'mypy is not installed in this environment: run scripts/setup_env.sh (requirements.txt pins it)')
    assert result.returncode == 0, (
        f'mypy (config mypy.ini) found problems in canfield_ros/core or canfield_ros/fieldbus:\n'
        f'{result.stdout}{result.stderr}')
