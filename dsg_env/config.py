"""One ``to_dict`` / ``from_dict`` / ``validate`` for every configuration dataclass (``*Config``).

A configuration is a dataclass whose fields are plain values (numbers, strings, booleans, ``None``,
tuples, lists, dicts of them) or nested configurations. :func:`to_dict` gives JSON-native data
(tuples become lists, key order = field order); :func:`from_dict` rebuilds the dataclass from such
data by the field types (lists back to tuples where the field is a tuple), refuses unknown keys
naming them, and validates the result. :func:`validate` walks a tree of configurations and runs
each one's own ``validate()`` (the classes state their rules there; a ``__post_init__`` check runs
when the dataclass is built), so an error names the field by its dotted path from the root, e.g.
``DSGConfig.change.current: tau_low (0.95) must be < tau_high (0.9)``. :func:`override` applies
dotted assignments (``map.optim.iterations=20``, the command line's ``--set``) to a copy.

A tagged union (a choice among variants, each with its own configuration) is a dataclass with a
``__variants__ = (tag field, value field, {tag: value type})`` class attribute, e.g. the perception
``PerceptionConfig(kind="foundation", config=FoundationConfig(...))``: :func:`from_dict` reads the
value field as the type its tag names; a plain string for such a field (``"oracle-noisy"``) is the
variant with its default configuration; assigning a new tag (``--set perception.kind=foundation``)
resets the value field to ``None``, which the class replaces by the tag's default.

This module imports only the standard library (the bottom layer, beside ``geometry`` and ``io``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Iterable
from typing import Any, TypeVar

__all__ = ["TaggedUnion", "check_below", "check_range", "from_dict", "override", "to_dict", "validate"]

C = TypeVar("C")


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def to_dict(config) -> dict:
    """JSON-native data of a configuration dataclass (nested ones included; tuples -> lists)."""
    if not (dataclasses.is_dataclass(config) and not isinstance(config, type)):
        raise TypeError(f"to_dict needs a dataclass instance, got {type(config).__name__}")
    return _plain(config)


def _convert(tp, value, where: str):
    """``value`` (JSON-native) as the field type ``tp``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where)
            except (TypeError, ValueError) as e:
                errors.append(str(e))
        raise ValueError(f"{where}: {value!r} fits none of {tp}: {'; '.join(errors)}")
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, str) and getattr(tp, "__variants__", None):  # "oracle-noisy": that variant's defaults
            return tp(**{tp.__variants__[0]: value})
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected a mapping for {tp.__name__}, got {type(value).__name__}")
        return _build(tp, value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a sequence, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], x, f"{where}[{i}]") for i, x in enumerate(value))
        if args and len(args) != len(value):
            raise ValueError(f"{where}: expected {len(args)} items, got {len(value)}")
        return tuple(_convert(a, x, f"{where}[{i}]") for i, (a, x) in enumerate(zip(args, value))) if args \
            else tuple(value)
    if origin is list:
        (a,) = typing.get_args(tp) or (Any,)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {type(value).__name__}")
        return [_convert(a, x, f"{where}[{i}]") for i, x in enumerate(value)]
    if origin is dict:
        args = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected a mapping, got {type(value).__name__}")
        return {k: _convert(args[1], x, f"{where}[{k!r}]") if args else x for k, x in value.items()}
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float, str, bool) and not isinstance(value, tp):
        raise ValueError(f"{where}: expected {tp.__name__}, got {value!r}")
    return value


def _build(cls: type[C], d: dict, where: str) -> C:
    names = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown {cls.__name__} keys {unknown}; known: {', '.join(names)}")
    hints = _hints(cls)
    out = {k: _convert(hints[k], v, f"{where}.{k}") for k, v in d.items() if k not in _variant_fields(cls)}
    variants = getattr(cls, "__variants__", None)
    if variants and d.get(variants[1]) is not None:
        tag_field, value_field, table = variants
        tag = out.get(tag_field, names[tag_field].default)
        if tag not in table:
            raise ValueError(f"{where}.{tag_field}: unknown {tag_field} {tag!r}; choose one of {list(table)}")
        out[value_field] = _convert(table[tag], d[value_field], f"{where}.{value_field}")
    return cls(**out)


def _hints(cls) -> dict:
    """The resolved field types of ``cls``; a class whose annotations name types its module imports only
    when needed says where they are with a ``_config_types()`` static method (a name -> type dict)."""
    extra = getattr(cls, "_config_types", None)
    return typing.get_type_hints(cls, localns=extra() if callable(extra) else None)


def _variant_fields(cls) -> tuple[str, ...]:
    """The value field of a tagged union (read by its tag's type, not its annotation), else ()."""
    variants = getattr(cls, "__variants__", None)
    return (variants[1],) if variants else ()


