"""Install delta_hw (ament_python): setup.cfg declares its metadata, files and executables."""

from setuptools import setup

setup()
