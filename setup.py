"""ament_python package for robot_control; installs with pip or colcon."""
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = 'robot_control'
here = Path(__file__).parent


def pinned_requirements() -> list[str]:
    """Versions live in requirements.txt only; pytest, the linters, websockets (the tests' Foxglove
    client) and uv are for tests and setup."""
    lines = (here / 'requirements.txt').read_text().splitlines()
    reqs = [ln.strip() for ln in lines if ln.strip() and not ln.startswith('#')]
    test_only = ('pytest', 'ruff', 'mypy', 'types-', 'hypothesis', 'websockets', 'uv==')
    return [r for r in reqs if not r.startswith(test_only)]


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
    ],
    package_data={'robot_control': ['py.typed', 'params/*.yaml', 'bag/share/tf2_msgs/msg/*.msg']},
    install_requires=pinned_requirements(),
    zip_safe=True,
    maintainer='robot_control developers',
    maintainer_email='robot-control@example.com',
    description='Model-based (computed torque) control of multi-link manipulators over ROS 2.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'robot-control = robot_control.cli.main:main',
            'trajectory_publisher = robot_control.nodes.trajectory_publisher:main',
            'computed_torque_controller = robot_control.nodes.computed_torque_controller:main',
            'bag_recorder = robot_control.nodes.bag_recorder:main',
            'bag_replay = robot_control.nodes.bag_replay:main',
            'sim_plant = sim_bridge.sim_plant:main',
        ],
    },
)
