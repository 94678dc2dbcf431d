"""Install delta_control (ament_python): modules, package.xml, ament index marker, executables.

It also builds csrc/delta_rt.c, the loop's DDS path in C (see delta_control/rt.py), as a
plain shared library loaded with ctypes, against the rcl headers and libraries of the ROS 2
prefix this build runs in (the venv of ros2_ws/setup.sh, or /opt/ros/jazzy).
"""

import os
import sys

from setuptools import Extension, find_packages, setup

package_name = 'delta_control'

# Executables go to lib/delta_control/ (setup.cfg), where 'ros2 run' and 'delta run' find them.
console_scripts: list[str] = [
    'trajectory_generator = delta_control.trajectory_generator:main',
    'impedance_controller = delta_control.impedance_controller:main',
    'collision_supervisor = delta_control.collision_supervisor:main',
]


def _ros_prefix() -> str:
    """Return the ROS 2 prefix holding include/rcl: AMENT_PREFIX_PATH entries, then sys.prefix."""
    candidates = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) + [sys.prefix]
    for prefix in candidates:
        if prefix and os.path.isdir(os.path.join(prefix, 'include', 'rcl', 'rcl')):
            return prefix
    raise SystemExit('delta_control: no ROS 2 prefix with include/rcl/rcl found in '
                     'AMENT_PREFIX_PATH or ' + sys.prefix)


_HEADERS = ('rcl', 'rcutils', 'rmw', 'rosidl_runtime_c', 'rosidl_typesupport_interface',
            'rosidl_dynamic_typesupport', 'type_description_interfaces', 'service_msgs',
            'builtin_interfaces', 'rcl_yaml_param_parser')


def _rt_extension() -> Extension:
    prefix = _ros_prefix()
    lib = os.path.join(prefix, 'lib')
    return Extension(
        'delta_control._delta_rt', sources=['csrc/delta_rt.c'],
        include_dirs=[os.path.join(prefix, 'include', h) for h in _HEADERS],
        library_dirs=[lib], runtime_library_dirs=[lib], libraries=['rcl', 'rmw', 'rcutils'],
        extra_compile_args=['-O2', '-Wall', '-Wextra', '-std=c11'])


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    ext_modules=[_rt_extension()],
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
