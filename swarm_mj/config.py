"""Typed, frozen configs: unknown keys raise, values are checked when the config is built,
and every config turns into a plain dict.

Checking a config (env, task, train, pretrain alike) is one call in its ``__post_init__``::

    @dataclass(frozen=True)
    class MyConfig:
        steps: int = 100
        lr: float = 3e-4
        seed: int | None = None

        def __post_init__(self):
            check_fields(self, {"steps": at_least(1), "lr": positive, "seed": at_least(0)})

``check_fields`` checks the type of every field from its annotation (an ``int`` field
refuses 2.7 and ``True``; a ``float`` field refuses NaN, inf and strings; ``X | None``
allows None) and the range given for it, and raises one ``ConfigError`` naming the
config, the field, the value and the valid range. Valid values pass through unchanged.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from swarm_mj.errors import ConfigError, UnknownKeyError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

C = TypeVar("C", bound="DataclassInstance")


@dataclass(frozen=True)
class Range:
    """A valid interval for a numeric field; ``None`` leaves a side open."""

    low: float | None = None
    high: float | None = None
    low_inclusive: bool = True
    high_inclusive: bool = True

    def __contains__(self, value: float) -> bool:
        if self.low is not None and not (
            value >= self.low if self.low_inclusive else value > self.low
        ):
            return False
        if self.high is not None and not (
            value <= self.high if self.high_inclusive else value < self.high
        ):
            return False
        return True

    def __str__(self) -> str:
        if self.low is not None and self.high is not None:
            left = "[" if self.low_inclusive else "("
            right = "]" if self.high_inclusive else ")"
            return f"in {left}{self.low:g}, {self.high:g}{right}"
        if self.low is not None:
            return f"{'>=' if self.low_inclusive else '>'} {self.low:g}"
        if self.high is not None:
            return f"{'<=' if self.high_inclusive else '<'} {self.high:g}"
        return "any finite number"


positive = Range(0.0, low_inclusive=False)
"""> 0."""
non_negative = Range(0.0)
""">= 0."""


def at_least(low: float) -> Range:
    """>= ``low``."""
    return Range(low)


def between(low: float, high: float, *, high_inclusive: bool = True) -> Range:
    """[low, high], or [low, high) with ``high_inclusive=False``."""
    return Range(low, high, high_inclusive=high_inclusive)


def config_error(config: Any, name: str, value: Any, valid: str) -> ConfigError:
    """The one message of a bad field: the config, the field, the value, the valid values."""
    return ConfigError(f"{type(config).__name__}.{name} = {value!r} is invalid: must be {valid}")


def check_fields(config: Any, ranges: dict[str, Range] | None = None) -> None:
    """Check every field of the dataclass ``config``: its type from the annotation, and for
    the fields in ``ranges`` the valid interval. Raises ``ConfigError`` for the first bad
    field. Only plain ``int``, ``float``, ``bool`` and ``str`` annotations (each optionally
    ``| None``) are type-checked; other fields (tuples, paths, ...) are the config's own to
    check, and a field in ``ranges`` whose annotation cannot be read is checked as a
    number."""
    ranges = ranges or {}
    try:
        hints = typing.get_type_hints(type(config))
    except Exception:  # an annotation that cannot be evaluated here
        hints = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        kinds, optional = _kinds(hints.get(f.name, Any))
        if value is None and optional:
            continue
        valid, simple = ranges.get(f.name), set(kinds)
        if simple == {bool}:
            if not isinstance(value, bool | np.bool_):
                raise config_error(config, f.name, value, "True or False")
        elif simple == {int}:
            if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
                raise config_error(config, f.name, value, _kind("an integer", valid, optional))
        elif (simple and simple <= {int, float}) or (valid is not None and not simple):
            if (
                isinstance(value, bool | np.bool_)
                or not isinstance(value, numbers.Real)
                or not math.isfinite(value)
            ):
                raise config_error(config, f.name, value, _kind("a finite number", valid, optional))
        elif simple == {str}:
            if not isinstance(value, str):
                raise config_error(config, f.name, value, _kind("a string", None, optional))
        if valid is not None and value not in valid:
            raise config_error(config, f.name, value, str(valid))


def _kind(kind: str, valid: Range | None, optional: bool) -> str:
    return kind + (f" {valid}" if valid is not None else "") + (" or None" if optional else "")


def _kinds(hint: Any) -> tuple[list[Any], bool]:
    """The classes an annotation allows, and whether it allows None."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = typing.get_args(hint)
        return [a for a in args if a is not type(None)], type(None) in args
    if typing.get_origin(hint) is not None or hint is Any:
        return [], False  # a generic (tuple[str, ...]): the config checks it itself
    return [hint], False


def build_config(cls: type[C], overrides: dict[str, Any], what: str) -> C:
    """``cls(**overrides)``, with one clear error naming any unknown key and the valid ones."""
    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise UnknownKeyError(
            f"unknown {what} key(s) {', '.join(map(repr, unknown))}; valid keys: "
            f"{', '.join(sorted(valid))}"
        )
    return cls(**overrides)


def config_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a dataclass config (tuples become lists)."""
    return {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()
    }
