"""`mavtool campaign` end to end on real Dask clusters: the embedded LocalCluster (one of 2
workers shared by the in-process tests, a 1-worker one, and the CLI's own), a real `dask scheduler`
+ two `dask worker` processes on 127.0.0.1 (free ports, stopped by PID, also on failure), a worker
killed mid-run, an interrupted `mavtool campaign run` resumed, and `tune`.

Every campaign here is the same small spec (3 samples x 2 controllers, 6.5 s flights without the
landing, which tests/test_campaign.py flies), so each run is compared with one reference: the same
SPEC.toml must give the same rows, to the last digit.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from conftest import ROOT, free_port

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("distributed")

SPEC = """
[campaign]
flights = 3
seed = 11
duration = 6.5
profile = "paper_tracking"
controllers = ["asmc", "pid"]
batch = 1
land = false

[sample]
"vehicle.mass" = {uniform = [0.40, 0.60]}
"noise.accel" = {choice = [0.0, 0.05]}
"fc.airframe.Ixx" = {uniform = [3.5e-3, 4.2e-3]}

[report]
map = ["vehicle.mass", "noise.accel"]
bins = 3
worst = 1
"""
METRICS = ("alt_rmse_m", "att_rmse_deg", "xy_offset_m", "xy_max_m", "tilt_max_deg", "tilt_recover_s", "settle_s",
           "takeoff_overshoot_pct", "dip_m", "mass_t2pct_takeoff_s", "mass_t2pct_change_s", "mass_err_pct",
           "mass_err_force_pct", "u1_tv", "failsafes")  # bench.metrics.KEYS, written out: SPEC's columns
COLUMNS = ["vehicle.mass", "noise.accel", "fc.airframe.Ixx", "flight", "seed", "controller", *METRICS, "success"]


def campaign(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavlink_tools.cli", "campaign", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout)


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "tiny.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def cluster2():
    """An embedded LocalCluster of 2 worker processes, shared by this module's in-process runs."""
    from mavlink_tools.campaign.runner import Cluster

    with Cluster(workers=2) as cl:
        yield cl


@pytest.fixture(scope="module")
def reference(spec_file, tmp_path_factory, cluster2) -> Path:
    """The embedded run on 2 workers (with report): what every other run must reproduce."""
    from mavlink_tools.campaign.api import run_campaign
    from mavlink_tools.campaign.spec import load_spec

    out = tmp_path_factory.mktemp("ref")
    res = run_campaign(load_spec(spec_file), out, cluster=cluster2, progress=False, say=lambda s: None)
    assert res["complete"] and res["info"].errors == 0
    return out


def table(out: Path):
    return pq.read_table(out / "results.parquet")


