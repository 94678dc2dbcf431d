"""Declare a node's parameters from one schema: type, description, range, size, read-only.

rclpy itself refuses a set request of the wrong type, of a read-only parameter or outside
a declared integer/float range; this adds the string choices, the range of every array
element and the size of arrays, and returns the reason, without side effects in the
validation callback. A node acts on an accepted set in a post-set callback
(Node.add_post_set_parameters_callback); a parameter it does not act on is read-only.
"""

import array
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default, description with units, bounds, read-only flag.

    low/high bound a number or every element of an array; size is the exact number of
    values of an array (None: any).
    """

    name: str
    default: Any
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    read_only: bool = False
    choices: Sequence[str] = ()
    size: Optional[int] = None


_ARRAYS = (list, tuple, array.array)


Check = Callable[[list[Parameter]], SetParametersResult]


def declare(node: Node, specs: Sequence[ParamSpec],
            validate: Optional[Check] = None) -> dict[str, Any]:
    """Declare every spec on node; install the checks of set requests; return the values.

    validate: the node's own check of a set request (no side effects), called once the
    schema's checks passed, and not for the values at declaration (the node is not built
    yet then: it checks those itself).
    """
    by_name = {s.name: s for s in specs}
    for s in specs:
        desc = ParameterDescriptor(description=s.description, read_only=s.read_only)
        constraints = []
        if s.choices:
            constraints.append('one of: ' + ', '.join(s.choices))
        if s.size is not None:
            constraints.append(f'exactly {s.size} values')
        if isinstance(s.default, _ARRAYS) and s.low is not None and s.high is not None:
            constraints.append(f'each in [{s.low:g}, {s.high:g}]')
        desc.additional_constraints = '; '.join(constraints)
        if s.low is not None and s.high is not None:
            if isinstance(s.default, bool):
                pass
            elif isinstance(s.default, int):
                desc.integer_range = [IntegerRange(from_value=int(s.low), to_value=int(s.high),
                                                   step=1)]
            elif isinstance(s.default, float):
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(s.low), to_value=float(s.high), step=0.0)]
        node.declare_parameter(s.name, s.default, desc)

    def check(params: list[Parameter]) -> SetParametersResult:
        for p in params:
            s = by_name.get(p.name)
            if s is None:
                continue
            if s.choices and p.value not in s.choices:
                return SetParametersResult(
                    successful=False,
                    reason=f'{p.name} must be one of {list(s.choices)}, got {p.value!r}')
            if s.size is not None and isinstance(p.value, _ARRAYS) and len(p.value) != s.size:
                return SetParametersResult(
                    successful=False,
                    reason=f'{p.name} needs exactly {s.size} values, got {len(p.value)}: '
                           f'{list(p.value)}')
            if isinstance(p.value, _ARRAYS) and s.low is not None and s.high is not None:
                bad = [v for v in p.value if not (s.low <= v <= s.high)]
                if bad:
                    return SetParametersResult(
                        successful=False,
                        reason=f'{p.name}: {bad} outside [{s.low}, {s.high}]')
        return SetParametersResult(successful=True)

    def on_set(params: list[Parameter]) -> SetParametersResult:
        result = check(params)
        if result.successful and validate is not None:
            return validate(params)
        return result

    node.add_on_set_parameters_callback(on_set)
    values = {s.name: node.get_parameter(s.name).value for s in specs}
    bad = check([Parameter(n, value=v) for n, v in values.items()])
    if not bad.successful:
        raise ValueError(f'{node.get_name()}: invalid parameter: {bad.reason}')
    return values
