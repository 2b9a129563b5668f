"""
The generic parameter machinery: one :class:`ParamSpec` per parameter, and validation.

A :class:`ParamSpec` holds a parameter's name, default, range and description. The nodes turn
each spec into an ``rcl_interfaces/ParameterDescriptor`` (:mod:`diffdrive_ros.nodes.common`),
:func:`resolve` validates overrides against the specs (``replay``, the nodes' factories), and
:mod:`.tables` renders them as the docs' tables. This module imports nothing from ROS.
"""

from dataclasses import dataclass
import math
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Tuple

NAN = float('nan')
INF = float('inf')


class ParameterError(ValueError):
    """A parameter value that is not allowed; the message names parameter, value and range."""

    def __init__(self, name: str, value: Any, reason: str) -> None:
        """
        Build the error.

        :param name: the parameter's name.
        :param value: the rejected value.
        :param reason: what is allowed, e.g. ``'must be in [0.001, 10]'``.
        """
        self.name = name
        self.value = value
        self.reason = reason
        super().__init__(f"parameter '{name}' = {value!r} is invalid: {reason}")


@dataclass(frozen=True)
class ParamSpec:
    """
    One parameter: name, default, allowed values and meaning.

    :param name: the ROS parameter name (dots for nesting, as in ``linear.x.max_velocity``).
    :param default: the default value; its Python type fixes the ROS parameter type
        (``float``, ``int``, ``bool``, ``str``, or a list of floats or strings).
    :param description: one sentence for the descriptor and the docs.
    :param low: inclusive lower bound for numbers (or for every element of a float list).
    :param high: inclusive upper bound for numbers.
    :param choices: the allowed strings, for string parameters.
    :param read_only: True where a change at run time makes no sense.
    :param length: the required length, for list parameters.
    :param allow_nan: True where NaN means "unset" (no limit).
    :param unit: the unit, shown in the docs.
    """

    name: str
    default: Any
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    choices: Optional[Tuple[str, ...]] = None
    read_only: bool = False
    length: Optional[int] = None
    allow_nan: bool = False
    unit: str = ''

    @property
    def kind(self) -> str:
        """Return the value kind: ``float``, ``int``, ``bool``, ``str``, ``floats``, ``strs``."""
        if isinstance(self.default, bool):
            return 'bool'
        if isinstance(self.default, int):
            return 'int'
        if isinstance(self.default, float):
            return 'float'
        if isinstance(self.default, str):
            return 'str'
        if self.default and isinstance(self.default[0], str):
            return 'strs'
        return 'floats'

    def range_text(self) -> str:
        """Describe the allowed values in words, for errors and the docs."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        kind = self.kind
        if kind == 'bool':
            return 'true or false'
        if kind in ('str', 'strs'):
            text = 'any string'
        elif self.low is None and self.high is None:
            text = 'finite'
        else:
            low = '(-inf' if self.low is None else '[' + _num(self.low)
            high = 'inf)' if self.high is None else _num(self.high) + ']'
            text = f'{low}, {high}'
        if self.length is not None:
            text = f'{self.length} values, each {text}'
        if self.allow_nan:
            text += ' or NaN (unset)'
        return text

    def default_text(self) -> str:
        """Return the default as the docs' tables write it (``NaN``, ``true``, ``''``)."""
        return format_value(self.default)

    def coerce(self, value: Any) -> Any:
        """
        Convert a value read from YAML or the command line to this spec's type.

        Integers are accepted for float parameters (YAML writes ``1`` for ``1.0``).

        :param value: the raw value.
        :returns: the value, typed.
        :raises ParameterError: if the value has the wrong type.
        """
        kind = self.kind
        try:
            if kind == 'bool':
                if isinstance(value, bool):
                    return value
                if isinstance(value, str) and value.lower() in ('true', 'false'):
                    return value.lower() == 'true'
                raise TypeError
            if kind == 'int':
                if isinstance(value, bool) or not float(value).is_integer():
                    raise TypeError
                return int(value)
            if kind == 'float':
                if isinstance(value, bool):
                    raise TypeError
                return float(value)
            if kind == 'str':
                if not isinstance(value, str):
                    raise TypeError
                return value
            if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
                raise TypeError
            items = list(value)
            if kind == 'strs':
                if not all(isinstance(v, str) for v in items):
                    raise TypeError
                return items
            if any(isinstance(v, bool) for v in items):
                raise TypeError
            return [float(v) for v in items]
        except (TypeError, ValueError):
            raise ParameterError(self.name, value, f'must be of type {kind}') from None

    def check(self, value: Any) -> Optional[str]:
        """
        Return why ``value`` is not allowed, or None if it is.

        :param value: an already typed value (see :meth:`coerce`).
        """
        kind = self.kind
        if kind == 'str' and self.choices and value not in self.choices:
            return 'must be ' + self.range_text()
        if kind in ('float', 'int'):
            return self._check_number(value)
        if kind in ('floats', 'strs'):
            if self.length is not None and len(value) != self.length:
                return 'must be ' + self.range_text()
            if kind == 'floats':
                for item in value:
                    if self._check_number(item) is not None:
                        return 'must be ' + self.range_text()
        return None

    def _check_number(self, value: float) -> Optional[str]:
        if isinstance(value, float) and math.isnan(value):
            return None if self.allow_nan else 'must be ' + self.range_text()
        if self.kind != 'int' and not math.isfinite(value) and self.high != INF:
            return 'must be ' + self.range_text()
        if self.low is not None and value < self.low:
            return 'must be ' + self.range_text()
        if self.high is not None and value > self.high:
            return 'must be ' + self.range_text()
        return None

    def validate(self, value: Any) -> Any:
        """
        Coerce and check a value.

        :param value: the raw value.
        :returns: the typed value.
        :raises ParameterError: naming the parameter, the value and the allowed range.
        """
        typed = self.coerce(value)
        reason = self.check(typed)
        if reason is not None:
            raise ParameterError(self.name, value, reason)
        return typed


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f'{x:g}'


def format_value(value: Any) -> str:
    """
    Write a parameter value the way the docs' tables and error messages show it.

    :param value: a float, int, bool, string or list of those.
    :returns: e.g. ``0.05``, ``NaN``, ``true``, ``''``, ``[0.0, 0.0, 0.0]``.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return 'NaN' if math.isnan(value) else repr(value)
    if isinstance(value, str):
        return value if value else "''"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(format_value(v) for v in value) + ']'
    return str(value)


def spec_map(specs: Sequence[ParamSpec]) -> Dict[str, ParamSpec]:
    """
    Index specs by name.

    :param specs: the specs.
    :returns: a dict from name to spec.
    """
    return {s.name: s for s in specs}


def defaults(specs: Sequence[ParamSpec]) -> Dict[str, Any]:
    """
    Return every spec's default value.

    :param specs: the specs.
    """
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default)
            for s in specs}


def resolve(specs: Sequence[ParamSpec], overrides: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Apply overrides to the defaults and validate every value.

    :param specs: the parameter specs.
    :param overrides: name to raw value; unknown names are an error.
    :returns: name to typed value, for every spec.
    :raises ParameterError: on an unknown name or an invalid value.
    """
    by_name = spec_map(specs)
    values = defaults(specs)
    for name, raw in overrides.items():
        if name not in by_name:
            raise ParameterError(name, raw, 'unknown parameter')
        values[name] = by_name[name].validate(raw)
    return values
