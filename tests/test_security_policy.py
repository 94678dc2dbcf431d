"""The SROS2 policy (src/delta_bringup/security/policy.xml): valid, strict, and complete.

The Jazzy wheels' Fast DDS has no security plugins, so the policy cannot be enforced
here; what is tested: the file parses and keeps the rules of the SROS2 policy schema
(validated against sros2's own schema where sros2 is installed), it is what
delta_bringup.security generates, only the controller's enclave may publish
hardware/command, only the operator's enclave may call the set_mode services, the bag
player may not publish the loop's topics, and every topic, service and action that the
nodes actually create (read from the graph with every node built in one process) is
granted to that node's profile, so a new topic with no policy entry fails here.
"""

import importlib.util
import json
from pathlib import Path
import subprocess
import sys

from harness import declared_executables
import pytest

from delta_bringup import security

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / 'src' / 'delta_bringup' / 'security' / 'policy.xml'
DUMP = Path(__file__).parent / 'nodes' / 'dump_endpoints.py'
SUBSCRIBE = ('<topics subscribe="ALLOW">\n            <topic>/delta/hardware/command</topic>\n'
             '          </topics>')


@pytest.fixture(scope='module')
def grants() -> list[security.Grant]:
    return security.parse_policy(POLICY)


def allowed(grants: list[security.Grant], element: str, permission: str) -> set[tuple[str, str]]:
    """Return the (node, name) pairs with an ALLOW and no DENY for that permission."""
    allow = {(g.node, g.name) for g in grants
             if (g.element, g.permission, g.verdict) == (element, permission, 'ALLOW')}
    deny = {(g.node, g.name) for g in grants
            if (g.element, g.permission, g.verdict) == (element, permission, 'DENY')}
    return allow - deny


def test_policy_file_is_the_generated_one() -> None:
    assert POLICY.read_text() == security.render_policy(), (
        'policy.xml differs from delta_bringup.security: run '
        '`python -m delta_bringup.security > src/delta_bringup/security/policy.xml`')


def test_policy_keeps_the_schema_rules(grants: list[security.Grant], tmp_path: Path) -> None:
    assert len({g.enclave for g in grants}) == len(security.ENCLAVES)
    bad = tmp_path / 'bad.xml'
    for broken, why in (
            (POLICY.read_text().replace('version="0.2.0"', 'version="0.1.0"'), 'version'),
            (POLICY.read_text().replace('publish="ALLOW"', 'publish="YES"', 1), 'ALLOW|DENY'),
            (POLICY.read_text().replace('<topic>/rosout</topic>', '<topic></topic>', 1),
             'non-empty'),
            (POLICY.read_text().replace(SUBSCRIBE, SUBSCRIBE.replace('topics', 'topicz'), 1),
             'unexpected'),
            (POLICY.read_text().replace('</policy>', ''), 'not readable XML')):
        bad.write_text(broken)
        with pytest.raises(security.PolicyError, match=why):
            security.parse_policy(bad)


def test_policy_validates_against_the_sros2_schema() -> None:
    spec = importlib.util.find_spec('sros2')
    if spec is None or spec.origin is None:
        pytest.skip('sros2 is not installed (no ROS 2 wheel of it): the structural check '
                    'above stands in for its policy.xsd')
    lxml = pytest.importorskip('lxml.etree')
    xsd = Path(spec.origin).parent / 'policy' / 'schemas' / 'policy.xsd'
    schema = lxml.XMLSchema(lxml.parse(str(xsd)))
    schema.assertValid(lxml.parse(str(POLICY)))


def test_only_the_controller_publishes_hardware_command(grants: list[security.Grant]) -> None:
    publishers = {g.enclave for g in grants if g.name == security.HARDWARE_COMMAND
                  and g.permission == 'publish' and g.verdict == 'ALLOW'}
    assert publishers == {'/delta/controller'}
    nodes = {node for node, name in allowed(grants, 'topics', 'publish')
             if name == security.HARDWARE_COMMAND}
    assert nodes == {'/delta/impedance_controller'}


