"""The package builds as a ROS workspace package with colcon and installs where
`ros2 run` and the ament index look."""
import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'canfield_ros'
EXCLUDE = {'.venv', 'build', 'install', 'log', '.git', '__pycache__', '.pytest_cache',
           '.hypothesis', 'out'}


def console_script_names() -> list[str]:
    """The executable names in setup.py's CONSOLE_SCRIPTS list."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in tree.body:
        if (isinstance(node, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == 'CONSOLE_SCRIPTS'
                        for t in node.targets)):
            entries = ast.literal_eval(node.value)
            return [entry.split('=', 1)[0].strip() for entry in entries]
    raise AssertionError('setup.py has no CONSOLE_SCRIPTS list')


def find_colcon() -> str:
    candidate = Path(sys.executable).parent / 'colcon'
    if candidate.exists():
        return str(candidate)
    found = shutil.which('colcon')
    if found is None:
        pytest.fail('colcon not found: run scripts/setup_env.sh')
    return found


def ignore(directory, names):
    return [n for n in names if n in EXCLUDE or n.endswith('.egg-info')]


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory) -> Path:
    """A workspace holding a copy of this package, built with `colcon build`."""
    ws = tmp_path_factory.mktemp('ws')
    shutil.copytree(REPO, ws / 'src' / PACKAGE, ignore=ignore, symlinks=True)
    env = dict(os.environ)
    # A user's colcon defaults or a sourced ROS install must not change the result.
    env['COLCON_HOME'] = str(ws / '.colcon')
    for var in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'CMAKE_PREFIX_PATH', 'PYTHONPATH'):
        env.pop(var, None)
    result = subprocess.run(
        [find_colcon(), 'build', '--base-paths', 'src', '--event-handlers', 'console_direct-'],
        cwd=ws, env=env, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, (
        f'colcon build failed ({result.returncode}):\n{result.stdout[-4000:]}\n'
        f'{result.stderr[-4000:]}')
    return ws / 'install' / PACKAGE


def test_console_scripts_installed_for_ros2_run(colcon_install):
    names = console_script_names()
    assert 'canfield-kin' in names
    lib = colcon_install / 'lib' / PACKAGE
    missing = [n for n in names if not os.access(lib / n, os.X_OK)]
    assert not missing, f'not executable in {lib}: {missing}'


def test_pip_puts_only_canfield_names_on_path():
    # The venv of scripts/setup_env.sh is a pip (editable) install: every executable is
    # there under a name of our own, and python-can's `can_bridge` is still python-can's.
    bin_dir = Path(sys.executable).parent
    for name in console_script_names():
        path_name = name if name.startswith('canfield-') else 'canfield-' + name.replace('_', '-')
        script = bin_dir / path_name
        assert os.access(script, os.X_OK), f'{path_name} missing from {bin_dir}'
        assert 'canfield_ros' in script.read_text(), script
        if path_name != name:
            other = bin_dir / name
            assert not other.exists() or 'canfield_ros' not in other.read_text(), (
                f'{other} is ours: it shadows another package\'s command')
    can_bridge = bin_dir / 'can_bridge'
    assert can_bridge.exists() and 'can.bridge' in can_bridge.read_text(), (
        "python-can's can_bridge must stay python-can's")


def test_package_xml_and_ament_index_installed(colcon_install):
    share = colcon_install / 'share'
    assert (share / PACKAGE / 'package.xml').read_text() == (REPO / 'package.xml').read_text()
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PACKAGE).is_file()


def test_config_files_installed(colcon_install):
    sources = sorted(p.name for p in (REPO / 'config').glob('*.yaml'))
    assert sources, 'config/ has no *.yaml'
    installed = sorted(p.name for p in (colcon_install / 'share' / PACKAGE / 'config').glob('*.yaml'))
    assert installed == sources


def test_launch_files_installed(colcon_install):
    sources = sorted(p.name for p in (REPO / 'launch').glob('*.launch.py'))
    launch_dir = colcon_install / 'share' / PACKAGE / 'launch'
    installed = sorted(p.name for p in launch_dir.glob('*.launch.py'))
    assert installed == sources


def test_installed_package_imports_from_install_tree(colcon_install):
    site = colcon_install / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' \
        / 'site-packages'
    env = dict(os.environ, PYTHONPATH=str(site))
    result = subprocess.run(
        [sys.executable, '-c', 'import canfield_ros; print(canfield_ros.__file__)'],
        cwd=colcon_install, env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert Path(result.stdout.strip()).resolve().is_relative_to(site.resolve()), result.stdout
