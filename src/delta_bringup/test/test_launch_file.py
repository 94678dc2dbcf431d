"""launch/sim.launch.py starts what `delta launch` starts, read without the launch package.

This machine has no launch/launch_ros; stand-ins record what the launch file builds, which
must be the graph of delta_bringup.graph.sim_graph: the same executables in the same
order, namespace /delta, config/sim.yaml, mode and world as launch arguments with the
same defaults.
"""

import importlib.util
import inspect
from pathlib import Path
import sys
import types
from typing import Any

import pytest

PACKAGE = Path(__file__).resolve().parents[1]
LAUNCH_FILE = PACKAGE / 'launch' / 'sim.launch.py'
README = PACKAGE.parents[1] / 'README.md'
SHARE = '/opt/share/delta_bringup'


class _Recorded:
    """A launch action or substitution: what it was built with."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args
        self.kwargs = kwargs


class LaunchConfiguration(_Recorded):
    """Stand-in of launch.substitutions.LaunchConfiguration."""


class DeclareLaunchArgument(_Recorded):
    """Stand-in of launch.actions.DeclareLaunchArgument."""


class Node(_Recorded):
    """Stand-in of launch_ros.actions.Node."""


@pytest.fixture
def description(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Return the actions of generate_launch_description(), built with the stand-ins."""
    modules = {
        'launch': types.SimpleNamespace(LaunchDescription=lambda actions: list(actions)),
        'launch.actions': types.SimpleNamespace(DeclareLaunchArgument=DeclareLaunchArgument),
        'launch.substitutions': types.SimpleNamespace(LaunchConfiguration=LaunchConfiguration),
        'launch_ros': types.SimpleNamespace(),
        'launch_ros.actions': types.SimpleNamespace(Node=Node),
        'ament_index_python': types.SimpleNamespace(),
        'ament_index_python.packages': types.SimpleNamespace(
            get_package_share_directory=lambda name: SHARE),
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('sim_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


def test_the_launch_file_starts_the_graph_of_delta_launch(description, monkeypatch) -> None:
    from delta_bringup import graph
    from delta_runtime import topics

    config = f'{SHARE}/config/sim.yaml'
    monkeypatch.setattr(graph, 'sim_params_file', lambda: config)
    defaults = {name: p.default
                for name, p in inspect.signature(graph.sim_graph).parameters.items()
                if name in ('mode', 'world')}
    arguments = {a.args[0]: a.kwargs['default_value'] for a in description
                 if isinstance(a, DeclareLaunchArgument)}
    assert arguments == defaults
    nodes = [a for a in description if isinstance(a, Node)]
    specs = graph.sim_graph()
    assert [(n.kwargs['package'], n.kwargs['executable']) for n in nodes] == [
        (s.package, s.executable) for s in specs]
    for node, spec in zip(nodes, specs):
        assert node.kwargs['namespace'] == topics.NAMESPACE
        params = node.kwargs['parameters']
        assert spec.ros_args == ('--params-file', params[0]) and params[0] == config
        overrides = params[1] if len(params) > 1 else {}
        # delta launch passes mode and world as -p; the launch file as its arguments.
        assert {k: v.args[0] for k, v in overrides.items()} == {
            k: k for k in spec.params}, spec.executable


def test_the_command_lines_in_the_docs_name_declared_arguments(description) -> None:
    declared = {a.args[0] for a in description if isinstance(a, DeclareLaunchArgument)}
    readme = README.read_text()
    assert 'ros2 launch delta_bringup sim.launch.py' in readme
    docstring = LAUNCH_FILE.read_text().split('"""')[1]
    used = {word.split(':=')[0] for word in docstring.split() if ':=' in word}
    assert used and used <= declared, used - declared