def test_embedded_campaign_outputs(reference, spec_file):
    t = table(reference)
    assert t.column_names == COLUMNS  # SPEC's columns, exactly
    rows = t.to_pylist()
    assert [(r["flight"], r["controller"]) for r in rows] == [(f, c) for f in range(3) for c in ("asmc", "pid")]
    for f in range(3):  # every controller on the same sample and seed
        a, b = rows[2 * f], rows[2 * f + 1]
        assert a["seed"] == b["seed"] and a["vehicle.mass"] == b["vehicle.mass"] and a["noise.accel"] == b["noise.accel"]
    assert all(r["success"] for r in rows), rows
    assert all(r["alt_rmse_m"] is not None for r in rows)
    # the ASMC learns the sampled mass (guess 0.34 kg against 0.40-0.60 kg); the plain PID, with
    # the same guess as its hover feed-forward and only its integrator, is still catching up
    assert all(r["alt_rmse_m"] < 0.05 for r in rows if r["controller"] == "asmc"), rows
    assert all(r["mass_err_pct"] is None for r in rows if r["controller"] == "pid")  # no mass estimate
    summ = json.loads((reference / "summary.json").read_text())
    assert set(summ) == {"controllers"} and set(summ["controllers"]) == {"asmc", "pid"}
    for _c, s in summ["controllers"].items():
        assert set(s) == {"flights", "success_rate", "metrics"} and s["flights"] == 3 and s["success_rate"] == 1.0
        assert set(s["metrics"]) == set(METRICS)
        for m in METRICS:
            assert set(s["metrics"][m]) == {"p50", "p95", "max"}
        p = s["metrics"]["alt_rmse_m"]
        assert p["p50"] <= p["p95"] <= p["max"]
    page = (reference / "report.html").read_text()
    assert "asmc" in page and "pid" in page and page.count("data:image/png;base64,") >= 2
    assert "Robustness maps" in page and "sim-bridge --scenario" in page and "fc --sitl" in page
    # the worst flights' replay files: the exact sampled scenario, airframe and parameters
    reps = sorted((reference / "replay").glob("flight-*"))
    assert reps
    from fc.airframe import load_airframe
    from sim_bridge.scenario import load_scenario

    d = reps[0]
    f = int(d.name.split("-")[1])
    row = next(r for r in rows if r["flight"] == f)
    sc = load_scenario(d / "scenario.toml")
    assert sc.vehicle.mass == row["vehicle.mass"] and sc.seed == row["seed"] and sc.noise.accel == row["noise.accel"]
    assert load_airframe(d / "airframe.toml").Ixx == row["fc.airframe.Ixx"]
    params = tomllib.loads(next(d.glob("*.params.toml")).read_text())
    assert params["ASMC_M0"] == 0.34 and params["FC_CTRL"] in (0, 1)
    info = json.loads((reference / "campaign.json").read_text())
    assert info["complete"] and info["ran"] == 6 and info["workers"] == 2 and info["tasks"] == 6


def test_same_results_on_1_and_2_workers(reference, spec_file, tmp_path):
    from mavlink_tools.campaign.api import run_campaign
    from mavlink_tools.campaign.spec import load_spec

    res = run_campaign(load_spec(spec_file), tmp_path, workers=1, progress=False, say=lambda s: None, report=False)
    assert res["info"].workers == 1 and res["info"].ran == 6
    assert table(tmp_path).equals(table(reference))  # every value, to the last digit
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads((reference / "summary.json").read_text())


def test_resume_after_interrupt(reference, spec_file, tmp_path, procs, cluster2):
    """`mavtool campaign run` (the CLI, embedded cluster) interrupted by SIGINT, then run again."""
    p = procs("campaign", "mavlink_tools.cli", "campaign", "run", str(spec_file), "--workers", "1", "--no-report",
              "-o", str(tmp_path))
    parts = tmp_path / "parts"
    end = time.monotonic() + 120
    while len(list(parts.glob("part-*.parquet"))) < 2 and p.alive() and time.monotonic() < end:
        time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    assert p.wait(60) == 130, p.describe()
    assert "interrupted" in p.err() and "run the same command again" in p.err()
    first = {q.name: q.read_bytes() for q in parts.glob("part-*.parquet")}
    assert 2 <= len(first) < 6, "the run was not interrupted mid-way"
    done = sum(pq.read_metadata(parts / n).num_rows for n in first)
    from mavlink_tools.campaign.api import run_campaign
    from mavlink_tools.campaign.spec import load_spec

    said: list[str] = []
    res = run_campaign(load_spec(spec_file), tmp_path, cluster=cluster2, progress=False, say=said.append,
                       report=False)
    assert res["complete"] and any(f"resuming: {done} of 6 flights already done" in x for x in said), said
    assert json.loads((tmp_path / "campaign.json").read_text())["ran"] == 6 - done  # nothing flown twice
    for name, data in first.items():
        assert (parts / name).read_bytes() == data  # the interrupted run's results kept as they were
    assert table(tmp_path).equals(table(reference))


