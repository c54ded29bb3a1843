"""Values from parameter files and `-p` pass the same checks as `ros2 param set`.

rclpy applies a parameter's override (from `--params-file` or `-p`) when the parameter is
declared, checking it against the descriptor and the on-set callbacks registered by
then, and raises a bare exception (a traceback) when it fails. `CheckedDeclarations`
turns that into a `ConfigurationError` with one line naming the parameter, the value and
what is allowed; `unknown_parameters` names overrides that no declaration took, with the
nearest known name, since rclpy silently ignores them (a misspelt key keeps its default).
"""

from __future__ import annotations

import difflib
from typing import Collection, Iterable, List, Optional, Tuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

from ..core.errors import ConfigurationError

#: Overrides rclpy itself reads without declaring them beforehand.
STANDARD_PREFIXES = ('qos_overrides.',)

_TYPE_WORDS = {
    'BOOL': 'true or false', 'INTEGER': 'an integer', 'DOUBLE': 'a floating-point number',
    'STRING': 'a string', 'BYTE_ARRAY': 'a list of bytes', 'BOOL_ARRAY': 'a list of booleans',
    'INTEGER_ARRAY': 'a list of integers', 'DOUBLE_ARRAY': 'a list of floating-point numbers',
    'STRING_ARRAY': 'a list of strings',
}


def parameter_descriptor(description: str, low: Optional[float] = None,
                         high: Optional[float] = None, read_only: bool = False,
                         integer: bool = False) -> ParameterDescriptor:
    """A descriptor with a range from `low` to `high` (an integer range if `integer`)."""
    d = ParameterDescriptor(description=description, read_only=read_only)
    if low is not None and high is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high), step=0.0)]
    return d


def allowed_range(descriptor) -> Optional[Tuple[float, float]]:
    """The (low, high) of a ParameterDescriptor's range, or None if it has none."""
    if descriptor is None:
        return None
    for ranges in (descriptor.floating_point_range, descriptor.integer_range):
        if ranges:
            r = ranges[0]
            return min(r.from_value, r.to_value), max(r.from_value, r.to_value)
    return None


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def refusal(name: str, value, expected_type: str, descriptor=None,
            reason: Optional[str] = None, wrong_type: bool = False) -> str:
    """One line saying why `value` is not acceptable for parameter `name`."""
    shown = repr(value) if isinstance(value, str) else str(value)
    if wrong_type:
        hint = f' (write {value}.0)' if expected_type == 'DOUBLE' and _is_number(value) else ''
        return (f"parameter '{name}' must be {_TYPE_WORDS.get(expected_type, expected_type)}, "
                f'got {shown}{hint}')
    bounds = allowed_range(descriptor)
    if bounds is not None and _is_number(value) and not bounds[0] <= value <= bounds[1]:
        return (f"parameter '{name}' = {shown} is out of range: allowed {bounds[0]} to "
                f'{bounds[1]}')
    if reason:
        return f"parameter '{name}' = {shown} refused: {reason}"
    return f"parameter '{name}' = {shown} refused"


def unknown_parameters(given: Iterable[str], known: Collection[str],
                       namespaces: Iterable[str] = ()) -> Optional[str]:
    """Name the `given` parameters that are not `known`, each with the nearest known name.

    None when every one is known, one of rclpy's own (`STANDARD_PREFIXES`), or in one of
    `namespaces` (prefixes such as ``'sim.'`` that another backend owns).
    """
    skip = STANDARD_PREFIXES + tuple(namespaces)
    unknown = sorted(n for n in given if n not in known and not n.startswith(skip))
    if not unknown:
        return None
    parts: List[str] = []
    for n in unknown:
        close = difflib.get_close_matches(n, list(known), n=1)
        parts.append(f"'{n}'" + (f" (did you mean '{close[0]}'?)" if close else ''))
    return f"unknown parameter{'s' if len(parts) > 1 else ''} {', '.join(parts)}"


#: Integers beyond this are not all exactly representable as doubles: left as they are.
_EXACT_INTEGER = 2 ** 53


def integers_as_doubles(params: List[Parameter]) -> List[Parameter]:
    """Each INTEGER parameter as the DOUBLE of the same value (exact below 2**53).

    rclpy refuses an integer for a floating-point parameter ("Wrong parameter type"), the
    classic first `ros2 param set ... kp 1`. The number is the same, so take it as such;
    the other way round (2.5 for an integer) still fails, since it would change the value.
    """
    out = []
    for p in params:
        if p.type_ == Parameter.Type.INTEGER and abs(p.value) < _EXACT_INTEGER:
            p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
        out.append(p)
    return out


