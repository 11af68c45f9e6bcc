"""The paper's Fig. 2-10 from a flight trace (our ULog, or the in-process loop's dict).

``log`` is a dict with the keys :data:`fc.flightlog.KEYS` (``mavlink_tools.logs.load_flight`` or
``fc.flightlog.TraceRecorder.to_dict``); ``truth`` the simulator's CSV columns
(``t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,mass,w1..w4``, NED, rad) or None.
Altitudes are plotted z up (``h = -z``, the paper's convention), angles in rad, time in s of
simulated time. Only matplotlib's object API (Figure + Agg canvas): no pyplot global state.
"""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_flight", "plot_observer_noise", "plot_compare", "FIGURES", "flight_window", "truth_at",
           "baro_relative", "add_arguments", "run", "main", "plot_command", "compare_command"]

# file stem of each figure, in paper order
FIGURES = {
    2: "fig02_altitude",
    3: "fig03_pitch",
    4: "fig04_roll",
    5: "fig05_rotor_speeds",
    6: "fig06_altitude_surface",
    7: "fig07_attitude_surfaces",
    8: "fig08_mass_estimate",
    9: "fig09_mass_varying",
    10: "fig10_altitude_observer",
}

_C_REF, _C_EST, _C_TRUE, _C_MEAS = "tab:red", "tab:blue", "k", "tab:gray"


def _figure(nrows: int = 1, ncols: int = 1, size: tuple[float, float] = (8.0, 5.5), sharex: bool = True):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axes


def _finish(ax: Any, ylabel: str, legend: bool = True) -> None:
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.4)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")


def _save(fig: Any, out_dir: Path, stem: str, dpi: int) -> Path:
    path = out_dir / f"{stem}.png"
    fig.savefig(path, dpi=dpi)
    return path


def flight_window(log: dict[str, np.ndarray], margin_s: float = 0.5) -> np.ndarray:
    """Boolean mask of the samples to plot: the armed span (first to last armed sample) plus
    ``margin_s`` either side; everything if the trace never arms."""
    t = np.asarray(log["t"], dtype=float)
    armed = np.asarray(log.get("armed", np.ones_like(t)), dtype=bool)
    if not armed.any():
        return np.ones(len(t), dtype=bool)
    ta = t[armed]
    return (t >= ta[0] - margin_s) & (t <= ta[-1] + margin_s)


def truth_at(truth: dict[str, np.ndarray] | None, t: np.ndarray, key: str) -> np.ndarray | None:
    """Truth column ``key`` interpolated at the log's times (None if unavailable)."""
    if truth is None or key not in truth or "t" not in truth or len(truth["t"]) < 2:
        return None
    tt = np.asarray(truth["t"], dtype=float)
    v = np.asarray(truth[key], dtype=float)
    if key == "yaw":  # interpolate angles unwrapped
        return wrap_pi_array(np.interp(t, tt, np.unwrap(v)))
    return np.interp(t, tt, v)


