"""ROS parameters as ROS users expect them: descriptors, ranges, validation at start-up and on set.

Every node states its parameters as ``name -> Spec`` and calls :func:`declare_parameters`:

* each is declared with a descriptor: its description, its range (``FloatingPointRange`` /
  ``IntegerRange``, so ``ros2 param describe`` shows it), ``read_only`` where the node reads
  it only at start-up (a change could not take effect, so it is refused rather than ignored),
  and the other constraints in words (``additional_constraints``);
* an integer is accepted where a double is expected (``payload_mass:=1``), at start-up and at
  run time, as a user typing a number would expect;
* every value, at start-up and on every set, is checked: finite, within its range and its
  choices, and by the spec's own ``check``. A bad value at start-up is a ``ValueError`` naming
  the parameter (:func:`kp_promp.ros.common.run_node` reports it and exits with code 2); at run
  time it is refused with the reason (``SetParametersResult.successful = False``), never a crash;
* a node may add its own run-time rule (``on_set``): return a reason to refuse a change (e.g.
  "not while running"), or None to accept it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

__all__ = ["Spec", "declare_parameters", "problem"]

#: A check of one value: None when good, else the reason in words.
Check = Callable[[Any], "str | None"]


@dataclass(frozen=True)
class Spec:
    """One parameter: its default (which fixes its type), description and constraints.

    ``low``/``high`` bound a number (inclusive; ``low_open`` makes the lower bound exclusive,
    for "positive"); ``choices`` lists the allowed strings; ``check`` is any further rule;
    ``constraints`` says the rule in words for the descriptor; ``read_only``: read once at
    start-up; ``empty_kind``: the ROS type of an empty list default (it has no element type).
    """

    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    choices: Sequence[str] = ()
    check: Check | None = None
    constraints: str = ""
    read_only: bool = False
    empty_kind: Parameter.Type = Parameter.Type.STRING_ARRAY

    @property
    def is_double(self) -> bool:
        return isinstance(self.default, float)

    @property
    def kind(self) -> Parameter.Type:
        """The ROS type; an empty list default is ``empty_kind`` (by default a string array: a list of names)."""
        if isinstance(self.default, list) and not self.default:
            return self.empty_kind
        return Parameter.Type.from_parameter_value(self.default)

    def descriptor(self) -> ParameterDescriptor:
        descriptor = ParameterDescriptor(description=self.description, read_only=self.read_only,
                                         additional_constraints=self._constraints_text())
        if isinstance(self.default, bool) or (self.low is None and self.high is None):
            return descriptor
        if self.is_double:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if self.low is None else float(self.low),
                to_value=math.inf if self.high is None else float(self.high), step=0.0)]
        elif isinstance(self.default, int):
            descriptor.integer_range = [IntegerRange(
                from_value=-2**63 if self.low is None else int(self.low) + int(self.low_open),
                to_value=2**63 - 1 if self.high is None else int(self.high), step=1)]
        return descriptor

    def _constraints_text(self) -> str:
        words = []
        if self.low is not None or self.high is not None:
            low = "" if self.low is None else f"{self.low} {'<' if self.low_open else '<='} "
            high = "" if self.high is None else f" <= {self.high}"
            words.append(f"{low}value{high}")
        if self.choices:
            words.append("one of " + ", ".join(self.choices))
        if self.constraints:
            words.append(self.constraints)
        return "; ".join(words)


def problem(spec: Spec, value: Any) -> str | None:
    """What is wrong with ``value`` for ``spec`` (None: nothing)."""
    if isinstance(value, float) and not math.isfinite(value):
        return f"must be a finite number, got {value!r}"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if spec.low is not None and (value <= spec.low if spec.low_open else value < spec.low):
            return f"must be {'>' if spec.low_open else '>='} {spec.low}, got {value!r}"
        if spec.high is not None and value > spec.high:
            return f"must be <= {spec.high}, got {value!r}"
    if spec.choices and value not in spec.choices:
        return f"must be one of {', '.join(spec.choices)}, got {value!r}"
    return spec.check(value) if spec.check is not None else None


def declare_parameters(node: Node, specs: Mapping[str, Spec],
                       on_set: Callable[[dict[str, Any]], str | None] | None = None) -> None:
    """Declare and check ``specs`` on ``node``; refuse bad values set later (see the module docstring).

    Raises ``ValueError`` naming the parameter when a start-up value is of the wrong type or breaks
    its constraints.
    """
    for name, spec in specs.items():
        value = _start_up_value(node, name, spec)
        reason = problem(spec, value)
        if reason is not None:
            raise ValueError(f"parameter {name}: {reason}")
        if isinstance(value, list) and not value:
            # an empty list has no element type of its own, and declare_parameter would guess one;
            # rclpy's own declaration step takes a parameter of the spec's type (read-only ones too)
            kind = spec.kind
            descriptor = spec.descriptor()
            descriptor.type = kind.value
            node._declare_parameter_common([Parameter(name, kind, [])], {name: descriptor})  # noqa: SLF001
        else:
            node.declare_parameter(name, value, spec.descriptor(), ignore_override=True)

    def coerce(parameters: list[Parameter]) -> list[Parameter]:
        return [_as_doubles(p, specs[p.name]) if p.name in specs else p for p in parameters]

    def validate(parameters: list[Parameter]) -> SetParametersResult:
        changes = {}
        for parameter in parameters:
            spec = specs.get(parameter.name)
            if spec is None:
                continue  # not ours (use_sim_time, ...): rclpy checks it
            reason = problem(spec, parameter.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=f"{parameter.name}: {reason}")
            changes[parameter.name] = parameter.value
        reason = on_set(changes) if on_set is not None and changes else None
        return SetParametersResult(successful=reason is None, reason=reason or "")

    node.add_pre_set_parameters_callback(coerce)
    node.add_on_set_parameters_callback(validate)


def _start_up_value(node: Node, name: str, spec: Spec) -> Any:
    """The value given at start-up (``--ros-args -p``, a params file) or the default, of the spec's type."""
    # rclpy has no public accessor for the overrides before a parameter is declared; this dict
    # has held them since Dashing
    override = node._parameter_overrides.get(name)  # noqa: SLF001
    if override is None:
        return spec.default
    expected = spec.kind
    override = _as_doubles(override, spec)
    if override.type_ == expected:
        return override.value
    if override.type_ == Parameter.Type.NOT_SET and isinstance(spec.default, list):
        return []  # an empty list (``frames:=[]``) has no element type
    raise ValueError(f"parameter {name}: expected {_type_name(expected)} ({spec.description}), "
                     f"got {_type_name(override.type_)} {override.value!r}")


def _as_doubles(parameter: Parameter, spec: Spec) -> Parameter:
    """Integers (or a list of them) where the spec expects doubles, taken as doubles; else unchanged."""
    expected = spec.kind
    if expected == Parameter.Type.DOUBLE and parameter.type_ == Parameter.Type.INTEGER:
        return Parameter(parameter.name, expected, float(parameter.value))
    if expected == Parameter.Type.DOUBLE_ARRAY and parameter.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(parameter.name, expected, [float(v) for v in parameter.value])
    return parameter


def _type_name(kind: Parameter.Type) -> str:
    return kind.name.lower().replace("_array", "[]")
