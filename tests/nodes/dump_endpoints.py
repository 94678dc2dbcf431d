"""Build every node of the graph in this process and print its endpoints as JSON.

Each node is constructed as its executable would (default parameters, the chess world
for sim_hardware), not spun; an observer node then reads the graph by node name, which
includes the endpoints made in C through rcl (the 1.1 kHz loop's). Nodes that need a
device (realsense_camera) are left out. Usage: dump_endpoints.py [--ros-args ...].
"""

import importlib
import json
import sys
import time

import rclpy
from rclpy.node import Node

NODES = (
    ('delta_hw.sim_hardware', 'SimHardware'),
    ('delta_hw.hardware_bridge', 'HardwareBridge'),
    ('delta_control.impedance_controller', 'ImpedanceController'),
    ('delta_control.trajectory_generator', 'TrajectoryGenerator'),
    ('delta_control.collision_supervisor', 'CollisionSupervisorNode'),
    ('delta_chess.chess_planner', 'ChessPlanner'),
    ('delta_chess.sim_opponent', 'SimOpponent'),
    ('delta_vision.sim_camera', 'SimCamera'),
    ('delta_vision.board_reader', 'BoardReaderNode'),
    ('delta_bringup.hardware_monitor', 'HardwareMonitor'),
)


def main() -> int:
    rclpy.init(args=sys.argv)
    built = []
    try:
        for module, cls in NODES:
            built.append(getattr(importlib.import_module(module), cls)())
        observer = Node('endpoint_observer')
        built.append(observer)
        time.sleep(0.5)
        out = {}
        for node in built[:-1]:
            name, ns = node.get_name(), node.get_namespace()

            def names(infos):
                return sorted(t for t, _ in infos)
            out[f'{ns.rstrip("/")}/{name}'] = {
                'publish': names(observer.get_publisher_names_and_types_by_node(name, ns)),
                'subscribe': names(observer.get_subscriber_names_and_types_by_node(name, ns)),
                'reply': names(observer.get_service_names_and_types_by_node(name, ns)),
                'request': names(observer.get_client_names_and_types_by_node(name, ns)),
            }
        print(json.dumps(out))
    finally:
        for node in reversed(built):
            if hasattr(node, 'stop'):
                node.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