def from_dict(cls: type[C], d: dict) -> C:
    """The configuration ``cls`` from :func:`to_dict` data (missing keys keep their defaults), validated."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"from_dict needs a dataclass type, got {cls!r}")
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected a mapping, got {type(d).__name__}")
    return validate(_build(cls, d, cls.__name__))


def validate(config: C, _path: str | None = None) -> C:
    """Run ``validate()`` of ``config`` and of every configuration nested in it (children first);
    a ``ValueError`` names the dotted path of the configuration it came from. Returns ``config``."""
    path = type(config).__name__ if _path is None else _path
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            validate(v, f"{path}.{f.name}")
    own = getattr(type(config), "validate", None)
    if callable(own):
        try:
            own(config)
        except ValueError as e:
            if _path is None:
                raise
            raise ValueError(f"{path}: {e}") from None
    return config


class TaggedUnion:
    """Base of a tagged-union configuration dataclass (see the module docstring): a subclass sets
    ``__variants__ = (tag field, value field, {tag: value type})``. A value left None becomes the tag's
    :meth:`default_value` when the dataclass is built; :meth:`validate` checks the tag and the value's type."""

    __variants__: tuple[str, str, dict[str, type]]

    def __post_init__(self):
        tag, value, table = self.__variants__
        if getattr(self, value) is None and getattr(self, tag) in table:
            setattr(self, value, self.default_value(getattr(self, tag)))

    @classmethod
    def default_value(cls, tag: str):
        """The value a tag gets when none is given (its type's defaults)."""
        return cls.__variants__[2][tag]()

    def validate(self):
        tag, value, table = self.__variants__
        t, v = getattr(self, tag), getattr(self, value)
        if t not in table:
            raise ValueError(f"{tag}: unknown {tag} {t!r}; choose one of {list(table)}")
        if not isinstance(v, table[t]):
            raise ValueError(f"{value}: {tag} {t!r} needs a {table[t].__name__}, got {type(v).__name__}")
        return self


def check_range(config, name: str, lo: float | None = None, hi: float | None = None) -> None:
    """``config.<name>`` is a finite number within ``[lo, hi]`` (a bound of None is open); else a
    ``ValueError`` naming the field."""
    v = getattr(config, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name} must be in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}], "
                         f"got {v!r}")


def check_below(config, low: str, high: str) -> None:
    """``config.<low> < config.<high>``; else a ``ValueError`` naming both fields."""
    a, b = getattr(config, low), getattr(config, high)
    if not a < b:
        raise ValueError(f"{low} ({a!r}) must be < {high} ({b!r})")


def _set(node, keys: list[str], raw: str, where: str):
    """A copy of ``node`` with the field at the dotted ``keys`` set from the text ``raw``."""
    name = keys[0]
    names = [f.name for f in dataclasses.fields(node) if f.init]
    if name not in names:
        raise ValueError(f"{where}: no field {name!r}; {type(node).__name__} has {', '.join(names)}")
    if len(keys) > 1:
        child = getattr(node, name)
        if not (dataclasses.is_dataclass(child) and not isinstance(child, type)):
            raise ValueError(f"{where}.{name} is a {type(child).__name__}, not a configuration with fields")
        return dataclasses.replace(node, **{name: _set(child, keys[1:], raw, f"{where}.{name}")})
    variants = getattr(type(node), "__variants__", None)
    if variants and name == variants[1]:  # the value of a tagged union: the type its tag names
        tp, where = variants[2][getattr(node, variants[0])], f"{where}.{name}"
    else:
        tp, where = _hints(type(node))[name], f"{where}.{name}"
    try:
        parsed = json.loads(raw)
    except json.JSONDecodeError:  # not JSON: the text itself (a string field)
        value = _convert(tp, raw, where)
    else:
        try:
            value = _convert(tp, parsed, where)
        except ValueError as e:  # JSON of another type (e.g. a string field given "5"): the text itself
            try:
                value = _convert(tp, raw, where)
            except ValueError:
                raise e from None
    if variants and name == variants[0] and value != getattr(node, name):  # a new variant: its default value
        return dataclasses.replace(node, **{name: value, variants[1]: None})
    return dataclasses.replace(node, **{name: value})


def override(config: C, assignments: Iterable[str]) -> C:
    """A copy of ``config`` with each ``"dotted.path=VALUE"`` applied in order, validated.

    ``VALUE`` is JSON (``20``, ``0.5``, ``true``, ``[1, 2]``, ``{"iterations": 5}``) or, for a
    string field, plain text (``map.device=cuda``). An unknown path or a value of the wrong type is a
    ``ValueError`` naming the field.
    """
    for a in assignments:
        path, sep, raw = str(a).partition("=")
        keys = [k.strip() for k in path.split(".")]
        if not sep or not all(keys):
            raise ValueError(f"--set {a!r}: expected PATH=VALUE, e.g. map.optim.iterations=20")
        config = _set(config, keys, raw.strip(), type(config).__name__)
    return validate(config)
