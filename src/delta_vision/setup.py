"""Install delta_vision (ament_python): setup.cfg declares its metadata, files and executables."""

from setuptools import setup

setup()
