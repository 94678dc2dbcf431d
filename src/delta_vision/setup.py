"""Install delta_vision (ament_python): modules, package.xml, ament index marker, executables."""

from setuptools import find_packages, setup

package_name = 'delta_vision'

# Executables go to lib/delta_vision/ (setup.cfg), where 'ros2 run' and 'delta run' find them.
console_scripts: list[str] = [
    'board_reader = delta_vision.board_reader:main',
    'sim_camera = delta_vision.sim_camera:main',
    'realsense_camera = delta_vision.realsense_camera:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    # The benchmark's games (Stockfish self-play, see delta_vision/selfplay.py).
    package_data={package_name: ['data/*.pgn']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Soft-touch delta maintainers',
    maintainer_email='maintainers@soft-touch-delta.org',
    description=(
        'Board reading for the delta robot: RealSense and simulated cameras, OpenCV board '
        'reader.'
    ),
    license='Apache-2.0',
    entry_points={'console_scripts': console_scripts},
)
