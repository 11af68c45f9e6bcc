"""Campaign units: SPEC.toml parsing (errors name the key), sampling and seeds, the verdict, the
flight seam (light and full recording agree), trace export, tune's score, the light `mavtool`
import. No Dask here (tests/test_campaign_dask.py runs the clusters)."""
from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mavlink_tools.campaign import tomlw
from mavlink_tools.campaign.flight import Envelope, FlightSpec, fly, judge, set_path
from mavlink_tools.campaign.runner import batch_size
from mavlink_tools.campaign.spec import SpecError, load_spec, parse_param_assignments
from mavlink_tools.campaign.tune import score

ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = """
[campaign]
flights = 4
seed = 3
duration = 5.0
controllers = ["asmc", "pid"]
"""


# -- parsing ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("extra, needle", [
    ('[campaing]\nx = 1\n', "campaing: unknown key"),
    ('[sample]\n"vehicle.mass" = {uniform = [0.8, 0.3]}\n', 'sample."vehicle.mass".uniform: low 0.8 > high 0.3'),
    ('[sample]\n"vehicle.mass" = {uniforn = [0.3, 0.8]}\n', 'sample."vehicle.mass".uniforn: unknown key'),
    ('[sample]\n"noise.accel" = {normal = [0, -1]}\n', 'sample."noise.accel".normal: sd must be >= 0'),
    ('[sample]\n"noise.accel" = {choice = []}\n', 'sample."noise.accel".choice: expected a non-empty list'),
    ('[sample]\n"environment.wind" = {normal = [0, 1], shape = [3, 2]}\n', 'sample."environment.wind".shape'),
    ('[sample]\n"seed" = {uniform = [1, 2]}\n', 'sample."seed": cannot be sampled'),
    ('[sample]\n"fc.param.NOPE" = {uniform = [1, 2]}\n', "unknown fc parameter 'NOPE'"),
    ('[sample]\n"fc.param.FC_CTRL" = {choice = [0, 1]}\n', 'sample."fc.param.FC_CTRL": cannot be sampled'),
    ('[sample]\n"fc.airframe.mas" = {uniform = [0.4, 0.5]}\n', "unknown airframe key 'mas'"),
    ('[fc.param]\nASMC_GAMMA = 9.0\n', "ASMC_GAMMA"),
    ('[scenario.noise]\nacel = 0.1\n', "noise.acel: unknown key"),
])
def test_spec_errors_name_the_key(tmp_path, extra, needle):
    with pytest.raises(SpecError) as e:
        load_spec(write(tmp_path, BASE + extra))
    assert needle in str(e.value), str(e.value)
    assert str(tmp_path) in str(e.value)


def test_unknown_controller_and_profile(tmp_path):
    with pytest.raises(SpecError, match=r"campaign.controllers: unknown controller 'px4_htee' \(known: asmc, asmc_paper, pid, px4_hte\)"):
        load_spec(write(tmp_path, BASE.replace('["asmc", "pid"]', '["asmc", "px4_htee"]')))
    with pytest.raises(SpecError, match=r"campaign.profile: no bundled scenario 'nope' \(known: .*paper_tracking"):
        load_spec(write(tmp_path, BASE + 'profile = "nope"\n'))


def test_sampled_values_get_the_scenario_checks(tmp_path):
    """A normal draw below zero is refused by the scenario's own check, naming key and flight,
    before anything is flown; so is an event index the scenario does not have."""
    spec = load_spec(write(tmp_path, BASE + '[sample]\n"vehicle.mass" = {normal = [0.1, 1.0]}\n'))
    with pytest.raises(SpecError) as e:
        spec.plan()
    assert "[sample] flight" in str(e.value) and "vehicle.mass: must be > 0" in str(e.value)
    with pytest.raises(SpecError, match=r'sample."event\[0\].efficiency": event\[0\]: the scenario has 0 event'):
        load_spec(write(tmp_path, BASE + '[sample]\n"event[0].efficiency" = {uniform = [0.5, 1.0]}\n'))
    spec = load_spec(write(tmp_path, BASE + '[sample]\n"fc.param.ASMC_GAMMA" = {uniform = [1.5, 3.0]}\n'))
    with pytest.raises(SpecError, match=r"fc.param.ASMC_GAMMA: .* outside \[0, 2\]"):
        spec.plan()


