"""The tree passes the linters: ruff with the flake8 (E, F, W) and pep257 (D, numpy
convention) rules of ``ruff.toml``, as ros2/examples run ament_flake8 and ament_pep257.

ruff is pinned in requirements.txt, so scripts/setup_env.sh installs it: a missing ruff
is a broken environment and fails here, it is not skipped.
"""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    # python -m ruff: the ruff of this interpreter's environment (the pinned one), not PATH's.
    result = subprocess.run(
        [sys.executable, '-m', 'ruff', 'check', '--no-cache', '--output-format', 'concise', '.'],
        cwd=REPO, capture_output=True, text=True, timeout=120)
    assert 'No module named ruff' not in result.stderr, (
        'ruff is not installed in this environment: run scripts/setup_env.sh (requirements.txt pins it)')
    assert result.returncode == 0, (
        f'ruff check (config ruff.toml) found problems; fix them (see CONTRIBUTING.md):\n'
        f'{result.stdout}{result.stderr}')
