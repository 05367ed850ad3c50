"""Typed configuration: dataclass schemas loaded from YAML with clear errors.

Scenarios and parameter files are dataclasses loaded with Drake's ``yaml_load_typed``.
Before Drake builds the object, :func:`load_yaml` walks the raw YAML against the schema so
that an unknown key or a wrong type is reported with the file and the dotted field path
(``scenario.yaml: field 'current.speed': expected a number, got 'fast'``).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from uvms.errors import ConfigError, ModelNotFoundError

T = typing.TypeVar("T")


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _check(value, tp, path: str, where: str) -> None:
    """Raise ConfigError if the raw YAML ``value`` does not fit the type ``tp``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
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
    if dataclasses.is_dataclass(tp):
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
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: not valid YAML: {e}") from e
    if raw is None:
        raw = {}
    _check(raw, schema, "", where)
    try:
        return yaml_load_typed(schema=schema, data=text)
    except (RuntimeError, ValueError, TypeError, AssertionError) as e:
        raise ConfigError(f"{where}: {e}") from e


def to_yaml(obj) -> str:
    """Serialise a config dataclass to YAML (for writing the scenario next to a run's log)."""
    return yaml.safe_dump(dataclasses.asdict(obj), sort_keys=False)
