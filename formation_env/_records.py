"""Fast construction of the package's frozen result dataclasses on the step path."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")

_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def build(cls: type[T], *values: Any) -> T:
    """``cls(*values)`` for a frozen dataclass without ``__post_init__``, skipping the generated
    ``__init__``'s one ``object.__setattr__`` per field (a 15-field record cost ~4 µs that way,
    and a single-env step builds about ten). Every field must be given, in declaration order."""
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in dataclasses.fields(cls))
    obj = object.__new__(cls)
    obj.__dict__.update(zip(names, values))
    return obj
