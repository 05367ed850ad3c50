"""Typed configuration: dataclass schemas loaded from YAML with clear errors.

Scenarios and parameter files are dataclasses loaded with Drake's ``yaml_load_typed``.
Before Drake builds the object, :func:`load_yaml` walks the raw YAML against the schema so
that an unknown key or a wrong type is reported with the file and the dotted field path
(``scenario.yaml: field 'current.speed': expected a number, got 'fast'``).

A field declared with :func:`param` carries its valid range (and, for a list, its
length); :func:`check_values` walks a loaded object and rejects a value that is not
finite or out of its range, naming the dotted field. A union-typed field is chosen by a
YAML tag naming the class (``perception: !TruthPerception {}``; untagged: the first
type), as in Drake's ``LoadScenario``. :func:`load_scenario` layers defaults, a file
and ``--set path=value`` overrides.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from uvms.errors import ConfigError, ModelNotFoundError

T = typing.TypeVar("T")


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


class _Tagged(typing.NamedTuple):
    """A YAML node with a ``!Tag``: the tag's name and the node's plain value."""

    tag: str
    value: object


class _TagLoader(yaml.SafeLoader):
    """A safe loader that keeps every ``!Tag`` (Drake's variant tags) as a :class:`_Tagged`."""


def _construct_tagged(loader, suffix, node):
    if isinstance(node, yaml.MappingNode):
        value = loader.construct_mapping(node, deep=True)
    elif isinstance(node, yaml.SequenceNode):
        value = loader.construct_sequence(node, deep=True)
    else:
        value = loader.construct_scalar(node)
    return _Tagged(suffix, value)


_TagLoader.add_multi_constructor("!", _construct_tagged)


def _safe_load(text: str):
    return yaml.load(text, Loader=_TagLoader)


def param(
    default, *, low=None, high=None, open_low=False, length=None, item_length=None, choices=None
):
    """A dataclass field with its valid range: ``low``/``high`` bound a number or every
    number of a (nested) list (``open_low``: the low bound itself is not valid);
    ``length``: a list's number of items; ``item_length``: each item's, for a list of
    lists; ``choices``: the valid values of a string. ``default`` may be a list (copied
    for each object)."""
    meta = {"low": low, "high": high, "open_low": open_low, "length": length}
    meta["item_length"], meta["choices"] = item_length, choices
    if isinstance(default, list):
        import copy

        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _check(value, tp, path: str, where: str) -> None:
    """Raise ConfigError if the raw YAML ``value`` does not fit the type ``tp``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return
        if isinstance(value, _Tagged):
            named = {_type_name(a): a for a in args}
            if value.tag not in named:
                raise ConfigError(
                    f"{where}: field '{path}': unknown type !{value.tag} "
                    f"(known: {', '.join('!' + n for n in named if n != 'NoneType')})"
                )
            _check(value.value, named[value.tag], path, where)
            return
        if all(dataclasses.is_dataclass(a) for a in args if a is not type(None)):
            _check(value, args[0], path, where)  # untagged: the first type, as Drake reads it
            return
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                _check(value, arg, path, where)
                return
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: field '{path}': bad value")
    if isinstance(value, _Tagged):
        if dataclasses.is_dataclass(tp) and value.tag == _type_name(tp):
            value = value.value
        else:
            raise ConfigError(f"{where}: field '{path}': unexpected tag !{value.tag}")
    if dataclasses.is_dataclass(tp):
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise ConfigError(
                f"{where}: field '{path or '<top>'}': expected a mapping for "
                f"{_type_name(tp)}, got {value!r}"
            )
        hints = typing.get_type_hints(tp)
        names = {f.name for f in dataclasses.fields(tp)}
        for key, sub in value.items():
            sub_path = f"{path}.{key}" if path else str(key)
            if key not in names:
                raise ConfigError(
                    f"{where}: unknown field '{sub_path}' (known: {', '.join(sorted(names))})"
                )
            _check(sub, hints[key], sub_path, where)
        return
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(f"{where}: field '{path}': expected a list, got {value!r}")
        (arg,) = typing.get_args(tp)[:1] or (typing.Any,)
        for i, item in enumerate(value):
            _check(item, arg, f"{path}[{i}]", where)
        return
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: field '{path}': expected a mapping, got {value!r}")
        _, arg = typing.get_args(tp)
        for k, item in value.items():
            _check(item, arg, f"{path}.{k}", where)
        return
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: field '{path}': expected a number, got {value!r}")
        return
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: field '{path}': expected an integer, got {value!r}")
        return
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: field '{path}': expected true or false, got {value!r}")
        return
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: field '{path}': expected a string, got {value!r}")
        return


def load_yaml(path: str | Path, schema: type[T]) -> T:
    """Load ``path`` into the dataclass ``schema``.

    The schema's module must not use ``from __future__ import annotations``: Drake's loader
    reads the field types at run time.

    Raises:
        ModelNotFoundError: the file does not exist.
        ConfigError: the YAML is malformed, has an unknown key or a value of the wrong type;
            the message names the file and the dotted field path.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelNotFoundError(f"{path}: no such file")
    text = path.read_text()
    return loads_yaml(text, schema, where=str(path))


def loads_yaml(text: str, schema: type[T], where: str = "<string>") -> T:
    """Like :func:`load_yaml` on a string; ``where`` names the source in messages."""
    try:
        raw = _safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: not valid YAML: {e}") from e
    if raw is None:
        raw = {}
    _check(raw, schema, "", where)
    try:
        return yaml_load_typed(schema=schema, data=text)
    except (RuntimeError, ValueError, TypeError, AssertionError) as e:
        raise ConfigError(f"{where}: {e}") from e


def check_values(obj, where: str, path: str = "") -> None:
    """Raise ConfigError naming ``where`` and the dotted field if a number in the dataclass
    ``obj`` (nested dataclasses and lists included) is not finite, or lies outside the
    range its :func:`param` declares, a list has the wrong length, or a string is not
    one of its choices."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{path}.{f.name}" if path else f.name
        if dataclasses.is_dataclass(value):
            check_values(value, where, name)
            continue
        _check_items(value, f.metadata, where, name, top=True)


def _check_items(value, meta, where, name, top=False) -> None:
    """check_values on one field's value: a number, a dataclass, or a (nested) list of
    them; ``length`` applies to the field's own list, the range to every number."""
    if dataclasses.is_dataclass(value):
        check_values(value, where, name)
        return
    if isinstance(value, list | tuple):
        length = meta.get("length")
        if top and length is not None and len(value) != length:
            raise ConfigError(
                f"{where}: field '{name}': expected {length} values, got {len(value)}"
            )
        inner = meta.get("item_length")
        for i, item in enumerate(value):
            if inner is not None and isinstance(item, list | tuple) and len(item) != inner:
                raise ConfigError(
                    f"{where}: field '{name}[{i}]': expected {inner} values, got {len(item)}"
                )
            _check_items(item, meta, where, f"{name}[{i}]")
        return
    choices = meta.get("choices")
    if isinstance(value, str) and choices is not None and value not in choices:
        raise ConfigError(
            f"{where}: field '{name}': must be one of {', '.join(choices)}, got {value!r}"
        )
    if isinstance(value, bool) or not isinstance(value, int | float):
        return
    if not math.isfinite(value):
        raise ConfigError(f"{where}: field '{name}': must be finite, got {value!r}")
    low, high = meta.get("low"), meta.get("high")
    if low is not None and (value < low or (meta.get("open_low") and value == low)):
        rel = ">" if meta.get("open_low") else ">="
        raise ConfigError(f"{where}: field '{name}': must be {rel} {low}, got {value!r}")
    if high is not None and value > high:
        raise ConfigError(f"{where}: field '{name}': must be <= {high}, got {value!r}")


def _override_text(schema, obj, dotted: str, value_text: str, where: str) -> str:
    """The YAML text that sets the field ``dotted`` of ``obj`` (a ``schema``) to the YAML
    ``value_text``, with the tag of every union-typed level the path goes through (so that
    the override merges into the type the object has there)."""
    keys = dotted.split(".")
    tp, cur, head = schema, obj, []
    for depth, key in enumerate(keys):
        if not dataclasses.is_dataclass(tp):
            raise ConfigError(f"{where}: field '{'.'.join(keys[:depth])}' has no field '{key}'")
        hints = typing.get_type_hints(tp)
        if key not in hints:
            known = ", ".join(sorted(hints))
            raise ConfigError(
                f"{where}: unknown field '{'.'.join(keys[: depth + 1])}' (known: {known})"
            )
        tp, cur = hints[key], getattr(cur, key, None)
        if depth == len(keys) - 1:
            break
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            tp = type(cur)
            head.append((key, f"!{_type_name(tp)} "))
        else:
            head.append((key, ""))
    text = value_text
    text = f"{{{keys[-1]}: {text}}}"
    for key, tag in reversed(head):
        text = f"{{{key}: {tag}{text}}}"
    return text


def set_item(dotted: str, value) -> str:
    """The ``--set`` override "dotted=value" that gives the field ``dotted`` the plain
    value ``value`` (a number, string, bool or list), as YAML flow text."""
    text = yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()
    return f"{dotted}={text}"


def load_scenario(schema: type[T], path=None, overrides=(), defaults: T | None = None) -> T:
    """A scenario as Drake's ``LoadScenario`` makes one: ``defaults`` (the schema's own
    if None), then the YAML file ``path`` (if given) merged into them, then each override
    ``"dotted.field=yaml value"`` in order. Every layer is checked against the schema
    (unknown field, wrong type), and the result's values by :func:`check_values`, each
    error naming its source and field."""
    sc = defaults if defaults is not None else schema()
    layers = []  # (YAML text, or an override resolved against the layers before it, where)
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ModelNotFoundError(f"{path}: no such file")
        layers.append((path.read_text(), str(path)))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(
                f"--set {item}: expected FIELD=VALUE, for example mission.ee_gain=0.5"
            )
        key, value = (s.strip() for s in item.split("=", 1))
        layers.append(((key, value or "''"), f"--set {key}"))
    for layer, where in layers:
        text = layer if isinstance(layer, str) else _override_text(schema, sc, *layer, where)
        try:
            raw = _safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{where}: not valid YAML: {e}") from e
        _check(raw if raw is not None else {}, schema, "", where)
        try:
            sc = yaml_load_typed(schema=schema, data=text, defaults=sc)
        except (RuntimeError, ValueError, TypeError, AssertionError) as e:
            raise ConfigError(f"{where}: {e}") from e
        check_values(sc, where)
    check_values(sc, layers[-1][1] if layers else "defaults")
    return sc


def to_yaml(obj) -> str:
    """Serialise a config dataclass to YAML (for writing the scenario next to a run's log)."""
    return yaml.safe_dump(dataclasses.asdict(obj), sort_keys=False)
