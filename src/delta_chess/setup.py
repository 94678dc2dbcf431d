"""Install delta_chess (ament_python): modules, package.xml, ament index marker, executables."""

from setuptools import find_packages, setup

package_name = 'delta_chess'

# Executables go to lib/delta_chess/ (setup.cfg), where 'ros2 run' and 'delta run' find them.
console_scripts: list[str] = [
    'chess_planner = delta_chess.chess_planner:main',
    'sim_opponent = delta_chess.sim_opponent:main',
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
    zip_safe=True,
    maintainer='Soft-touch delta maintainers',
    maintainer_email='maintainers@soft-touch-delta.org',
    description=(
        'Chess side of the delta robot: game state with python-chess, Stockfish through '
        'chess.engine, moves to pick-and-place plans.'
    ),
    license='Apache-2.0',
    entry_points={'console_scripts': console_scripts},
)
