"""The graph's SROS2 access-control policy: who may publish, subscribe, serve and call what.

`ENCLAVES` is the policy as data: one enclave per trust domain (the hardware, the
controller, the motion planner, the chess side, the cameras, the operator, the recorders,
the bag player), each with a profile per node it may run. `render_policy` writes it in the
SROS2 policy format (version 0.2.0: policy > enclaves > enclave[path] > profiles >
profile[ns, node] > topics/services/actions with ALLOW or DENY), which
``ros2 security generate_artifacts -p policy.xml`` turns into DDS permissions.
src/delta_bringup/security/policy.xml is its output (`python -m delta_bringup.security`
writes it again); `parse_policy` reads such a file back, checking its structure against
the rules of the SROS2 policy schema (the schema itself ships with sros2, absent here).

The rules that matter: only the controller's enclave publishes hardware/command, only the
operator's enclave calls the set_mode services, and the bag player may not publish the
loop's topics, the trajectory or the gains (DENY). ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import sys
from typing import Iterable
import xml.etree.ElementTree as ET

POLICY_VERSION = '0.2.0'
"""The SROS2 policy schema version this writes (ROS 2 Humble to Jazzy)."""

NODE_SERVICES = ('describe_parameters', 'get_parameter_types', 'get_parameters',
                 'get_type_description', 'list_parameters', 'set_parameters',
                 'set_parameters_atomically')
"""The services every rclpy node of Jazzy serves under its own name."""
NODE_TOPICS = ('/parameter_events', '/rosout')
"""The topics every rclpy node publishes."""

D = '/delta'
HARDWARE_STATE, HARDWARE_COMMAND = f'{D}/hardware/state', f'{D}/hardware/command'
HARDWARE_MODE, CONTROLLER_MODE = f'{D}/hardware/set_mode', f'{D}/controller/set_mode'
CONTROLLER_STATE, JOINT_STATES = f'{D}/controller/state', f'{D}/joint_states'
GAINS, GAIN_SCHEDULE, GAINS_STATUS = f'{D}/gains', f'{D}/gain_schedule', f'{D}/gains/status'
TRAJECTORY, GRIPPER = f'{D}/trajectory', f'{D}/gripper/command'
EXECUTE_PATH, PATH_STATUS, HOME = f'{D}/execute_path', f'{D}/execute_path/status', f'{D}/home'
WORLD_STATE, WORLD_SET_OBJECT = f'{D}/world/state', f'{D}/world/set_object'
WORLD_SET_FINGER = f'{D}/world/set_human_finger'
COLLISION_STATUS = f'{D}/collision/status'
DIAGNOSTICS = '/diagnostics'
CAMERA = (f'{D}/camera/color/image_raw', f'{D}/camera/color/camera_info',
          f'{D}/camera/aligned_depth_to_color/image_raw',
          f'{D}/camera/aligned_depth_to_color/camera_info',
          f'{D}/camera/color/image_raw/compressed')
BOARD_DEBUG = f'{D}/board_reader/debug_image'
CHESS_TOPICS = ('/chess/board', '/chess/move', '/chess/status', '/chess/observed')
CHESS_SERVICES = ('/chess/new_game', '/chess/move', '/chess/press', '/chess/resign',
                  '/chess/resume')
CHESS_HAND = '/chess/hand'

LIVE_GUARDED = (HARDWARE_COMMAND, HARDWARE_STATE, TRAJECTORY, GAINS)
"""Topics a bag replay must never publish onto a live robot."""

GRAPH_TOPICS = (HARDWARE_STATE, HARDWARE_COMMAND, CONTROLLER_STATE, JOINT_STATES, GAINS,
                GAIN_SCHEDULE, GAINS_STATUS, TRAJECTORY, GRIPPER, PATH_STATUS, WORLD_STATE,
                DIAGNOSTICS, COLLISION_STATUS, *CAMERA, BOARD_DEBUG, *CHESS_TOPICS)
"""Every topic of the graph (what a recorder may subscribe to)."""


class PolicyError(ValueError):
    """A policy file that is not a valid SROS2 policy; the message says where and why."""


@dataclass(frozen=True)
class Profile:
    """What one node (namespace, name) may do; names are absolute, actions by their name."""

    ns: str
    node: str
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    reply: tuple[str, ...] = ()
    request: tuple[str, ...] = ()
    execute: tuple[str, ...] = ()
    call: tuple[str, ...] = ()
    deny_publish: tuple[str, ...] = ()

    @property
    def fqn(self) -> str:
        """Return the node's fully qualified name."""
        return f'{self.ns.rstrip("/")}/{self.node}'

    def rules(self) -> list[tuple[str, str, str, tuple[str, ...]]]:
        """Return (element, permission, ALLOW|DENY, names) with the node's own endpoints."""
        own = tuple(f'{self.fqn}/{s}' for s in NODE_SERVICES)
        out = [('topics', 'publish', 'ALLOW', tuple(sorted(set(self.publish) | set(NODE_TOPICS)))),
               ('topics', 'subscribe', 'ALLOW', tuple(sorted(self.subscribe))),
               ('services', 'reply', 'ALLOW', tuple(sorted(set(self.reply) | set(own)))),
               ('services', 'request', 'ALLOW', tuple(sorted(self.request))),
               ('actions', 'execute', 'ALLOW', tuple(sorted(self.execute))),
               ('actions', 'call', 'ALLOW', tuple(sorted(self.call))),
               ('topics', 'publish', 'DENY', tuple(sorted(self.deny_publish)))]
        return [r for r in out if r[3]]