def wrap_pi_array(a: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to (-pi, pi], element-wise: :func:`fc.geometry.wrap_pi` for arrays
    (equal to it within 1e-15 rad, and exactly pi at +-pi)."""
    w = math.pi - np.mod(math.pi - np.asarray(a, dtype=float), 2.0 * math.pi)
    return np.where(w <= -math.pi, math.pi, w)  # np.mod(-tiny, 2 pi) rounds to 2 pi


def baro_relative(log: dict[str, np.ndarray], mask: np.ndarray | None = None, n0: int = 50) -> np.ndarray:
    """Barometric altitude (z up) relative to the estimator's origin: ``baro_alt`` minus its
    offset from the estimated altitude ``-z`` over the first ``n0`` samples (median)."""
    b = np.asarray(log["baro_alt"], dtype=float)
    h = -np.asarray(log["z"], dtype=float)
    m = np.ones(len(b), bool) if mask is None else mask
    idx = np.flatnonzero(m)[:n0]
    off = float(np.nanmedian(b[idx] - h[idx])) if len(idx) else 0.0
    return b - off


def _mass_truth(truth: dict | None, t: np.ndarray, true_mass: float | None) -> np.ndarray | None:
    m = truth_at(truth, t, "mass")
    if m is None and true_mass is not None and math.isfinite(true_mass):
        m = np.full(len(t), float(true_mass))
    return m


def mass_change_times(truth: dict | None) -> list[float]:
    """Times (s) at which the truth mass steps."""
    if truth is None or "mass" not in truth or len(truth["mass"]) < 2:
        return []
    m = np.asarray(truth["mass"], dtype=float)
    idx = np.flatnonzero(np.abs(np.diff(m)) > 1e-9) + 1
    return [float(truth["t"][i]) for i in idx]


def plot_flight(
    log: dict[str, np.ndarray],
    truth: dict[str, np.ndarray] | None,
    out_dir: str | os.PathLike,
    *,
    true_mass: float | None = None,
    title: str | None = None,
    dpi: int = 110,
    figures: Sequence[int] = tuple(FIGURES),
) -> list[Path]:
    """Write the paper's Fig. 2-10 as PNG files in ``out_dir``; returns their paths (paper order).

    ``true_mass`` (kg) is drawn in Fig. 8/9 when the truth has no ``mass`` column.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if len(log.get("t", ())) == 0:
        raise ValueError("the flight log holds no records")
    w = flight_window(log)
    t = np.asarray(log["t"], dtype=float)[w]
    L = {k: np.asarray(v)[w] for k, v in log.items() if hasattr(v, "__len__") and len(v) == len(w)}
    if "flying" in L and L["flying"].any():  # references only while the controller is in charge
        idle = ~L["flying"].astype(bool)
        for k in ("x_d", "y_d", "z_d", "vx_d", "vy_d", "vz_d", "az_d", "roll_d", "pitch_d", "yaw_d"):
            if k in L:
                L[k] = np.where(idle, np.nan, L[k].astype(float))
    T = {k: truth_at(truth, t, k) for k in ("x", "y", "z", "roll", "pitch", "yaw", "mass", "w1", "w2", "w3", "w4")}
    suffix = f" - {title}" if title else ""
    paths: list[Path] = []

    def tracking(num: int, angle: str, u_key: str, u_label: str, what: str) -> None:
        fig, ax = _figure(2, 1)
        ax[0, 0].plot(t, L[f"{angle}_d"], color=_C_REF, lw=1.2, label=f"{angle}_d (reference)")
        ax[0, 0].plot(t, L[angle], color=_C_EST, lw=1.0, label=f"{angle} (estimate)")
        if T[angle] is not None:
            ax[0, 0].plot(t, T[angle], color=_C_TRUE, lw=0.8, ls="--", label=f"{angle} (truth)")
        _finish(ax[0, 0], f"{angle} (rad)")
        ax[1, 0].plot(t, L[u_key], color="tab:green", lw=0.8, label=u_label)
        _finish(ax[1, 0], u_label)
        ax[1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. {num}. {what} tracking and its control signal{suffix}")
        paths.append(_save(fig, out, FIGURES[num], dpi))

    if 2 in figures:
        fig, ax = _figure(2, 1)
        ax[0, 0].plot(t, -L["z_d"], color=_C_REF, lw=1.2, label="z_d (reference)")
        ax[0, 0].plot(t, -L["z"], color=_C_EST, lw=1.0, label="z (estimate)")
        if T["z"] is not None:
            ax[0, 0].plot(t, -T["z"], color=_C_TRUE, lw=0.8, ls="--", label="z (truth)")
        _finish(ax[0, 0], "altitude z, up (m)")
        ax[1, 0].plot(t, L["U1"], color="tab:green", lw=0.8, label="U1 thrust")
        _finish(ax[1, 0], "U1 (N)")
        ax[1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 2. Altitude tracking and its control signal{suffix}")
        paths.append(_save(fig, out, FIGURES[2], dpi))
    if 3 in figures:
        tracking(3, "pitch", "U3", "U3 pitch torque (N m)", "Pitch")
    if 4 in figures:
        tracking(4, "roll", "U2", "U2 roll torque (N m)", "Roll")
    if 5 in figures:
        fig, ax = _figure(2, 2, size=(9.0, 6.0))
        for i in range(4):
            a = ax[i // 2, i % 2]
            k = f"w{i + 1}"
            a.plot(t, L[k], color=_C_EST, lw=0.8, label=f"{k} commanded")
            if T[k] is not None:
                a.plot(t, np.abs(T[k]), color=_C_TRUE, lw=0.8, ls="--", label=f"{k} truth")
            a.set_title(f"rotor {i + 1}", fontsize="medium")
            _finish(a, "rotor speed (rad/s)")
            if i >= 2:
                a.set_xlabel("time (s)")
        fig.suptitle(f"Fig. 5. The four rotor speeds{suffix}")
        paths.append(_save(fig, out, FIGURES[5], dpi))
    if 6 in figures:
        fig, ax = _figure(1, 1, size=(8.0, 4.0))
        ax[0, 0].plot(t, L["s_z"], color=_C_EST, lw=0.8, label="S_z")
        ax[0, 0].axhline(0.0, color="k", lw=0.5)
        _finish(ax[0, 0], "S_z (m/s)")
        ax[0, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 6. Sliding surface for altitude tracking (error dynamics){suffix}")
        paths.append(_save(fig, out, FIGURES[6], dpi))
    if 7 in figures:
        fig, ax = _figure(2, 1)
        for a, k, lab in ((ax[0, 0], "s_pitch", "S_theta (pitch)"), (ax[1, 0], "s_roll", "S_phi (roll)")):
            a.plot(t, L[k], color=_C_EST, lw=0.8, label=lab)
            a.axhline(0.0, color="k", lw=0.5)
            _finish(a, f"{lab.split()[0]} (rad/s)")
        ax[1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 7. Sliding surfaces for pitch and roll tracking{suffix}")
        paths.append(_save(fig, out, FIGURES[7], dpi))

    m_true = _mass_truth(truth, t, true_mass)
    changes = [c for c in mass_change_times(truth) if t[0] <= c <= t[-1]]

    def mass_fig(num: int, what: str, zoom: bool) -> None:
        fig, ax = _figure(2, 1)
        a = ax[0, 0]
        a.plot(t, L["m_hat"], color=_C_EST, lw=1.0, label="m_hat (estimate)")
        if m_true is not None:
            a.plot(t, m_true, color=_C_TRUE, lw=1.0, ls="--", label="m (true)")
            a.fill_between(t, 0.98 * m_true, 1.02 * m_true, color="0.85", lw=0, label="true mass +-2 %")
        for c in changes:
            a.axvline(c, color="tab:orange", lw=0.8, ls=":")
        if zoom:
            ref = m_true if m_true is not None else L["m_hat"]
            lo, hi = float(np.nanmin(ref)), float(np.nanmax(ref))
            pad = 0.1 * max(hi, 1e-3)
            a.set_ylim(lo - pad, hi + pad)
        _finish(a, "mass (kg)")
        ax[1, 0].plot(t, L["s_z"], color="tab:green", lw=0.8, label="S_z")
        ax[1, 0].axhline(0.0, color="k", lw=0.5)
        _finish(ax[1, 0], "S_z (m/s)")
        ax[1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. {num}. {what}{suffix}")
        paths.append(_save(fig, out, FIGURES[num], dpi))

    if 8 in figures:
        mass_fig(8, "Mass estimation and its sliding surface", zoom=False)
    if 9 in figures:
        if changes:
            mass_fig(9, "Mass varying estimation and its sliding surface", zoom=True)
        else:
            mass_fig(9, "Mass estimation, zoomed (no mass change in this flight)", zoom=True)
    if 10 in figures:
        p = plot_observer_noise([(title or "flight", log, truth)], out / f"{FIGURES[10]}.png", dpi=dpi)
        paths.append(p)
    return paths


def plot_observer_noise(
    flights: Sequence[tuple[str, dict[str, np.ndarray], dict[str, np.ndarray] | None]],
    out_path: str | os.PathLike,
    *,
    dpi: int = 110,
) -> Path:
    """Fig. 10: the altitude super-twisting observer under sensor noise, one row per flight
    (e.g. two noise levels): barometric measurement vs observed altitude vs truth, and the
    observer error. ``out_path`` is a .png file or a directory (then ``fig10_altitude_observer.png``)."""
    out = Path(out_path)
    if out.suffix.lower() != ".png":
        out.mkdir(parents=True, exist_ok=True)
        out = out / f"{FIGURES[10]}.png"
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
    n = max(1, len(flights))
    fig, ax = _figure(n, 2, size=(11.0, 3.2 * n + 0.8), sharex=False)
    for row, (label, log, truth) in enumerate(flights):
        w = flight_window(log)
        t = np.asarray(log["t"], dtype=float)[w]
        h_obs = -np.asarray(log["z"], dtype=float)[w]
        h_meas = baro_relative(log, w)[w]
        zt = truth_at(truth, t, "z")
        a = ax[row, 0]
        a.plot(t, h_meas, color=_C_MEAS, lw=0.6, alpha=0.8, label="baro measurement")
        a.plot(t, h_obs, color=_C_EST, lw=1.0, label="observed")
        if zt is not None:
            a.plot(t, -zt, color=_C_TRUE, lw=0.8, ls="--", label="truth")
        a.set_title(label, fontsize="medium")
        _finish(a, "altitude z, up (m)")
        a.set_xlabel("time (s)")
        b = ax[row, 1]
        b.plot(t, np.asarray(log["alt_obs_err"], dtype=float)[w], color=_C_MEAS, lw=0.6,
               label="baro - observed (innovation)")
        if zt is not None:
            b.plot(t, h_obs - (-zt), color=_C_EST, lw=0.9, label="observed - truth")
        b.axhline(0.0, color="k", lw=0.5)
        b.set_title(f"{label}: observer error", fontsize="medium")
        _finish(b, "error (m)")
        b.set_xlabel("time (s)")
    fig.suptitle("Fig. 10. Altitude sliding-mode observer under sensor noise")
    fig.savefig(out, dpi=dpi)
    return out


# ------------------------------------------------------------------------------------------
# command line: `mavtool plot`
def add_arguments(ap: Any) -> None:
    ap.add_argument("log", nargs="?", help="flight log (.ulg), or a directory (its newest .ulg)")
    ap.add_argument("--truth", metavar="CSV", help="the simulator's ground-truth CSV (sim-bridge --log)")
    ap.add_argument("-o", "--out", metavar="DIR", default="figures", help="output directory (default: figures)")
    ap.add_argument("--mass", type=float, metavar="KG", help="true mass for Fig. 8/9 when there is no truth CSV")
    ap.add_argument("--observer", action="append", default=[], metavar="LABEL=LOG[,CSV]",
                    help="another flight for the Fig. 10 comparison (e.g. another noise level); repeatable")
    ap.add_argument("--title", help="text added to every figure title")
    ap.add_argument("--compare", action="append", default=[], metavar="LABEL=SOURCE",
                    help="overlay another flight on the same axes (repeatable): LABEL=LOG[,CSV], or with "
                         "--scenario LABEL=CONTROLLER[:NAME=VALUE,...] flown in-process (two controllers, two gain sets)")
    ap.add_argument("--scenario", metavar="FILE.toml",
                    help="fly each --compare in-process on this scenario (its setpoints, through the fc's stack)")
    ap.add_argument("--duration", type=float, metavar="S", help="in-process flights: seconds of the scenario flown")
    ap.add_argument("--figures", metavar="N,N", help="only these figures (e.g. 2,3,8; default all)")


def _parse_observer(spec: str) -> tuple[str, str, str | None]:
    label, sep, rest = spec.partition("=")
    if not sep:
        label, rest = Path(spec).stem, spec
    logp, _, csvp = rest.partition(",")
    return label, logp, (csvp or None)


def plot_command(log: str, out_dir: str = "figures", truth: str | None = None,
                 observer: Sequence[str] = (), true_mass: float | None = None,
                 title: str | None = None) -> list[Path]:
    """Load and plot; ``observer`` items are ``LABEL=LOG[,CSV]``. Raises ``LogError``."""
    from mavlink_tools.logs import LogError, latest_log, load_flight, load_truth_csv

    lp = Path(log)
    if lp.is_dir():
        lp = latest_log(lp)
    if not lp.exists():
        raise LogError(f"{lp}: no such file")
    data = load_flight(lp)
    if len(data["t"]) == 0:
        raise LogError(f"{lp}: no records in the log")
    tr = load_truth_csv(truth) if truth else None
    paths = plot_flight(data, tr, out_dir, true_mass=true_mass, title=title)
    if observer:
        flights = [(title or lp.stem, data, tr)]
        for spec in observer:
            label, o_log, o_csv = _parse_observer(spec)
            flights.append((label, load_flight(o_log), load_truth_csv(o_csv) if o_csv else None))
        p = plot_observer_noise(flights, Path(out_dir) / "fig10_altitude_observer_compare.png")
        paths.append(p)
    return paths


# ------------------------------------------------------------------------------------------
# overlays: two (or more) flights on the same axes of each figure
_C_FLIGHTS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink")


def plot_compare(
    flights: Sequence[tuple[str, dict[str, np.ndarray], dict[str, np.ndarray] | None]],
    out_dir: str | os.PathLike,
    *,
    figures: Sequence[int] = tuple(FIGURES),
    title: str | None = None,
    dpi: int = 110,
) -> list[Path]:
    """The paper's figures with every flight of ``flights`` ((label, log, truth) as plot_flight takes
    them: two controllers, two gain sets, ...) overlaid on the same axes, one colour per flight: the
    true value (the estimate when there is no truth) solid, the flight's own reference dashed.
    Files ``<figure stem>_compare.png`` in ``out_dir``; returns their paths (paper order)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if len(flights) < 1:
        raise ValueError("nothing to compare")
    data = []
    for label, log, truth in flights:
        if len(log.get("t", ())) == 0:
            raise ValueError(f"{label}: the flight log holds no records")
        w = flight_window(log)
        t = np.asarray(log["t"], dtype=float)[w]
        L = {k: np.asarray(v)[w] for k, v in log.items() if hasattr(v, "__len__") and len(v) == len(w)}
        if "flying" in L and L["flying"].any():
            idle = ~L["flying"].astype(bool)
            for k in ("x_d", "y_d", "z_d", "roll_d", "pitch_d", "yaw_d"):
                if k in L:
                    L[k] = np.where(idle, np.nan, L[k].astype(float))
        T = {k: truth_at(truth, t, k) for k in ("z", "roll", "pitch", "mass", "w1", "w2", "w3", "w4")}
        data.append((label, t, L, T, log, truth))
    suffix = f" - {title}" if title else ""
    paths: list[Path] = []

    def val(L, T, key):  # truth first (judged on it), else the estimate
        return T.get(key) if T.get(key) is not None else L[key]

    def panel(a, key_fn, ylabel, ref_fn=None):
        for i, (label, t, L, T, _, _) in enumerate(data):
            c = _C_FLIGHTS[i % len(_C_FLIGHTS)]
            y = key_fn(L, T)
            if y is not None:
                a.plot(t, y, color=c, lw=1.0, label=label)
            if ref_fn is not None:
                r = ref_fn(L, T)
                if r is not None:
                    a.plot(t, r, color=c, lw=0.9, ls="--", alpha=0.7, label=f"{label} reference")
        _finish(a, ylabel)

    def save(num: int, fig) -> None:
        paths.append(_save(fig, out, f"{FIGURES[num]}_compare", dpi))

    names = ", ".join(d[0] for d in data)
    if 2 in figures:
        fig, ax = _figure(2, 1)
        panel(ax[0, 0], lambda L, T: -val(L, T, "z"), "altitude z, up (m)", lambda L, T: -L["z_d"])
        panel(ax[1, 0], lambda L, T: L["U1"], "U1 (N)")
        ax[1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 2. Altitude tracking and its control signal: {names}{suffix}")
        save(2, fig)
    for num, angle, u_key, u_label in ((3, "pitch", "U3", "U3 pitch torque (N m)"),
                                       (4, "roll", "U2", "U2 roll torque (N m)")):
        if num in figures:
            fig, ax = _figure(2, 1)
            panel(ax[0, 0], lambda L, T, k=angle: val(L, T, k), f"{angle} (rad)", lambda L, T, k=angle: L[f"{k}_d"])
            panel(ax[1, 0], lambda L, T, k=u_key: L[k], u_label)
            ax[1, 0].set_xlabel("time (s)")
            fig.suptitle(f"Fig. {num}. {angle.capitalize()} tracking and its control signal: {names}{suffix}")
            save(num, fig)
    if 5 in figures:
        fig, ax = _figure(2, 2, size=(9.0, 6.0))
        for i in range(4):
            a = ax[i // 2, i % 2]
            k = f"w{i + 1}"
            panel(a, lambda L, T, k=k: np.abs(T[k]) if T.get(k) is not None else L[k], "rotor speed (rad/s)")
            a.set_title(f"rotor {i + 1}", fontsize="medium")
            if i >= 2:
                a.set_xlabel("time (s)")
        fig.suptitle(f"Fig. 5. The four rotor speeds: {names}{suffix}")
        save(5, fig)
    if 6 in figures:
        fig, ax = _figure(1, 1, size=(8.0, 4.0))
        panel(ax[0, 0], lambda L, T: L["s_z"], "S_z (m/s)")
        ax[0, 0].axhline(0.0, color="k", lw=0.5)
        ax[0, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 6. Sliding surface for altitude tracking: {names}{suffix}")
        save(6, fig)
    if 7 in figures:
        fig, ax = _figure(2, 1)
        for a, k, lab in ((ax[0, 0], "s_pitch", "S_theta (rad/s)"), (ax[1, 0], "s_roll", "S_phi (rad/s)")):
            panel(a, lambda L, T, k=k: L[k], lab)
            a.axhline(0.0, color="k", lw=0.5)
        ax[1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 7. Sliding surfaces for pitch and roll tracking: {names}{suffix}")
        save(7, fig)
    for num, zoom in ((8, False), (9, True)):
        if num in figures:
            fig, ax = _figure(2, 1)
            panel(ax[0, 0], lambda L, T: L["m_hat"], "mass (kg)")
            label, t, L, T, _, _ = data[0]
            if T.get("mass") is not None:
                ax[0, 0].plot(t, T["mass"], color="k", lw=1.0, ls=":", label="m (true)")
                ax[0, 0].legend(loc="best", fontsize="small")
                if zoom:
                    lo, hi = float(np.nanmin(T["mass"])), float(np.nanmax(T["mass"]))
                    ax[0, 0].set_ylim(lo - 0.1 * hi, hi + 0.1 * hi)
            panel(ax[1, 0], lambda L, T: L["s_z"], "S_z (m/s)")
            ax[1, 0].set_xlabel("time (s)")
            what = "Mass varying estimation" if zoom else "Mass estimation"
            fig.suptitle(f"Fig. {num}. {what} and its sliding surface: {names}{suffix}")
            save(num, fig)
    if 10 in figures:
        fig, ax = _figure(2, 1)
        panel(ax[0, 0], lambda L, T: (-L["z"] - (-T["z"])) if T.get("z") is not None else None,
              "observed - true altitude (m)")
        panel(ax[1, 0], lambda L, T: L["alt_obs_err"], "baro - observed (m)")
        ax[1, 0].set_xlabel("time (s)")
        fig.suptitle(f"Fig. 10. Altitude sliding-mode observer error: {names}{suffix}")
        save(10, fig)
    return paths


def _parse_figures(text: str | None) -> tuple[int, ...]:
    if not text:
        return tuple(FIGURES)
    try:
        nums = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"--figures: expected numbers like 2,3,8, got {text!r}") from None
    bad = [n for n in nums if n not in FIGURES]
    if bad:
        raise ValueError(f"--figures: no figure {bad[0]} (the paper's are {min(FIGURES)}..{max(FIGURES)})")
    return nums


def _inprocess_source(source: str) -> tuple[str, dict]:
    """``CONTROLLER[:NAME=VALUE,...]`` -> (controller, params), checked (ValueError naming it)."""
    from mavlink_tools.campaign.controllers import CONTROLLERS
    from mavlink_tools.campaign.spec import parse_param_assignments

    ctrl, _, rest = source.partition(":")
    if ctrl not in CONTROLLERS:
        raise ValueError(f"--compare {source!r}: unknown controller {ctrl!r} (known: {', '.join(CONTROLLERS)})")
    return ctrl, parse_param_assignments([x for x in rest.split(",") if x.strip()])


def _inprocess_flight(scenario: str, ctrl: str, params: dict, duration: float | None):
    """One in-process flight of ``scenario`` (its setpoints flown through the fc's own stack, as a
    campaign flies them). Returns (log, truth)."""
    import tomllib

    from mavlink_tools.campaign.flight import FlightSpec, fly

    p = Path(scenario)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"--scenario {p}: {exc}") from None
    dur = duration if duration is not None else float(data.get("duration", 30.0))
    data["duration"] = dur
    row = fly(FlightSpec(flight=0, controller=ctrl, seed=int(data.get("seed", 1)), scenario=data,
                         params=params, duration_s=dur, source=str(p)), keep_trace=True)
    tr = row["trace"]
    return tr.fc, tr.truth


def compare_command(log: str | None, compare: Sequence[str], out_dir: str = "figures", truth: str | None = None,
                    scenario: str | None = None, duration: float | None = None, figures: str | None = None,
                    title: str | None = None) -> list[Path]:
    """``mavtool plot [LOG] --compare LABEL=SOURCE ...``: with ``scenario`` each SOURCE is
    ``CONTROLLER[:NAME=VALUE,...]`` flown in-process on it, else ``LOG[,CSV]`` (a flight log and its
    truth CSV). ``log`` (optional with a scenario) is the first flight."""
    from mavlink_tools.logs import LogError, latest_log, load_flight, load_truth_csv

    flights = []
    if log:
        lp = Path(log)
        if lp.is_dir():
            lp = latest_log(lp)
        if not lp.exists():
            raise LogError(f"{lp}: no such file")
        flights.append((title or lp.stem, load_flight(lp), load_truth_csv(truth) if truth else None))
    items = []
    for item in compare:
        label, sep, src = item.partition("=")
        if not sep or ":" in label or "," in label:  # no label: that '=' is a parameter's
            src = item
            label = item if scenario else Path(item.split(",")[0]).stem
        items.append((label, _inprocess_source(src) if scenario else src))  # all checked before any flight
    if len(flights) + len(items) < 2:
        raise ValueError("--compare: give at least two flights (LOG plus one --compare, or two --compare)")
    figs = _parse_figures(figures)
    for label, src in items:
        if scenario:
            fc, tr = _inprocess_flight(scenario, src[0], src[1], duration)
            flights.append((label, fc, tr))
        else:
            logp, _, csvp = src.partition(",")
            flights.append((label, load_flight(logp), load_truth_csv(csvp) if csvp else None))
    return plot_compare(flights, out_dir, figures=figs, title=title)


def run(ns: Any) -> int:
    import sys

    from mavlink_tools.logs import LogError

    try:
        if ns.compare:
            paths = compare_command(ns.log, ns.compare, ns.out, ns.truth, ns.scenario, ns.duration, ns.figures,
                                    ns.title)
        elif not ns.log:
            raise ValueError("give a flight log (or --compare flights)")
        else:
            paths = plot_command(ns.log, ns.out, ns.truth, ns.observer, ns.mass, ns.title)
    except (LogError, ValueError) as exc:
        print(f"mavtool plot: {exc}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="mavtool plot", description="The paper's Fig. 2-10 from a flight log "
                                 "(or several flights overlaid: --compare).")
    add_arguments(ap)
    ns = ap.parse_args(argv)
    if not ns.log and not ns.compare:
        ap.error("the following arguments are required: log (or --compare flights)")
    return run(ns)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