def test_only_the_operator_calls_set_mode(grants: list[security.Grant]) -> None:
    callers = {(g.enclave, g.name) for g in grants if g.name.endswith('/set_mode')
               and g.permission == 'request' and g.verdict == 'ALLOW'}
    assert {e for e, _ in callers} == {'/delta/operator'}
    assert {n for _, n in callers} == {security.HARDWARE_MODE, security.CONTROLLER_MODE}
    servers = {(node, name) for node, name in allowed(grants, 'services', 'reply')
               if name.endswith('/set_mode')}
    assert servers == {('/delta/sim_hardware', security.HARDWARE_MODE),
                       ('/delta/hardware_bridge', security.HARDWARE_MODE),
                       ('/delta/impedance_controller', security.CONTROLLER_MODE)}


def test_bag_player_may_not_publish_what_drives_the_robot(
        grants: list[security.Grant]) -> None:
    player = {name for node, name in allowed(grants, 'topics', 'publish')
              if node == '/delta/bag_player'}
    assert player and not player & set(security.LIVE_GUARDED)
    denied = {g.name for g in grants if g.node == '/delta/bag_player' and g.verdict == 'DENY'}
    assert denied == set(security.LIVE_GUARDED)


def _action_of(name: str) -> tuple[str, str]:
    """Return (action, part) of an action's topic or service, or ('', '')."""
    base, sep, part = name.partition('/_action/')
    return (base, part) if sep else ('', '')


@pytest.mark.ros
def test_policy_names_every_endpoint_the_nodes_create(grants: list[security.Grant]) -> None:
    done = subprocess.run([sys.executable, str(DUMP), '--ros-args', '-p', 'world:=chess'],
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    graph = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(graph) >= 9
    rules = {key: allowed(grants, *key) for key in (
        ('topics', 'publish'), ('topics', 'subscribe'), ('services', 'reply'),
        ('services', 'request'), ('actions', 'execute'), ('actions', 'call'))}
    missing = []
    for node, endpoints in graph.items():
        for kind, names in endpoints.items():
            for name in names:
                action, part = _action_of(name)
                if action:  # served by the action server, used by its client
                    server = (kind == 'reply' or (kind == 'publish' and part != ''))
                    key = ('actions', 'execute' if server else 'call')
                    name = action
                else:
                    key = ('topics' if kind in ('publish', 'subscribe') else 'services', kind)
                if (node, name) not in rules[key]:
                    missing.append(f'{node} {key[1]} {name}')
    assert not missing, 'not in policy.xml (add them to delta_bringup.security):\n' + '\n'.join(
        sorted(set(missing)))
    # And no stale name: everything the policy grants exists in the graph.
    seen = {_action_of(n)[0] or n for e in graph.values() for names in e.values() for n in names}
    own = {f'{node}/{s}' for node in (p.fqn for e in security.ENCLAVES for p in e.profiles)
           for s in security.NODE_SERVICES}
    granted = {g.name for g in grants if g.verdict == 'ALLOW'}
    assert granted - seen - own == set()


# Executables that are not in dump_endpoints.NODES, and why (each has a profile by hand).
NOT_DUMPED = {
    'realsense_camera': 'needs a RealSense device; its profile publishes the camera topics',
    'bag_recorder': 'subscribes to whatever it is told; its profile lists every graph topic',
    'bag_player': 'publishes what a bag holds; its profile allows all but the loop topics',
    'servo_board_emulator': 'not a ROS node (UDP only)',
}


def test_every_node_executable_is_checked_against_the_policy() -> None:
    spec = importlib.util.spec_from_file_location('dump_endpoints', DUMP)
    assert spec and spec.loader
    text = DUMP.read_text()
    dumped = {module.rsplit('.', 1)[1] for module in
              __import__('re').findall(r"\('(delta_\w+\.\w+)', '\w+'\)", text)}
    executables = set()
    for setup_cfg in (ROOT / 'src').glob('delta_*/setup.cfg'):
        package = setup_cfg.parent.name
        if package != 'delta_runtime':  # the shared plumbing installs no executable
            executables.update(declared_executables(package))
    assert len(executables) >= 14, executables
    forgotten = executables - dumped - set(NOT_DUMPED)
    assert not forgotten, f'add these to tests/nodes/dump_endpoints.py NODES: {forgotten}'
    assert not set(NOT_DUMPED) - executables