# -- a real Dask cluster ---------------------------------------------------------------------------
@pytest.fixture
def dask_cluster(procs):
    """A `dask scheduler` and two `dask worker` processes (no nanny: each worker is one PID) on free
    127.0.0.1 ports; the procs fixture stops them by PID at teardown."""
    port = free_port(__import__("socket").SOCK_STREAM)
    addr = f"tcp://127.0.0.1:{port}"
    env = {"PYTHONPATH": str(ROOT)}
    procs("dask-scheduler", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
          env=env)
    workers = [procs(f"dask-worker-{i}", "dask", "worker", addr, "--nthreads", "1", "--no-nanny",
                     "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}", env=env) for i in (1, 2)]
    from distributed import Client

    end = time.monotonic() + 60
    client = None
    while time.monotonic() < end:
        try:
            client = client or Client(addr, timeout="2s", set_as_default=False)
            if len(client.scheduler_info(n_workers=-1)["workers"]) == 2:
                break
        except OSError:
            pass
        time.sleep(0.2)
    else:
        pytest.fail("the dask cluster did not come up:\n" + "\n".join(p.describe() for p in procs.started))
    client.close()
    return addr, workers


def test_external_scheduler_same_metrics(reference, spec_file, tmp_path, dask_cluster):
    addr, workers = dask_cluster
    r = campaign("run", str(spec_file), "--scheduler", addr, "--no-report", "-o", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert addr in r.stdout
    assert table(tmp_path).equals(table(reference))
    pids = set(pq.read_table(tmp_path / "flights.parquet").column("worker").to_pylist())
    assert pids <= {w.pid for w in workers} and pids  # flown by those worker processes


def test_worker_killed_mid_run_loses_no_flight(reference, spec_file, tmp_path, dask_cluster, procs):
    addr, workers = dask_cluster
    p = procs("campaign", "mavlink_tools.cli", "campaign", "run", str(spec_file), "--scheduler", addr,
              "--no-report", "-o", str(tmp_path))
    parts = tmp_path / "parts"
    end = time.monotonic() + 120
    while not list(parts.glob("part-*.parquet")) and p.alive() and time.monotonic() < end:
        time.sleep(0.01)
    workers[0].send_signal(signal.SIGKILL)  # mid-run: the other worker must fly what it held
    assert p.wait(120) == 0, p.describe()
    t = table(tmp_path)
    assert t.num_rows == 6 and t.equals(table(reference))
    pids = set(pq.read_table(tmp_path / "flights.parquet").column("worker").to_pylist())
    assert workers[1].pid in pids


def test_tune_writes_loadable_best_params(spec_file, tmp_path, cluster2):
    from mavlink_tools.campaign.spec import load_spec
    from mavlink_tools.campaign.tune import tune

    said: list[str] = []
    res = tune(load_spec(spec_file), tmp_path, 2, "alt_rmse_m", "asmc", progress=False, say=said.append,
               cluster=cluster2)
    best = tomllib.loads((tmp_path / "best_params.toml").read_text())  # flat NAME = value (fc --param-file)
    from fc.registry import default_store
    from mavlink_tools.campaign.controllers import CONTROLLERS

    store = default_store()
    assert set(best) == {"FC_CTRL", *CONTROLLERS["asmc"].tune} and best["FC_CTRL"] == 0
    for k, v in best.items():
        assert store.check(k, v) == v
    saved = json.loads((tmp_path / "tune.json").read_text())
    assert saved == json.loads(json.dumps(res)) and len(res["trials"]) == 2 and res["trials"][0]["defaults"]
    assert res["before"]["p95"] is not None and res["best"]["p95"] <= res["before"]["p95"]
    assert res["table"][0] == ("parameter", "default", "best") and res["table"][-2][0] == "p95 alt_rmse_m"
    assert any(s.startswith("trial 1:") for s in said)
    bad = campaign("tune", str(spec_file), "--trials", "1", "--metric", "alt_rmse", "-o", str(tmp_path / "x"))
    assert bad.returncode == 2 and "unknown metric 'alt_rmse'" in bad.stderr
