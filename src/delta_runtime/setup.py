"""Install delta_runtime (ament_python): the ROS plumbing every node of the project shares.

setup.cfg declares its metadata, modules and data files. This file adds what setup.cfg cannot
declare: the C extension csrc/delta_rt.c, the loop's DDS path in C (see delta_runtime/rt.py),
built as a plain shared library loaded with ctypes, against the rcl headers and libraries of
the ROS 2 prefix this build runs in (the venv of ros2_ws/setup.sh, or /opt/ros/jazzy).
"""

import os
import sys

from setuptools import Extension, setup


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


setup(ext_modules=[_rt_extension()])
