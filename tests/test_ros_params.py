"""delta_runtime.ros_params on a node of the test process: sizes, ranges, the node's check.

Set requests arrive from the parameter service with arrays as array.array (not list):
the range of each element and the size must be checked for those too.
"""

import array
import itertools

import pytest

pytestmark = pytest.mark.ros

_names = itertools.count()


@pytest.fixture
def node(rclpy_context: None):
    import rclpy.node

    node = rclpy.node.Node(f'test_ros_params_{next(_names)}')
    yield node
    node.destroy_node()


def _specs():
    from delta_runtime.ros_params import ParamSpec

    return [ParamSpec('position', [0.0, 0.0, 0.45], 'a point, m', -1.0, 1.0, size=3),
            ParamSpec('weights', [1.0, 2.0], 'any number of weights', 0.0, 10.0),
            ParamSpec('rate', 100.0, 'a rate, Hz', 1.0, 1000.0)]


def _set(node, name, value):
    from rclpy.parameter import Parameter

    return node.set_parameters([Parameter(name, value=value)])[0]


def test_an_array_of_the_wrong_size_is_refused_with_the_reason(node) -> None:
    from delta_runtime.ros_params import declare

    declare(node, _specs())
    for value in ([1.0], array.array('d', [0.1, 0.2, 0.3, 0.4])):
        result = _set(node, 'position', value)
        assert not result.successful
        assert result.reason == (f'position needs exactly 3 values, got {len(value)}: '
                                 f'{list(value)}'), result.reason
    assert list(node.get_parameter('position').value) == [0.0, 0.0, 0.45]
    assert _set(node, 'weights', [1.0, 2.0, 3.0, 4.0]).successful      # no size: any
    assert _set(node, 'position', array.array('d', [0.1, 0.2, 0.3])).successful


def test_each_element_is_range_checked_also_as_the_service_delivers_it(node) -> None:
    from delta_runtime.ros_params import declare

    declare(node, _specs())
    result = _set(node, 'position', array.array('d', [0.0, 2.5, 0.4]))
    assert not result.successful and result.reason == 'position: [2.5] outside [-1.0, 1.0]'
    result = _set(node, 'weights', array.array('d', [float('nan')]))
    assert not result.successful and 'outside [0.0, 10.0]' in result.reason


def test_the_descriptor_says_the_size_and_the_element_range(node) -> None:
    from delta_runtime.ros_params import declare

    declare(node, _specs())
    desc = node.describe_parameter('position')
    assert desc.additional_constraints == 'exactly 3 values; each in [-1, 1]'


def test_the_nodes_own_check_runs_after_the_schema_and_can_refuse(node) -> None:
    from rcl_interfaces.msg import SetParametersResult

    from delta_runtime.ros_params import declare

    seen = []

    def validate(params):
        seen.append([p.name for p in params])
        if params[0].value > 500.0:
            return SetParametersResult(successful=False, reason='rate above what I allow')
        return SetParametersResult(successful=True)

    declare(node, _specs(), validate)
    assert seen == []                           # not at declaration
    assert not _set(node, 'rate', 2000.0).successful   # the schema's range: never asked
    assert seen == []
    result = _set(node, 'rate', 600.0)
    assert not result.successful and result.reason == 'rate above what I allow'
    assert _set(node, 'rate', 200.0).successful
    assert seen == [['rate'], ['rate']]


def test_a_wrong_size_at_declaration_is_an_error_naming_it(rclpy_context: None) -> None:
    import rclpy.node
    from rclpy.parameter import Parameter

    from delta_runtime.ros_params import declare

    overrides = [Parameter('position', value=[0.0, 0.45])]
    bad = rclpy.node.Node(f'test_ros_params_{next(_names)}', parameter_overrides=overrides)
    try:
        with pytest.raises(ValueError, match='position needs exactly 3 values, got 2'):
            declare(bad, _specs())
    finally:
        bad.destroy_node()


def test_every_array_parameter_of_every_node_has_a_size() -> None:
    from delta_bringup import bag_recorder
    from delta_control import impedance_controller, trajectory_generator
    from delta_hw import hardware_bridge, sim_hardware

    arrays = {f'{m.__name__}.{s.name}': s.size
              for m in (bag_recorder, impedance_controller, trajectory_generator,
                        hardware_bridge, sim_hardware)
              for s in m.PARAMS if isinstance(s.default, (list, tuple))}
    assert arrays and all(arrays.values()), arrays
