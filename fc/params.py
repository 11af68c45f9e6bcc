"""Parameter registry: one definition per parameter (name, default, range, unit, doc).

Each module declares its parameters as a list of :class:`ParamDef` (``PARAMS``) next to the code
that uses them; :func:`fc.registry.default_store` collects them all (this module imports none of
them). The MAVLink PARAM protocol, the docs (``python -m fc.registry`` prints the table) and the
controllers all read this one store.

Names follow PX4 where PX4 has the same quantity (MIS_TAKEOFF_ALT, MPC_*, COM_*), are at most 16
characters (the PARAM_VALUE limit), and every value is REAL32 on the wire.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

PARAM_TYPES = ("FLOAT", "INT32")  # REAL32 and INT32 on the wire (MAV_PARAM_TYPE 9 and 6)


@dataclass(frozen=True, slots=True)
class ParamDef:
    """One parameter: name (<= 16 characters), default and range, unit, documentation; ``type``
    INT32 where PX4 declares the parameter INT32 (integer values only); ``short`` a one-line title
    (default: the first clause of ``doc``), ``group`` (default: from the name's prefix),
    ``decimals`` shown by ground stations (-1: from the values), ``values`` (value, label) pairs of
    an enumeration (parameter metadata, fc/param_metadata.py)."""

    name: str
    default: float
    min: float
    max: float
    unit: str = ""
    doc: str = ""
    type: str = "FLOAT"
    short: str = ""
    group: str = ""
    decimals: int = -1
    values: tuple = ()

    def __post_init__(self) -> None:
        if not (1 <= len(self.name) <= 16):
            raise ValueError(f"parameter name {self.name!r} must be 1..16 characters")
        if self.type not in PARAM_TYPES:
            raise ValueError(f"parameter {self.name}: type {self.type!r} is not one of {PARAM_TYPES}")
        if self.type == "INT32" and not all(float(v).is_integer() for v in (self.default, self.min, self.max)):
            raise ValueError(f"parameter {self.name}: an INT32 parameter needs integer default and range")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"parameter {self.name}: default {self.default} outside [{self.min}, {self.max}]")


class ParamError(ValueError):
    """Refused parameter access; the message says why (unknown name, out of range, not finite)."""


Listener = Callable[[str, float], None]


class ParamStore:
    """Ordered name -> value store with range checks and change listeners."""

    def __init__(self, defs: Iterable[ParamDef]):
        self._defs: dict[str, ParamDef] = {}
        for d in defs:
            if d.name in self._defs:
                raise ValueError(f"parameter {d.name} defined twice")
            self._defs[d.name] = d
        self._names = list(self._defs)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values = {n: float(d.default) for n, d in self._defs.items()}
        self._listeners: list[Listener] = []

    # -- reading ---------------------------------------------------------------------------
    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def __len__(self) -> int:
        return len(self._names)

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._index[name]

    def name_at(self, index: int) -> str:
        return self._names[index]

    def definition(self, name: str) -> ParamDef:
        try:
            return self._defs[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def get(self, name: str) -> float:
        try:
            return self._values[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def __getitem__(self, name: str) -> float:
        return self.get(name)

    # -- writing ---------------------------------------------------------------------------
    def check(self, name: str, value: float) -> float:
        """Return the value as float if it may be set, else raise ParamError saying why."""
        d = self.definition(name)
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{name}: not a number: {value!r}") from None
        if not math.isfinite(v):
            raise ParamError(f"{name}: value must be finite, got {v}")
        if v < d.min or v > d.max:
            raise ParamError(f"{name}: {v:g} outside [{d.min:g}, {d.max:g}] {d.unit}".rstrip())
        return v

    def set(self, name: str, value: float) -> float:
        """Set a parameter (range-checked) and notify listeners. Returns the stored value."""
        v = self.check(name, value)
        if v != self._values[name]:
            self._values[name] = v
            for cb in list(self._listeners):
                cb(name, v)
        return v

    def subscribe(self, cb: Listener) -> None:
        self._listeners.append(cb)

    def unsubscribe(self, cb: Listener) -> None:
        """Remove a listener added with :meth:`subscribe` (nothing if it is not there)."""
        try:
            self._listeners.remove(cb)
        except ValueError:
            pass

    def listeners(self) -> tuple[Listener, ...]:
        """The listeners, in the order they are called (a host that rebuilds the modules it
        built drops theirs: fc.stack.FlightStack.restart)."""
        return tuple(self._listeners)

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)