@dataclass(frozen=True)
class Enclave:
    """One enclave (one set of keys): the profiles of the nodes it may run."""

    path: str
    text: str
    profiles: tuple[Profile, ...]


def _hardware(node: str, *extra_pub: str, world: bool = False) -> Profile:
    return Profile(D, node, publish=(HARDWARE_STATE, *extra_pub) + ((WORLD_STATE,) if world
                                                                    else ()),
                   subscribe=(HARDWARE_COMMAND,),
                   reply=(HARDWARE_MODE,) + ((WORLD_SET_OBJECT, WORLD_SET_FINGER) if world
                                              else ()))


def _operator(ns: str, node: str) -> Profile:
    return Profile(ns, node, publish=(GAINS, GAIN_SCHEDULE),
                   subscribe=(GAINS_STATUS, CONTROLLER_STATE, PATH_STATUS, WORLD_STATE,
                              COLLISION_STATUS, '/chess/status', '/chess/move',
                              '/chess/observed'),
                   request=(HARDWARE_MODE, CONTROLLER_MODE, HOME, WORLD_SET_FINGER,
                            *CHESS_SERVICES),
                   call=(EXECUTE_PATH,))


ENCLAVES: tuple[Enclave, ...] = (
    Enclave('/delta/hardware', 'the hardware: the simulator or the bridge to the servo board',
            (_hardware('sim_hardware', world=True), _hardware('hardware_bridge', DIAGNOSTICS))),
    Enclave('/delta/controller', 'the impedance controller: the only publisher of '
            'hardware/command', (
                Profile(D, 'impedance_controller',
                        publish=(HARDWARE_COMMAND, CONTROLLER_STATE, JOINT_STATES, GAINS_STATUS),
                        subscribe=(HARDWARE_STATE, GAINS, GAIN_SCHEDULE, TRAJECTORY, GRIPPER),
                        reply=(CONTROLLER_MODE,)),)),
    Enclave('/delta/planner', 'the trajectory generator (execute_path, home)', (
        Profile(D, 'trajectory_generator', publish=(TRAJECTORY, GRIPPER, PATH_STATUS),
                subscribe=(CONTROLLER_STATE,), reply=(HOME,), execute=(EXECUTE_PATH,)),)),
    Enclave('/delta/supervisor', 'the collision supervisor: on a collision it sends soft gains, '
            'a retreat and an opening (never hardware/command)', (
                Profile(D, 'collision_supervisor',
                        publish=(GAINS, TRAJECTORY, GRIPPER, COLLISION_STATUS),
                        subscribe=(HARDWARE_STATE,)),)),
    Enclave('/chess/planner', "the robot's side of the game", (
        Profile('/chess', 'chess_planner', publish=('/chess/board', '/chess/move',
                                                    '/chess/status'),
                subscribe=('/chess/observed', CONTROLLER_STATE, PATH_STATUS, WORLD_STATE,
                           COLLISION_STATUS),
                reply=CHESS_SERVICES, call=(EXECUTE_PATH,)),)),
    Enclave('/chess/opponent', 'the simulated opponent (it moves pieces in the simulation)', (
        Profile('/chess', 'sim_opponent',
                subscribe=('/chess/status', '/chess/observed', WORLD_STATE),
                reply=(CHESS_HAND,), request=('/chess/press', WORLD_SET_OBJECT)),)),
    Enclave('/delta/vision', 'the cameras and the board reader', (
        Profile(D, 'sim_camera', publish=CAMERA, subscribe=(WORLD_STATE, JOINT_STATES)),
        Profile(D, 'realsense_camera', publish=CAMERA),
        Profile(D, 'board_reader', publish=('/chess/observed', BOARD_DEBUG),
                subscribe=('/chess/board', *CAMERA[:3])))),
    Enclave('/delta/operator', 'the operator: the delta command and the demos; the only '
            'caller of the set_mode services', tuple(
                _operator(ns, node) for ns, node in ((D, 'delta_cli'), ('/', 'delta_chess_cli'),
                                 (D, 'delta_demo'), (D, 'delta_chess_demo'),
                                 ('/', 'bag_bench_arm')))),
    Enclave('/delta/recorder', 'the bag recorder and the hardware monitor (listen only)', (
        Profile(D, 'bag_recorder', subscribe=GRAPH_TOPICS),
        Profile(D, 'hardware_monitor', subscribe=(HARDWARE_STATE,)))),
    Enclave('/delta/player', 'bag replay: never the loop, the trajectory or the gains', (
        Profile(D, 'bag_player',
                publish=tuple(t for t in GRAPH_TOPICS if t not in LIVE_GUARDED),
                deny_publish=LIVE_GUARDED),)),
)


