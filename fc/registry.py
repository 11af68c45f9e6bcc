"""The fc's parameter registry: every module's ``PARAMS`` (fc.params.ParamDef lists) in one store.

``python -m fc.registry`` prints the parameter table (docs/GCS.md, "Parameters").
"""
from __future__ import annotations

from fc.battery import PARAMS as _BATTERY
from fc.control import PARAMS as _CONTROL
from fc.estimation import PARAMS as _ESTIMATION
from fc.failure import PARAMS as _FAILURE
from fc.nav_params import PARAMS as _NAV
from fc.params import ParamDef, ParamStore
from fc.sys_params import PARAMS as _SYS


def all_param_defs() -> list[ParamDef]:
    """Every parameter of the fc, in registry order (estimation, control, commander/navigation,
    system, battery, failure injection)."""
    return list(_ESTIMATION) + list(_CONTROL) + list(_NAV) + list(_SYS) + list(_BATTERY) + list(_FAILURE)


def default_store() -> ParamStore:
    return ParamStore(all_param_defs())


def markdown_table(store: ParamStore | None = None) -> str:
    store = store or default_store()
    rows = ["| name | default | min | max | unit | meaning |", "|---|---|---|---|---|---|"]
    for n in store.names():
        d = store.definition(n)
        rows.append(f"| `{n}` | {d.default:g} | {d.min:g} | {d.max:g} | {d.unit} | {d.doc} |")
    return "\n".join(rows)


if __name__ == "__main__":  # pragma: no cover
    print(markdown_table())