def test_sampling_is_deterministic_and_keyed(tmp_path):
    a = load_spec(write(tmp_path, BASE + '[sample]\n"vehicle.mass" = {uniform = [0.3, 0.8]}\n'
                        '"environment.wind" = {normal = [0, 2], shape = [3]}\n', "a.toml"))
    sa = a.samples()
    assert [s.values for s in sa] == [s.values for s in a.samples()]  # same spec, same values
    assert all(0.3 <= s.values["vehicle.mass"] <= 0.8 for s in sa)
    assert all(len(s.values["environment.wind"]) == 3 for s in sa)
    assert len({s.seed for s in sa}) == len(sa)
    assert a.sample_columns() == ["vehicle.mass", "environment.wind[0]", "environment.wind[1]", "environment.wind[2]"]
    # another key and more flights: the existing keys' values and flights are unchanged
    b = load_spec(write(tmp_path, BASE.replace("flights = 4", "flights = 6") + '[sample]\n'
                        '"noise.gyro" = {uniform = [0, 0.01]}\n"vehicle.mass" = {uniform = [0.3, 0.8]}\n'
                        '"environment.wind" = {normal = [0, 2], shape = [3]}\n', "b.toml"))
    sb = b.samples()
    assert len(sb) == 6
    for x, y in zip(sa, sb):
        assert x.seed == y.seed and x.values["vehicle.mass"] == y.values["vehicle.mass"]
        assert x.values["environment.wind"] == y.values["environment.wind"]
    # a different campaign seed gives other values
    c = load_spec(write(tmp_path, BASE.replace("seed = 3", "seed = 4") + '[sample]\n'
                        '"vehicle.mass" = {uniform = [0.3, 0.8]}\n', "c2.toml"))
    assert [s.values["vehicle.mass"] for s in c.samples()] != [s.values["vehicle.mass"] for s in sa]


def test_grid_is_a_full_factorial(tmp_path):
    spec = load_spec(write(tmp_path, BASE.replace("flights = 4", "flights = 2") + '[sample]\n'
                           '"vehicle.mass" = {grid = [0.4, 0.5, 0.6]}\n"noise.accel" = {grid = [0.0, 0.1]}\n'
                           '"noise.gyro" = {choice = [0.0, 0.002]}\n'))
    ss = spec.samples()
    assert spec.n_samples == len(ss) == 3 * 2 * 2
    pairs = [(s.values["vehicle.mass"], s.values["noise.accel"]) for s in ss]
    assert sorted(set(pairs)) == [(m, a) for m in (0.4, 0.5, 0.6) for a in (0.0, 0.1)]
    assert all(pairs.count(p) == 2 for p in set(pairs))  # `flights` samples per grid point
    assert [s.flight for s in ss] == list(range(12))
    plan = spec.plan()
    assert len(plan) == 24 and [(f.flight, f.controller) for f in plan[:3]] == [(0, "asmc"), (0, "pid"), (1, "asmc")]
    assert plan[0].seed == plan[1].seed and plan[0].scenario == plan[1].scenario  # same sample and seed


def test_flight_spec_routes_keys(tmp_path):
    spec = load_spec(write(tmp_path, BASE + '[scenario.noise]\ngyro = 0.003\n'
                           '[[scenario.event]]\nt = 3.0\nmotor = 2\nefficiency = 0.9\n'
                           '[fc.param]\nASMC_Z_K = 6.0\n[sample]\n'
                           '"event[0].efficiency" = {uniform = [0.7, 0.8]}\n'
                           '"fc.airframe.Ixx" = {uniform = [3e-3, 4e-3]}\n'
                           '"fc.param.ASMC_GAMMA" = {choice = [0.1, 0.2]}\n'))
    fs = spec.plan()[0]
    assert 0.7 <= fs.scenario["event"][0]["efficiency"] <= 0.8 and fs.scenario["noise"]["gyro"] == 0.003
    assert 3e-3 <= fs.airframe["Ixx"] <= 4e-3
    assert fs.params["ASMC_Z_K"] == 6.0 and fs.params["ASMC_GAMMA"] in (0.1, 0.2)
    assert fs.scenario["seed"] == fs.seed and fs.scenario["duration"] == 5.0
    assert fs.scenario["fc"]["mass_guess"] == 0.34  # from the paper_tracking profile


def test_set_path_and_toml_round_trip():
    d = {"event": [{"t": 1.0, "mass": 0.5}]}
    set_path(d, "vehicle.mass", 0.1 + 0.2)
    set_path(d, "event[0].mass", 1 / 3)
    set_path(d, "environment.wind", [0.1, -2.5e-7, 3.0])
    with pytest.raises(ValueError, match=r"event\[1\]"):
        set_path(d, "event[1].t", 2.0)
    back = tomllib.loads(tomlw.dumps(d, header="x"))
    assert back == d  # floats exactly (repr)