def render_policy(enclaves: Iterable[Enclave] = ENCLAVES) -> str:
    """Return the SROS2 policy XML of `enclaves`."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<!-- Generated by `python -m delta_bringup.security` from',
             '     delta_bringup/security.py (ENCLAVES): edit that, then regenerate. -->',
             f'<policy version="{POLICY_VERSION}">', '  <enclaves>']
    for enclave in enclaves:
        lines += [f'    <!-- {enclave.text} -->', f'    <enclave path="{enclave.path}">',
                  '      <profiles>']
        for p in enclave.profiles:
            lines.append(f'        <profile ns="{p.ns}" node="{p.node}">')
            for element, permission, verdict, names in p.rules():
                child = element[:-1]
                lines.append(f'          <{element} {permission}="{verdict}">')
                lines += [f'            <{child}>{n}</{child}>' for n in names]
                lines.append(f'          </{element}>')
            lines.append('        </profile>')
        lines += ['      </profiles>', '    </enclave>']
    lines += ['  </enclaves>', '</policy>', '']
    return '\n'.join(lines)


_PERMISSIONS = {'topics': ('topic', ('publish', 'subscribe')),
                'services': ('service', ('reply', 'request')),
                'actions': ('action', ('execute', 'call'))}


@dataclass(frozen=True)
class Grant:
    """One (enclave, node, element, permission, verdict, name) of a parsed policy."""

    enclave: str
    node: str
    element: str
    permission: str
    verdict: str
    name: str


def parse_policy(path: 'Path | str') -> list[Grant]:
    """Read an SROS2 policy file; raise PolicyError where it breaks the schema's rules.

    The checks are those of sros2's policy.xsd, version 0.2.0: a `policy` root with that
    version, one `enclaves` holding at least one `enclave` with a `path`, each with
    `profiles` holding at least one `profile` with `ns` and `node`, whose children are
    only `topics`, `services` and `actions`, each with only their own children (`topic`,
    `service`, `action`, non-empty), at least one of them, and only their own permission
    attributes with the values ALLOW or DENY.
    """
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise PolicyError(f'{path}: not readable XML: {exc}') from exc

    def fail(where: str, why: str) -> PolicyError:
        return PolicyError(f'{path}: {where}: {why}')

    if root.tag != 'policy':
        raise fail('root', f'expected <policy>, found <{root.tag}>')
    if root.get('version') != POLICY_VERSION:
        raise fail('<policy>', f'version must be {POLICY_VERSION}, got {root.get("version")}')
    if [c.tag for c in root] != ['enclaves']:
        raise fail('<policy>', f'must hold exactly one <enclaves>, holds {[c.tag for c in root]}')
    grants: list[Grant] = []
    enclaves = list(root[0])
    if not enclaves:
        raise fail('<enclaves>', 'holds no <enclave>')
    for enclave in enclaves:
        if enclave.tag != 'enclave' or not enclave.get('path', '').startswith('/'):
            raise fail(f'<{enclave.tag}>', 'expected <enclave path="/...">')
        epath = enclave.get('path', '')
        if not len(enclave) or any(c.tag != 'profiles' for c in enclave):
            raise fail(f'enclave {epath}', 'must hold <profiles> only')
        for profiles in enclave:
            if not len(profiles):
                raise fail(f'enclave {epath}', '<profiles> holds no <profile>')
            for profile in profiles:
                if profile.tag != 'profile' or not profile.get('ns') or not profile.get('node'):
                    raise fail(f'enclave {epath}', f'<{profile.tag}> needs ns and node')
                node = f'{profile.get("ns", "").rstrip("/")}/{profile.get("node")}'
                for rule in profile:
                    if rule.tag not in _PERMISSIONS:
                        raise fail(f'profile {node}', f'unexpected <{rule.tag}>')
                    child, allowed = _PERMISSIONS[rule.tag]
                    attrs = dict(rule.attrib)
                    if not attrs or any(k not in allowed or v not in ('ALLOW', 'DENY')
                                        for k, v in attrs.items()):
                        raise fail(f'profile {node} <{rule.tag}>',
                                   f'permissions must be {allowed} = ALLOW|DENY, got {attrs}')
                    if not len(rule):
                        raise fail(f'profile {node} <{rule.tag}>', f'holds no <{child}>')
                    for item in rule:
                        name = (item.text or '').strip()
                        if item.tag != child or not name:
                            raise fail(f'profile {node} <{rule.tag}>',
                                       f'expected non-empty <{child}>, got <{item.tag}>')
                        grants += [Grant(epath, node, rule.tag, k, v, name)
                                   for k, v in attrs.items()]
    return grants


def main() -> int:
    """Write the policy to stdout."""
    sys.stdout.write(render_policy())
    return 0


if __name__ == '__main__':
    sys.exit(main())
