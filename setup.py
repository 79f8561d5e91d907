"""Build script for canfield_ros (ament_python, in the style of ros2/examples).

Installs the same way under colcon (``colcon build``: executables land in
``lib/canfield_ros`` so that ``ros2 run canfield_ros <name>`` finds them) and under pip
(``pip install .`` / ``pip install -e .``: executables land in the environment's ``bin/``).
"""
from glob import glob

from setuptools import setup

package_name = 'canfield_ros'

# Every executable of the package, one 'name = module:function' per line.
# Add new nodes and tools here; tests (test/test_colcon_build.py) read this list.
CONSOLE_SCRIPTS = [
    'canfield-kin = canfield_ros.cli:main',
    'canfield-demo = canfield_ros.demo:main',
    'can_bridge = canfield_ros.can_bridge:main',
    'controller = canfield_ros.controller:main',
    'drive_sim = canfield_ros.drive_sim:main',
    'fault_monitor = canfield_ros.fault_monitor:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name],
    # The built-in description of the simulated drive (drive_sim --write-eds writes it).
    package_data={package_name: ['data/*.eds']},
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
        'console_scripts': CONSOLE_SCRIPTS,
    },
)
