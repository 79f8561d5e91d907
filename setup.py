"""Build script for canfield_ros (ament_python, in the style of ros2/examples).

Installs under colcon (``colcon build``: executables land in ``lib/canfield_ros`` so that
``ros2 run canfield_ros <name>`` finds them) and under pip (``pip install .`` /
``pip install -e .``: executables land in the environment's ``bin/``, each name starting
with ``canfield-`` so that none shadows another package's command).
"""
import sys
from glob import glob

from setuptools import setup

package_name = 'canfield_ros'

# Every executable of the package, one 'name = module:function' per line, under the name
# `ros2 run canfield_ros <name>` uses. Add new nodes and tools here; tests
# (test/test_colcon_build.py) read this list.
CONSOLE_SCRIPTS = [
    'canfield-kin = canfield_ros.apps.cli:main',
    'canfield-demo = canfield_ros.apps.demo:main',
    'can_bridge = canfield_ros.nodes.can_bridge:main',
    'controller = canfield_ros.nodes.controller:main',
    'drive_sim = canfield_ros.nodes.drive_sim:main',
    'fault_monitor = canfield_ros.nodes.fault_monitor:main',
]


def path_name(name: str) -> str:
    """The name an executable gets on PATH (pip): ours, never another package's.

    colcon installs the executables into lib/canfield_ros, where only `ros2 run` looks,
    under their ROS names. pip puts them on PATH, where generic names would shadow other
    packages' commands (python-can ships a `can_bridge`), so there every name starts with
    `canfield-`.
    """
    return name if name.startswith('canfield-') else 'canfield-' + name.replace('_', '-')


# pip builds a wheel (bdist_wheel, editable_wheel, and dist_info for their metadata);
# colcon runs `setup.py develop` or `install` (see setup.cfg).
BUILDING_A_WHEEL = any(command in sys.argv
                       for command in ('bdist_wheel', 'editable_wheel', 'dist_info'))
ENTRY_POINTS = [
    f'{path_name(name.strip()) if BUILDING_A_WHEEL else name.strip()} ={target}'
    for name, target in (entry.split('=', 1) for entry in CONSOLE_SCRIPTS)]

setup(
    name=package_name,
    version='0.1.0',
    # One package per layer (see docs/architecture.md).
    packages=[package_name] + [f'{package_name}.{layer}'
                               for layer in ('core', 'fieldbus', 'ros', 'nodes', 'apps')],
    # The built-in description of the simulated drive (drive_sim --write-eds writes it).
    package_data={package_name + '.fieldbus': ['data/*.eds']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools', 'numpy', 'pyyaml'],
    zip_safe=False,
    maintainer='canfield_ros maintainers',
    maintainer_email='maintainers@canfield-ros.invalid',
    description='Pointing control, CAN drive bridge and fault handling for the Canfield joint.',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': ENTRY_POINTS,
    },
)
