"""Install delta_runtime (ament_python): the ROS plumbing every node of the project shares.

It also builds csrc/delta_rt.c, the loop's DDS path in C (see delta_runtime/rt.py), as a
plain shared library loaded with ctypes, against the rcl headers and libraries of the ROS 2
prefix this build runs in (the venv of ros2_ws/setup.sh, or /opt/ros/jazzy).
"""

import os
import sys

from setuptools import Extension, find_packages, setup

package_name = 'delta_runtime'


def _ros_prefix() -> str:
    """Return the ROS 2 prefix holding include/rcl: AMENT_PREFIX_PATH entries, then sys.prefix."""
    candidates = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) + [sys.prefix]
    for prefix in candidates:
        if prefix and os.path.isdir(os.path.join(prefix, 'include', 'rcl', 'rcl')):
            return prefix
    raise SystemExit('delta_runtime: no ROS 2 prefix with include/rcl/rcl found in '
                     'AMENT_PREFIX_PATH or ' + sys.prefix)


_HEADERS = ('rcl', 'rcutils', 'rmw', 'rosidl_runtime_c', 'rosidl_typesupport_interface',
            'rosidl_dynamic_typesupport', 'type_description_interfaces', 'service_msgs',
            'builtin_interfaces', 'rcl_yaml_param_parser')


def _rt_extension() -> Extension:
    prefix = _ros_prefix()
    lib = os.path.join(prefix, 'lib')
    return Extension(
        'delta_runtime._delta_rt', sources=['csrc/delta_rt.c'],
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
        'The ROS plumbing shared by the delta robot nodes: QoS profiles and topic names, '
        'parameter declarations, the one main() of a node, shutdown on signals, the hot-path '
        "listener, and the loop's DDS path in C with the CDR layouts of its messages."
    ),
    license='Apache-2.0',
)