def _declares_double(item: tuple) -> bool:
    """True when a declaration tuple (name, default[, descriptor]) is of a DOUBLE."""
    default = item[1]
    if isinstance(default, Parameter.Type):
        return default == Parameter.Type.DOUBLE
    return isinstance(default, float)


class CheckedDeclarations:
    """Node mixin: an override refused at declaration raises one clear ConfigurationError.

    Register the node's own on-set checks before declaring, so that overrides pass them
    too (rclpy runs the callbacks registered by then on each declared override).
    """

    def declare_parameters(self, namespace, parameters, ignore_override=False):
        """Declare as rclpy does, one parameter at a time, so a refusal names its own.

        An integer given for a floating-point parameter (`control_rate: 1000`) is taken
        as that number: see `integers_as_doubles`.
        """
        if not getattr(self, '_integers_accepted', False):
            self._integers_accepted = True
            self.add_pre_set_parameters_callback(self._integers_as_doubles_callback)
        declared = []
        for item in parameters:
            name = f'{namespace}.{item[0]}' if namespace else item[0]
            override = self._parameter_overrides.get(name)
            if override is not None and len(item) > 1 and _declares_double(item):
                self._parameter_overrides[name] = integers_as_doubles([override])[0]
            try:
                declared += super().declare_parameters(namespace, [item], ignore_override)
            except (InvalidParameterTypeException, InvalidParameterValueException) as e:
                raise ConfigurationError(self._describe_refusal(namespace, item, e)) from None
        return declared

    def declare_list(self, name: str, type_: Parameter.Type, descriptor) -> Parameter:
        """Declare an array parameter of `type_` that holds [] when nothing sets it.

        rclpy cannot infer an array's type from an empty default, and one declared by type
        alone is listed but unreadable: a GetParameters of every listed name (what
        `ros2 param dump` and rqt ask) then answers nothing at all.
        """
        declared = self.declare_parameter(name, type_, descriptor)
        if declared.value is None:
            declared = Parameter(name, type_, [])
            self._parameters[name] = declared
        return declared

    def _integers_as_doubles_callback(self, params: List[Parameter]) -> List[Parameter]:
        """`ros2 param set /node a.kp 1`: the integer 1 for a double parameter is 1.0."""
        doubles = {p.name for p in params if p.name in self._descriptors and
                   self._descriptors[p.name].type == Parameter.Type.DOUBLE.value}
        return [integers_as_doubles([p])[0] if p.name in doubles else p for p in params]

    def _describe_refusal(self, namespace: str, item: tuple, error: Exception) -> str:
        name = f'{namespace}.{item[0]}' if namespace else item[0]
        override = self._parameter_overrides.get(name)
        value = override.value if override is not None else item[1]
        descriptor = item[2] if len(item) > 2 else None
        if descriptor is not None and descriptor.type:
            expected = Parameter.Type(descriptor.type).name
        elif isinstance(item[1], Parameter.Type):
            expected = item[1].name
        else:
            expected = Parameter.Type.from_parameter_value(item[1]).name
        wrong_type = isinstance(error, InvalidParameterTypeException)
        reason = None
        if not wrong_type:
            # Whichever check refused it says why; they have no side effects on refusal.
            for callback in self._on_set_parameters_callbacks:
                result = callback([Parameter(name, value=value)])
                if not result.successful:
                    reason = result.reason
                    break
        return refusal(name, value, expected, descriptor, reason, wrong_type)

    def refuse_unknown_overrides(self, also_known: Iterable[str] = (),
                                 namespaces: Iterable[str] = ()) -> None:
        """Raise ConfigurationError naming every override no declaration took.

        `also_known` and `namespaces` (name prefixes): what may be given but is not
        declared here (the other backend's parameters, as one YAML file drives both).
        """
        message = unknown_parameters(self._parameter_overrides,
                                     set(self._parameters) | set(also_known), namespaces)
        if message is not None:
            raise ConfigurationError(message)


__all__ = ['CheckedDeclarations', 'STANDARD_PREFIXES', 'allowed_range', 'integers_as_doubles',
           'parameter_descriptor', 'refusal', 'unknown_parameters']
