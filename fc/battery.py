"""Simulated battery, as PX4 SITL's ``battery_simulator`` module (src/modules/simulation/
battery_simulator) with PX4's battery library for the voltage and the warning levels
(src/lib/battery/battery.cpp), plus an optional voltage sag from the commanded thrust.

PX4's model, reproduced:
- While armed the charge falls linearly in time: ``soc -= dt / SIM_BAT_DRAIN`` (SIM_BAT_DRAIN = the
  seconds a full battery would take to empty), never below ``SIM_BAT_MIN_PCT / 100`` (PX4's default
  floor of 50 % means the default never warns: lower it to test low-battery failsafes). Disarmed,
  the battery is full again (PX4 sets it back to 100 % while disarmed).
- Open-circuit cell voltage linear in the charge between BAT1_V_EMPTY and BAT1_V_CHARGED; the pack
  voltage is BAT1_N_CELLS times that.
- Warning from the remaining charge against BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR, latched
  upward as PX4's ``Battery::determineWarning``: once LOW, CRITICAL or EMERGENCY, the warning never
  goes back down while the battery stays connected (also when a threshold is lowered); we clear it
  when the battery is refilled at disarm (a new pack).

Our addition (off by default, then exactly PX4 SITL: no current sensor, current -1, no sag):
- ``SIM_BAT_I_MAX`` > 0 (A, pack current at full thrust) switches on a current model from the
  commanded thrust, ``I = SIM_BAT_I_MAX * tau^1.5`` with ``tau`` the collective thrust as a fraction
  of the maximum (rotor power goes with thrust^1.5 by momentum theory; at constant voltage the current
  does too), and the voltage sags by the cell drop of PX4's battery library load model:
  ``BAT1_R_INTERNAL * I`` per cell when BAT1_R_INTERNAL >= 0 (Ohm per cell), else
  ``BAT1_V_LOAD_DROP * tau`` (PX4's linear "drop per cell at full throttle"). The drain stays
  time-based, as PX4's.
- ``remaining`` is the state of charge: PX4's voltage-based estimate with the same load compensation
  inverts this sag exactly, so we report the charge itself (PX4 SITL, which compensates a sag its
  simulator never applies, reads high in flight; we do not copy that).

Hot path: :meth:`BatterySimulator.update` uses cached floats (refreshed by a store listener when a
parameter changes) and updates one :class:`BatteryStatus` in place -- no allocation per step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc.params import ParamDef, ParamStore

__all__ = ["PARAMS", "PARAM_TYPES", "BatteryStatus", "BatteryParams", "BatterySimulator",
           "WARNING_NONE", "WARNING_LOW", "WARNING_CRITICAL", "WARNING_EMERGENCY", "charge_state"]

PARAMS = [
    ParamDef("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0, "s",
             "Simulator battery drain interval: seconds a full battery takes to empty while armed (PX4 SITL)"),
    ParamDef("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%",
             "Simulator battery minimal percentage: the charge never drops below it (PX4 SITL; lower it to "
             "test the low-battery failsafes)"),
    ParamDef("SIM_BAT_I_MAX", 0.0, 0.0, 500.0, "A",
             "Simulator battery current at full thrust (ours, not PX4): 0 = no current sensor and no voltage "
             "sag (PX4 SITL); > 0: current = SIM_BAT_I_MAX * thrust^1.5 and the voltage sags with it"),
    ParamDef("BAT1_N_CELLS", 4, 1, 16, "",
             "Number of cells for battery 1 (PX4 SITL sets 4)", type="INT32"),
    ParamDef("BAT1_V_CHARGED", 4.05, 1.0, 5.0, "V",
             "Full cell voltage (5C load): a cell at this voltage is full (PX4 default)"),
    ParamDef("BAT1_V_EMPTY", 3.5, 1.0, 5.0, "V",
             "Empty cell voltage (5C load): a cell at this voltage is empty (PX4 default)"),
    ParamDef("BAT1_V_LOAD_DROP", 0.3, 0.07, 0.5, "V",
             "Voltage drop per cell on full throttle: the sag model when BAT1_R_INTERNAL is negative"),
    ParamDef("BAT1_R_INTERNAL", -1.0, -1.0, 0.2, "Ohm",
             "Internal resistance per cell: if non-negative, the sag is BAT1_R_INTERNAL times the current "
             "instead of BAT1_V_LOAD_DROP times the throttle"),
    ParamDef("BAT_LOW_THR", 0.15, 0.12, 0.5, "norm",
             "Low threshold: remaining charge below which the battery is reported low (above BAT_CRIT_THR)"),
    ParamDef("BAT_CRIT_THR", 0.07, 0.05, 0.5, "norm",
             "Critical threshold: remaining charge below which the battery is critical; commonly triggers RTL"),
    ParamDef("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "norm",
             "Emergency threshold: remaining charge below which the battery is dangerously low; commonly "
             "triggers a landing"),
]
PARAM_TYPES = {d.name: d.type for d in PARAMS if d.type != "FLOAT"}  # (ParamDef.type says it now)

# PX4's battery_status.warning
WARNING_NONE = 0
WARNING_LOW = 1
WARNING_CRITICAL = 2
WARNING_EMERGENCY = 3
_CHARGE_STATE = (1, 2, 3, 4)  # MAV_BATTERY_CHARGE_STATE: OK, LOW, CRITICAL, EMERGENCY


def charge_state(warning: int) -> int:
    """PX4 warning -> MAVLink MAV_BATTERY_CHARGE_STATE (BATTERY_STATUS.charge_state), as PX4 maps it."""
    return _CHARGE_STATE[max(0, min(3, int(warning)))]


@dataclass(slots=True)
class BatteryStatus:
    """What BATTERY_STATUS / SYS_STATUS need. One object, updated in place by every ``update``."""
    voltage_v: float = 0.0  # pack voltage under load, V
    cell_voltage_v: float = 0.0  # per cell (PX4 reports the average cell), V
    current_a: float = -1.0  # A; -1 = not measured (PX4 SITL)
    remaining: float = 1.0  # state of charge 0..1
    warning: int = WARNING_NONE  # PX4 battery_status.warning
    charge_state: int = 1  # MAV_BATTERY_CHARGE_STATE
    discharged_mah: float = -1.0  # since the pack was full; -1 = not measured
    time_remaining_s: float = math.nan  # not estimated (PX4 SITL without a current sensor)
    cell_count: int = 4
    connected: bool = True


@dataclass(frozen=True, slots=True)
class BatteryParams:
    drain_s: float = 60.0
    min_pct: float = 50.0
    i_max_a: float = 0.0
    n_cells: int = 4
    v_charged: float = 4.05
    v_empty: float = 3.5
    v_load_drop: float = 0.3
    r_internal: float = -1.0
    low_thr: float = 0.15
    crit_thr: float = 0.07
    emergen_thr: float = 0.05

    @classmethod
    def from_store(cls, store: ParamStore) -> BatteryParams:
        g = store.get
        return cls(g("SIM_BAT_DRAIN"), g("SIM_BAT_MIN_PCT"), g("SIM_BAT_I_MAX"), int(round(g("BAT1_N_CELLS"))),
                   g("BAT1_V_CHARGED"), g("BAT1_V_EMPTY"), g("BAT1_V_LOAD_DROP"), g("BAT1_R_INTERNAL"),
                   g("BAT_LOW_THR"), g("BAT_CRIT_THR"), g("BAT_EMERGEN_THR"))


_NAMES = frozenset(d.name for d in PARAMS)


class BatterySimulator:
    """``sim = BatterySimulator(store)`` (or a BatteryParams); every control step (or at a lower rate,
    any ``dt_s``) ``st = sim.update(dt_s, thrust_ratio, armed)`` -> the same :class:`BatteryStatus`,
    updated. ``thrust_ratio``: collective thrust / maximum thrust, 0..1 (e.g. the mean of the squared
    normalised rotor-speed commands). Pure: no I/O, no clock of its own (``dt_s`` is simulated time).
    """

    def __init__(self, params: BatteryParams | ParamStore | None = None):
        self.status = BatteryStatus()
        self._soc = 1.0
        self._mah = 0.0
        if isinstance(params, ParamStore):
            self._store = params
            params.subscribe(self._on_param)
            self._apply(BatteryParams.from_store(params))
        else:
            self._store = None
            self._apply(params or BatteryParams())
        self.update(0.0, 0.0, armed=False)

    # -- parameters ------------------------------------------------------------------------------
    def _on_param(self, name: str, _value: float) -> None:
        if name in _NAMES and self._store is not None:
            self._apply(BatteryParams.from_store(self._store))

    def _apply(self, p: BatteryParams) -> None:
        self.params = p
        self._drain_s = max(1e-3, p.drain_s)
        self._floor = min(1.0, max(0.0, p.min_pct / 100.0))
        self._n = max(1, int(p.n_cells))
        self._v_e = p.v_empty
        self._v_range = max(0.0, p.v_charged - p.v_empty)  # a misconfigured range: flat at V_EMPTY
        self._i_max = max(0.0, p.i_max_a)
        self._r = p.r_internal
        self._drop = p.v_load_drop
        self._low, self._crit, self._emerg = p.low_thr, p.crit_thr, p.emergen_thr
        self.status.cell_count = self._n

    # -- the step --------------------------------------------------------------------------------
    def reset(self) -> None:
        """A full, new pack (also what disarming does): charge 100 %, warning cleared."""
        self._soc = 1.0
        self._mah = 0.0
        self.status.warning = WARNING_NONE

    def update(self, dt_s: float, thrust_ratio: float, armed: bool = True) -> BatteryStatus:
        st = self.status
        if not armed:
            self._soc = 1.0
            self._mah = 0.0
            st.warning = WARNING_NONE
        elif dt_s > 0.0:
            soc = self._soc - dt_s / self._drain_s
            self._soc = soc if soc > self._floor else self._floor
        soc = self._soc
        tau = thrust_ratio if thrust_ratio > 0.0 else 0.0
        if tau > 1.0:
            tau = 1.0
        if not armed:
            tau = 0.0
        cell = self._v_e + soc * self._v_range
        if self._i_max > 0.0:
            i = self._i_max * tau * math.sqrt(tau)
            cell -= self._r * i if self._r >= 0.0 else self._drop * tau
            if armed and dt_s > 0.0:
                self._mah += i * dt_s * (1000.0 / 3600.0)
            st.current_a = i
            st.discharged_mah = self._mah
        else:
            st.current_a = -1.0
            st.discharged_mah = -1.0
        st.cell_voltage_v = cell
        st.voltage_v = cell * self._n
        st.remaining = soc
        w = st.warning  # PX4: propagate only upward while connected
        if soc < self._emerg or w == WARNING_EMERGENCY:
            w = WARNING_EMERGENCY
        elif soc < self._crit or w == WARNING_CRITICAL:
            w = WARNING_CRITICAL
        elif soc < self._low or w == WARNING_LOW:
            w = WARNING_LOW
        st.warning = w
        st.charge_state = _CHARGE_STATE[w]
        return st