def test_param_assignments():
    assert parse_param_assignments(["ASMC_GAMMA=0.1", "MPC_Z_P=2"]) == {"ASMC_GAMMA": 0.1, "MPC_Z_P": 2.0}
    for bad, needle in (("ASMC_GAMMA", "expected NAME=VALUE"), ("ASMC_GAMMA=x", "not a number"),
                        ("NOPE=1", "unknown parameter"), ("ASMC_GAMMA=5", "outside")):
        with pytest.raises(ValueError, match=needle):
            parse_param_assignments([bad])


# -- the verdict, batches, tune's score -----------------------------------------------------------
def _truth(n=100, z_end=0.0, vz_touch=0.3, roll=0.0):
    t = np.arange(n) * 0.01
    z = np.linspace(-1.0, 0.0, n)
    z[-1] = z_end
    vz = np.full(n, vz_touch)
    return {"t": t, "x": np.zeros(n), "y": np.zeros(n), "z": z, "vz": vz, "roll": np.full(n, roll),
            "pitch": np.zeros(n), "mass": np.full(n, 0.486)}


def _fc(n=100, flying=True, xoff=0.0):
    t = np.arange(n) * 0.01
    return {"t": t, "flying": np.full(n, 1 if flying else 0, dtype=np.uint8), "x_d": np.full(n, xoff),
            "y_d": np.zeros(n), "z_d": np.linspace(-1.0, 0.0, n)}


def test_judge():
    env = Envelope()
    ok = judge(_fc(), _truth(), env, 100, "", [], True, True)
    assert ok["success"] and ok["failure"] == "" and ok["impact_m_s"] == 0.3
    assert judge(_fc(), _truth(roll=math.radians(70)), env, 100, "", [], True, True)["failure"] == "crash:flip"
    assert judge(_fc(), _truth(vz_touch=2.0), env, 100, "", [], True, True)["failure"] == "crash:impact"
    assert judge(_fc(xoff=3.0), _truth(), env, 100, "", [], True, True)["failure"] == "envelope:xy"
    r = judge(_fc(), _truth(), env, 100, "", ["mass_pinned"], True, True)
    assert not r["success"] and r["failure"] == "failsafe:mass_pinned" and r["failsafe_names"] == "mass_pinned"
    assert judge(_fc(flying=False), _truth(), env, 100, "", [], False, False)["failure"] == "no_takeoff"
    assert judge(_fc(), _truth(), env, 100, "", [], True, False)["failure"] == "no_landing"


def test_batch_size():
    assert batch_size(3000, 12500, 2) == 8  # MAX_PARTS bounds the number of files
    assert batch_size(8, 12500, 2) == 1  # few flights: every worker gets several tasks
    assert batch_size(10_000, 50, 2) > 1  # tiny flights: batched against the per-task overhead
    assert batch_size(100, 12500, 2, forced=7) == 7


def test_tune_score():
    rows = [{"success": True, "m": float(i)} for i in range(20)]
    obj, p95, ok = score(rows, "m")
    assert ok == 1.0 and obj == p95 == pytest.approx(np.percentile(np.arange(20.0), 95))
    rows[0] = {"success": False, "m": 0.0}
    rows[1] = {"success": False, "m": None}
    obj, p95, ok = score(rows, "m")
    assert p95 == math.inf and obj == pytest.approx(1e6 * 0.1) and ok == pytest.approx(0.9)


# -- flights ---------------------------------------------------------------------------------------
def _spec(controller="asmc", duration=6.5, **kw) -> FlightSpec:
    data = tomllib.loads((ROOT / "scenarios" / "paper_tracking.toml").read_text())
    data["duration"] = duration
    return FlightSpec(flight=0, controller=controller, seed=1, scenario=data, duration_s=duration, **kw)


def test_fly_light_and_full_recording_agree_and_export(tmp_path):
    """The light recorder the campaign uses gives the very metrics and verdict of the full trace;
    the full trace exports as CSV (and as a DataFrame with pandas)."""
    light = fly(_spec())
    full = fly(_spec(), keep_trace=True)
    tr = full.pop("trace")
    for k in light:
        if k != "wall_s":
            assert light[k] == full[k], k
    assert light["success"] and light["failure"] == "" and light["alt_rmse_m"] is not None
    assert light["t_takeoff_s"] == pytest.approx(1.0, abs=0.05)
    p = tr.to_csv(tmp_path / "t.csv")
    head = p.read_text().splitlines()[0].split(",")
    assert head[0] == "t" and "z_d" in head and "true_z" in head and "m_hat" in head
    assert len(p.read_text().splitlines()) == light["steps"] + 1
    pd = pytest.importorskip("pandas")
    df = tr.to_dataframe()
    assert isinstance(df, pd.DataFrame) and len(df) == light["steps"]
    assert float(df["true_z"].min()) < -0.9  # it flew


