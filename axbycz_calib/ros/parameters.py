"""The node's parameters as ROS declares them: every `params.PARAMS` entry declared with its
ParameterDescriptor (keeping the value the params file or a ``-p`` gave), the `Settings`
read from them, and the refusal, in one line naming it, of a bad value or of a name that is
not ours. ``qos_overrides.<topic>.subscription.<policy>`` entries are rclpy's own: the
node's input subscriptions declare and apply them (`QOS_OVERRIDES`); `check_qos_overrides`
then refuses one that no entity of the node took.
"""

from __future__ import annotations

from collections.abc import Iterable

from rcl_interfaces.srv import ListParameters
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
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


def declare(node: Node) -> list[str]:
    """Declare every parameter of PARAMS on `node` (created with
    automatically_declare_parameters_from_overrides); UsageError for a bad value or an
    unknown name. Returns the ``qos_overrides.*`` names given (undeclared again: the
    entities that take them declare them, `check_qos_overrides`)."""
    names = node.list_parameters([], ListParameters.Request.DEPTH_RECURSIVE).names
    given = {}
    qos = [n for n in names if n.startswith(_QOS_PREFIX)]
    for name in names:
        if name in params.PARAMS_BY_NAME or name.startswith(_QOS_PREFIX):
            given[name] = node.get_parameter(name).value
            node.undeclare_parameter(name)  # as declared from the file, without a descriptor
    for spec in params.PARAMS:
        try:
            node.declare_parameter(spec.name, spec.default, parameter_descriptor(spec))
        except InvalidParameterTypeException:
            raise UsageError(f"parameter '{spec.name}' must be {_TYPE_NAMES[spec.type]}") from None
        except InvalidParameterValueException as exc:
            reason = params.validate_param(spec.name, given[spec.name]) if spec.name in given else None
            raise UsageError(f"parameter '{spec.name}' {reason or exc}") from None
    # Anything else the params file sets for this node is a typo: say so.
    unknown = [n for n in names if n not in params.PARAMS_BY_NAME and n not in params.ROS_BUILTIN_PARAMS
               and not n.startswith(_QOS_PREFIX)]
    if unknown:
        raise UsageError("unknown parameter(s): " + "; ".join(f"'{n}'{params.suggest(n)}" for n in sorted(unknown)))
    return qos


def read_settings(node: Node) -> params.Settings:
    """The Settings of the declared parameters; UsageError (one line) when they do not fit."""
    values = {p.name: node.get_parameter(p.name).value for p in params.PARAMS}
    for name, value in values.items():
        reason = params.validate_param(name, value)
        if reason:
            raise UsageError(f"parameter '{name}' {reason}")
    try:
        return params.Settings.from_params(values)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None


def check_qos_overrides(node: Node, given: Iterable[str]) -> None:
    """UsageError naming each given ``qos_overrides.*`` parameter no entity of the node
    declared (a topic it does not subscribe, a publisher, a policy not overridable)."""
    stray = sorted(n for n in given if not node.has_parameter(n))
    if not stray:
        return
    names = node.list_parameters([], ListParameters.Request.DEPTH_RECURSIVE).names
    taken = sorted({n[len(_QOS_PREFIX):].rsplit(".", 1)[0] for n in names if n.startswith(_QOS_PREFIX)})
    policies = ",".join(k.name.lower() for k in QOS_OVERRIDES.policy_kinds)
    raise UsageError(
        "parameter(s) " + ", ".join(f"'{n}'" for n in stray) + " override no QoS of this node; it takes "
        + (f"qos_overrides.<{' | '.join(taken)}>.{{{policies}}}" if taken else "none (no input subscription)"))
