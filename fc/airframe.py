"""Vehicle model and rotor geometry: the paper's Table I and eq. (7), as data.

The same :class:`Vehicle` describes the *true* plant (``sim_bridge``, from a scenario's
``[vehicle]`` table) and the model the controller *believes* (``fc --airframe FILE.toml``).

Rotor geometry is given in the body FRD frame. For rotor i at (x_i, y_i) with spin s_i
(+1 counter-clockwise seen from above, -1 clockwise) and thrust T_i = b w_i^2 along -z body:

    U1  = sum b w_i^2                     collective thrust, N
    tau_x = sum -y_i b w_i^2              roll torque, N m (FRD)
    tau_y = sum  x_i b w_i^2              pitch torque, N m (FRD)
    tau_z = sum  s_i d w_i^2              yaw torque, N m (FRD): a CCW rotor's reaction torque is +yaw

For the paper's '+' (motor 1 right, 2 rear, 3 left, 4 front; 1 and 3 CCW) this is exactly eq. (7)
with U2 = tau_x / l and U3 = tau_y / l, and the yaw torque is U4 of eq. (7) (eq. (6)'s extra ``d``
is a typo, see PAPER-NOTES). The gyroscopic sum of eq. (8) is Omega_bar = sum s_i w_i.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path

from fc.geometry import G  # m/s^2, the paper's gravity (Table I), defined in fc.geometry


class ConfigError(ValueError):
    """A configuration file or value that cannot be used. The message names the key."""


@dataclass(frozen=True, slots=True)
class Rotor:
    x: float  # m, FRD, forward
    y: float  # m, FRD, right
    spin: int  # +1 CCW seen from above, -1 CW


@dataclass(frozen=True, slots=True)
class Vehicle:
    """Rigid-body quadrotor parameters. Defaults: Table I, plus the limits the paper leaves out."""

    mass: float = 0.486  # kg
    l: float = 0.25  # noqa: E741 - m, centre of mass to rotor axis (the paper's and SPEC's name)
    Ixx: float = 3.82e-3  # kg m^2
    Iyy: float = 3.82e-3
    Izz: float = 7.65e-3
    b: float = 2.98e-5  # N / (rad/s)^2, thrust coefficient
    d: float = 3.23e-7  # N m / (rad/s)^2, drag-torque coefficient
    Jr: float = 2.83e-5  # kg m^2, rotor inertia
    w_max: float = 283.0  # rad/s (thrust / weight about 2)
    motor_tau: float = 0.02  # s, first-order motor lag
    geometry: str = "plus"  # "plus" (eq. 7) or "x" (PX4 quad-X order)

    @property
    def rotors(self) -> tuple[Rotor, Rotor, Rotor, Rotor]:
        return rotor_layout(self.geometry, self.l)

    @property
    def w_hover(self) -> float:
        """Hover rotor speed, rad/s: sqrt(m g / 4 b) (199.9 with Table I)."""
        return math.sqrt(self.mass * G / (4.0 * self.b))

    @property
    def thrust_max(self) -> float:
        """Collective thrust at w_max on all rotors, N."""
        return 4.0 * self.b * self.w_max * self.w_max


def rotor_layout(geometry: str, l: float) -> tuple[Rotor, Rotor, Rotor, Rotor]:  # noqa: E741
    """Rotor positions and spins, in motor order (HIL channels 0..3)."""
    if geometry == "plus":
        # eq. (7): 1 right, 2 rear, 3 left, 4 front; 1 and 3 CCW
        return (Rotor(0.0, l, +1), Rotor(-l, 0.0, -1), Rotor(0.0, -l, +1), Rotor(l, 0.0, -1))
    if geometry == "x":
        a = l / math.sqrt(2.0)
        # PX4 quad-X: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW
        return (Rotor(a, a, +1), Rotor(-a, -a, +1), Rotor(a, -a, -1), Rotor(-a, a, -1))
    raise ConfigError(f"geometry: unknown value {geometry!r} (use 'plus' or 'x')")


def allocation_matrix(v: Vehicle) -> list[list[float]]:
    """A with [U1, tau_x, tau_y, tau_z] = A [w1^2 .. w4^2] (rows as in the module docstring)."""
    rs = v.rotors
    return [
        [v.b for _ in rs],
        [-r.y * v.b for r in rs],
        [r.x * v.b for r in rs],
        [r.spin * v.d for r in rs],
    ]


_VEHICLE_FIELDS = {f.name: f for f in fields(Vehicle)}
_POSITIVE = {"mass", "l", "Ixx", "Iyy", "Izz", "b", "d", "w_max"}
_NONNEG = {"Jr", "motor_tau"}


def vehicle_from_table(table: dict, where: str = "vehicle", base: Vehicle | None = None) -> Vehicle:
    """Build a Vehicle from a TOML table, refusing unknown keys and bad values by name."""
    base = base or Vehicle()
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    changes: dict = {}
    for key, val in table.items():
        if key not in _VEHICLE_FIELDS:
            raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(sorted(_VEHICLE_FIELDS))})")
        if key == "geometry":
            if val not in ("plus", "x"):
                raise ConfigError(f"{where}.geometry: unknown value {val!r} (use 'plus' or 'x')")
            changes[key] = val
            continue
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ConfigError(f"{where}.{key}: expected a number, got {val!r}")
        fval = float(val)
        if not math.isfinite(fval):
            raise ConfigError(f"{where}.{key}: must be finite, got {val!r}")
        if key in _POSITIVE and fval <= 0.0:
            raise ConfigError(f"{where}.{key}: must be > 0, got {val!r}")
        if key in _NONNEG and fval < 0.0:
            raise ConfigError(f"{where}.{key}: must be >= 0, got {val!r}")
        changes[key] = fval
    return replace(base, **changes)


def load_airframe(path: str | Path) -> Vehicle:
    """`fc --airframe FILE.toml`: a `[vehicle]` table (or the keys at top level)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: airframe file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    if "vehicle" in data:
        extra = [k for k in data if k != "vehicle"]
        if extra:
            raise ConfigError(f"{p}: {extra[0]}: unknown key (an airframe file holds a [vehicle] table)")
        data = data["vehicle"]
    return vehicle_from_table(data, where=f"{p}: vehicle")
