"""The node's parameters as ROS declares them: every `params.PARAMS` entry declared with its
ParameterDescriptor (keeping the value the params file or a ``-p`` gave), the `Settings`
read from them, and the refusal, in one line naming it, of a bad value or of a name that is
not ours. ``qos_overrides.<topic>.subscription.<policy>`` entries are rclpy's own: the
node's input subscriptions declare and apply them (`QOS_OVERRIDES`); `check_qos_overrides`
refuses, before anything starts, one that names no input subscription or has a value rclpy
would not take.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.srv import ListParameters
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions

from axbycz_calib.core.errors import CalibrationError, UsageError
from axbycz_calib.data import params
from axbycz_calib.ros.messages import parameter_descriptor

__all__ = ["declare", "read_settings", "check_qos_overrides", "QOS_OVERRIDES"]

#: What a ``qos_overrides`` parameter may change on the node's input subscriptions (rclpy's
#: default set: history, depth, reliability).
QOS_OVERRIDES = QoSOverridingOptions.with_default_policies()
_QOS_PREFIX = "qos_overrides."

#: What rcl's type check at declaration means, per parameter type.
_TYPE_NAMES = {str: "a string", int: "an integer", float: "a double (write 10.0, not 10)", bool: "a bool"}


def declare(node: Node) -> dict[str, Any]:
    """Declare every parameter of PARAMS on `node` (created with
    automatically_declare_parameters_from_overrides); UsageError for a bad value or an
    unknown name. Returns the ``qos_overrides.*`` given, name -> value (undeclared again:
    the subscriptions that take them declare them; see `check_qos_overrides`)."""
    names = node.list_parameters([], ListParameters.Request.DEPTH_RECURSIVE).names
    given = {}
    for name in names:
        if name in params.PARAMS_BY_NAME or name.startswith(_QOS_PREFIX) or params.robot_param(name):
            given[name] = node.get_parameter(name).value
            node.undeclare_parameter(name)  # as declared from the file, without a descriptor
    robots = [s for n in given if params.robot_param(n) and (s := params.spec_of(n))]  # a cell's <robot>.<key>
    for spec in [*params.PARAMS, *robots]:
        try:
            node.declare_parameter(spec.name, spec.default, parameter_descriptor(spec))
        except InvalidParameterTypeException:
            raise UsageError(f"parameter '{spec.name}' must be {_TYPE_NAMES[spec.type]}") from None
        except InvalidParameterValueException as exc:
            reason = params.validate_param(spec.name, given[spec.name]) if spec.name in given else None
            raise UsageError(f"parameter '{spec.name}' {reason or exc}") from None
    # Anything else set for this node is a typo, but for other nodes' keys in a wildcard section.
    try:
        foreign, warnings = params.check_params_files(params.params_files_in(sys.argv),
                                                      node.get_fully_qualified_name())
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    for warning in warnings:
        node.get_logger().warning(warning)
    unknown = [n for n in names if params.spec_of(n) is None and n not in params.ROS_BUILTIN_PARAMS
               and not n.startswith(_QOS_PREFIX) and n not in foreign]
    if unknown:
        raise UsageError("unknown parameter(s): " + "; ".join(f"'{n}'{params.suggest(n)}" for n in sorted(unknown)))
    return {n: v for n, v in given.items() if n.startswith(_QOS_PREFIX)}


def read_settings(node: Node) -> params.Settings:
    """The Settings of the declared parameters; UsageError (one line) when they do not fit."""
    values = {p.name: node.get_parameter(p.name).value for p in params.PARAMS}
    names = node.list_parameters([], ListParameters.Request.DEPTH_RECURSIVE).names
    values.update({n: node.get_parameter(n).value for n in names if params.robot_param(n)})  # a cell's <robot>.<key>
    for name, value in values.items():
        reason = params.validate_param(name, value)
        if reason:
            raise UsageError(f"parameter '{name}' {reason}")
    try:
        return params.Settings.from_params(values, node_name=node.get_name())
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None


def check_qos_overrides(given: dict[str, Any], topics: Iterable[str]) -> None:
    """UsageError (one line) for a given ``qos_overrides.*`` parameter that names none of the
    input subscriptions' `topics` (fully qualified) or a policy not overridable, or whose
    value is not one rclpy takes."""
    policies = [k.name.lower() for k in QOS_OVERRIDES.policy_kinds]
    topics = sorted(topics)
    allowed = {f"{_QOS_PREFIX}{t}.subscription.{p}" for t in topics for p in policies}
    stray = sorted(set(given) - allowed)
    if stray:
        raise UsageError(
            "parameter(s) " + ", ".join(f"'{n}'" for n in stray) + " override no QoS of this node; it takes "
            + (f"qos_overrides.<topic>.subscription.{{{','.join(policies)}}} for {', '.join(topics)}" if topics
               else "none (no input subscription)"))
    for name, value in sorted(given.items()):
        policy = name.rsplit(".", 1)[1]
        if policy == "depth":
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise UsageError(f"parameter '{name}' must be an integer >= 0, got {value!r}")
            continue
        choices = [c.lower() for c in _ENUMS[policy].__members__ if c != "UNKNOWN"]
        if not isinstance(value, str) or value.lower() not in choices:
            raise UsageError(f"parameter '{name}' must be one of {', '.join(choices)}; got {value!r}")


_ENUMS: dict[str, Any] = {"history": HistoryPolicy, "reliability": ReliabilityPolicy}
