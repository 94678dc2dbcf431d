"""Install delta_control (ament_python): modules, package.xml, ament index marker, executables."""

from setuptools import find_packages, setup

package_name = 'delta_control'

# Executables go to lib/delta_control/ (setup.cfg), where 'ros2 run' and 'delta run' find them.
console_scripts: list[str] = [
    'trajectory_generator = delta_control.trajectory_generator:main',
    'impedance_controller = delta_control.impedance_controller:main',
    'collision_supervisor = delta_control.collision_supervisor:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Soft-touch delta maintainers',
    maintainer_email='maintainers@soft-touch-delta.org',
    description=(
        'Closed-chain kinematics, dynamics and the task-space feedback-linearizing '
        'impedance law of the delta robot (ROS-free core), with the impedance_controller '
        'and trajectory_generator nodes.'
    ),
    license='Apache-2.0',
    entry_points={'console_scripts': console_scripts},
)