@pytest.mark.parametrize("name", ["asmc", "asmc_paper", "pid", "px4_hte"])
def test_every_bench_controller_flies_as_the_bench_flies_it(name):
    """SPEC's campaign controllers are the bench's: the parameters a flight gets are fc.control's
    preset plus the bench's tuning (bench/tuning.py), and each flies the profile."""
    from bench.tuning import TUNING
    from fc.control import controller_params
    from mavlink_tools.campaign.flight import build

    _sc, _v, params = build(_spec(name))
    assert params == {**controller_params(name), **TUNING.get(name, {})}
    r = fly(_spec(name, duration=4.0))
    assert r["success"], r
    assert (r["mass_err_pct"] is None) == (name == "pid")  # a mass (hover thrust) estimate except the plain PID


def test_fly_failure_is_judged_not_raised():
    """A vehicle too heavy for its motors ends as a failed flight with a reason, not an exception."""
    sp = _spec("pid", duration=5.0)
    sp.scenario.setdefault("vehicle", {})["mass"] = 1.2  # thrust_max 9.5 N < 11.8 N weight
    r = fly(sp)
    assert r["success"] is False and r["failure"], r


def test_mavtool_import_stays_light():
    code = ("import sys, mavlink_tools.cli; heavy = [m for m in sys.modules if m.split('.')[0] in "
            "('dask', 'distributed', 'optuna', 'pyarrow', 'pandas', 'numpy', 'matplotlib') or m.startswith("
            "('fc.estimation', 'fc.control', 'fc.commander', 'mavlink_tools.campaign'))]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
    # and `mavtool campaign --help` answers without Dask, Optuna or the fc's control code either
    code = ("import sys\nfrom mavlink_tools.campaign import cli\ntry:\n    cli.main(['--help'])\nexcept SystemExit:\n"
            "    pass\nprint([m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed', 'optuna', "
            "'pyarrow') or m.startswith(('fc.control', 'fc.commander'))])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr


def test_cli_bad_spec_is_one_line(tmp_path):
    p = write(tmp_path, BASE + '[sample]\n"vehicle.mass" = {uniform = [0.8, 0.3]}\n')
    out = subprocess.run([sys.executable, "-m", "mavlink_tools.cli", "campaign", "run", str(p), "-o",
                          str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and 'sample."vehicle.mass".uniform' in lines[0], out.stderr
    assert not (tmp_path / "o").exists()  # nothing written


def test_plot_compare_two_gain_sets(tmp_path, capsys):
    """`mavtool plot --compare`: two gain sets of the ASMC flown in-process on the same axes."""
    from mavlink_tools import plot

    rc = plot.main(["--scenario", str(ROOT / "scenarios" / "paper_tracking.toml"), "--duration", "4",
                    "--compare", "asmc", "--compare", "soft=asmc:ASMC_Z_K=2,ASMC_Z_LAM=0.8", "--figures", "2",
                    "-o", str(tmp_path)])
    png = tmp_path / "fig02_altitude_compare.png"
    assert rc == 0 and png.exists() and png.stat().st_size > 10_000
    assert capsys.readouterr().out.strip() == str(png)
    assert plot.main(["--scenario", "x.toml", "--compare", "asmc", "--compare", "nope", "-o", str(tmp_path)]) == 1
    assert "unknown controller 'nope'" in capsys.readouterr().err  # refused before anything flew


def test_bench_param_option_is_checked():
    out = subprocess.run([sys.executable, "-m", "bench", "--param", "ASMC_GAMMA=9"], capture_output=True,
                         text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 2 and "ASMC_GAMMA" in out.stderr and "outside" in out.stderr  # before any flight


@pytest.mark.parametrize("flight", [72, 94, 499])
def test_the_paper_robustness_flights_the_asmc_crashed_fly(flight):
    """The three ASMC crashes of campaigns/paper_robustness.toml (docs/CAMPAIGNS.md), replayed bit
    for bit, judged on ground truth: 72 and 499 (true mass 66-92 % above the 0.34 kg guess) came from the
    identifier's diagonal prior at lift-off (F_hat and then m_hat ran to their bounds), 94 from a
    still refinement that accel noise of 0.29 m/s^2 ended after 0.3 s (an accel bias the altitude
    observer could not absorb). Now each flies, takes off within 5 % and learns the mass within 3 %."""
    from mavlink_tools.campaign.api import flight_spec_of

    spec = load_spec(str(ROOT / "campaigns" / "paper_robustness.toml"))
    row = fly(flight_spec_of(spec, flight, "asmc"))
    assert row["success"], (row["failure"], row["failsafe_names"])
    assert abs(row["takeoff_overshoot_pct"]) < 5.0 and row["mass_err_pct"] < 3.0, row
