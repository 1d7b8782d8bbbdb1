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


class Deferred:
    """Mixin for a frozen result dataclass whose costly fields may be computed on first read.

    :func:`build_deferred` leaves such a field out of the instance and records how to compute
    it; the first read (attribute access, ``==``, ``repr``, :func:`dataclasses.replace`,
    pickling) computes and stores it, so the record behaves as if it had been given the value.
    The law uses it for the holonomic rows' multipliers of step 5, which the env step never
    reads."""

    __slots__ = ()

    def __getattr__(self, name: str) -> Any:
        # only called when normal lookup fails: a deferred field not read yet (or being read by
        # another thread, which may store it first: both compute the same value, one is kept)
        d = self.__dict__
        fn = d.get("_deferred", {}).get(name)
        if fn is None:
            if name in d:
                return d[name]
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = d.setdefault(name, fn())
        d["_deferred"].pop(name, None)
        return value

    def __getstate__(self) -> dict[str, Any]:
        for name in tuple(self.__dict__.get("_deferred", ())):
            getattr(self, name)
        return {k: v for k, v in self.__dict__.items() if k != "_deferred"}


def build_deferred(cls: type[T], deferred: dict[str, Any], *values: Any) -> T:
    """:func:`build` with the fields named in ``deferred`` (name → a function of no arguments that
    returns the value) computed on first read; their places in ``values`` are ignored. ``cls``
    must derive from :class:`Deferred`."""
    obj = build(cls, *values)
    d = obj.__dict__
    for name in deferred:
        del d[name]
    d["_deferred"] = dict(deferred)
    return obj
