"""Copies of frozen dataclass records with some fields changed, at a fifth of
``dataclasses.replace``'s cost.

The grasp mission's memory is a frozen record of 37 fields that each mission step copies
several times; ``dataclasses.replace`` re-runs the generated ``__init__`` with every
field. :func:`replaced` copies the instance's fields and sets the changed ones. It is for
records whose fields are all ``__init__`` arguments with no ``__post_init__`` (it refuses
others), where the two are the same copy.
"""

import dataclasses

_FIELDS: dict = {}


def _fields(cls) -> frozenset:
    names = _FIELDS.get(cls)
    if names is None:
        if not dataclasses.is_dataclass(cls) or hasattr(cls, "__slots__"):
            raise TypeError(f"{cls.__name__} is not a dataclass with an instance dict")
        if hasattr(cls, "__post_init__") or not all(f.init for f in dataclasses.fields(cls)):
            raise TypeError(f"{cls.__name__}: use dataclasses.replace (it has init logic)")
        names = _FIELDS[cls] = frozenset(f.name for f in dataclasses.fields(cls))
    return names


def replaced(record, **changes):
    """``dataclasses.replace(record, **changes)`` for a record without init logic (see the
    module); an unknown field name raises TypeError, as there."""
    cls = type(record)
    unknown = changes.keys() - _fields(cls)
    if unknown:
        raise TypeError(f"{cls.__name__} has no field(s) {sorted(unknown)}")
    new = object.__new__(cls)
    d = new.__dict__
    d.update(record.__dict__)
    d.update(changes)
    return new
