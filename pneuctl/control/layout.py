"""Named slots of the arrays compiled code works on, each declared once with its unit.

A block's state, its parameters, the cycle's outputs and the watchdog's counters are plain
float64 (or int64) arrays, because numba passes an array as one pointer and indexes it at
native speed. Which slot holds what is declared once, as a `Slots` class:

    class X(Slots):
        Q = "rad", "joint angle of the last accepted sample (8)"
        HAS_PREV = "flag", "Q_PREV holds an angle"
        P = "Pa", "the last reading of each chamber", 4         # four slots, P + j

Each member is its slot's index, an int (an IntEnum: numba reads `x[X.Q]` as a constant
index, compiled exactly like `x[0]`), and carries its unit, description and size; the
slots follow each other in declaration order, so a member of size 4 takes four indices and
no placeholder names are needed. `length(X)` is the array's length, `View(X, array)`
reads and writes the slots by name (`v.q`, `v.has_prev` as a bool; `attr`). The record of
the whole cycle (pneuctl.control.cycle) and the telemetry channels (pneuctl.runtime.channels)
are built from these declarations, so a new output or a new piece of state is one line here plus the
code that computes it.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np

FLAG = "flag"  # the unit of a 0.0 / 1.0 slot that Python reads as a bool


class Slots(enum.IntEnum):
    """Base of a slot declaration (module docstring). Members: `NAME = unit, description[, size]`."""

    unit: str
    doc: str
    size: int
    dtype: str

    def __new__(cls, unit: str, doc: str = "", size: int = 1, dtype: str = "f8") -> Slots:
        start = sum(m.size for m in cls.__members__.values())
        obj = int.__new__(cls, start)
        obj._value_ = start
        obj.unit = unit
        obj.doc = doc
        obj.size = size
        obj.dtype = dtype  # the telemetry dtype of an output slot (the array itself is float64)
        return obj

    @property
    def attr(self) -> str:
        """The name a Python view gives the slot: lower case for an upper-case name (a state
        slot, Q -> q), the name itself otherwise (an output named like its channel, Gamma)."""
        return self.name.lower() if self.name.isupper() else self.name

    @property
    def flag(self) -> bool:
        return self.unit == FLAG


def length(slots: type[Slots]) -> int:
    """The number of array elements the declaration needs (at least 1: numba wants no empty arrays)."""
    return max(1, sum(m.size for m in slots))


def _prop(m: Slots) -> property:
    i = int(m)
    if m.size > 1:
        def get_many(self: Any) -> np.ndarray:
            return self._a[i:i + m.size]
        return property(get_many, doc=m.doc)
    if m.flag:
        def get_flag(self: Any) -> bool:
            return bool(self._a[i])

        def put_flag(self: Any, v: bool) -> None:
            self._a[i] = 1.0 if v else 0.0
        return property(get_flag, put_flag, doc=m.doc)

    def get(self: Any) -> float:
        return self._a[i].item()

    def put(self: Any, v: float) -> None:
        self._a[i] = v
    return property(get, put, doc=m.doc)


def views(slots: type[Slots], private: tuple[str, ...] = ()) -> Any:
    """Class decorator: the block's class reads and writes its state slots (`self.x`) as
    attributes named by the declaration (`pid.integral`; the members in `private` with a
    leading underscore), so the class reads like one with attributes while its state is the
    array the compiled cycle works on."""
    def deco(cls: type) -> type:
        names = []
        for m in slots:
            prop = _prop(m)
            name = ("_" if m.name in private else "") + m.attr
            names.append(name)
            if name in cls.__dict__:
                continue  # the class says better what the slot means (`None` before a first value)
            setattr(cls, name, property(lambda self, g=prop.fget: g(_Of(self.x)),
                                        None if prop.fset is None else
                                        (lambda self, v, f=prop.fset: f(_Of(self.x), v)), doc=m.doc))
        cls.SLOTS = tuple(names)  # type: ignore[attr-defined]
        return cls
    return deco


class _Of:
    __slots__ = ("_a",)

    def __init__(self, a: np.ndarray):
        self._a = a


_VIEWS: dict[type, type] = {}


def view_class(slots: type[Slots]) -> type:
    """The view class of a declaration: one property per slot, by lower-case name."""
    cls = _VIEWS.get(slots)
    if cls is None:
        ns: dict[str, Any] = {"__slots__": ("_a",), "__doc__": f"Named view of a {slots.__name__} array."}
        for m in slots:
            ns[m.attr] = _prop(m)
        cls = _VIEWS[slots] = type(f"{slots.__name__}View", (), ns)
    return cls


def View(slots: type[Slots], array: np.ndarray) -> Any:  # noqa: N802 (reads like a class)
    """A view of `array` by the slot names of `slots` (module docstring)."""
    if array.shape != (length(slots),):
        raise ValueError(f"{slots.__name__}: an array of {length(slots)} slots, got shape {array.shape}")
    v = view_class(slots)()
    v._a = array
    return v


def state_array(slots: type[Slots], x: np.ndarray | None) -> np.ndarray:
    """A block's array: its own, or (in a cycle) the slice of the cycle's record given to it."""
    n = length(slots)
    if x is None:
        return np.zeros(n)
    if x.shape != (n,):
        raise ValueError(f"{slots.__name__}: an array of {n} slots, got shape {x.shape}")
    return x
