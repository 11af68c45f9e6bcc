"""`mavtool campaign tune`: Optuna over one controller's parameters, each trial a campaign.

- The search space: the controller table's ``tune`` parameters (or ``[tune] params``), each over its
  range in the parameter registry (``fc.params``; ``[tune] range`` may narrow it, never widen it);
  log-uniform where the range is positive and spans 20x or more, uniform otherwise.
- A trial flies the spec's every sample with that controller and the trial's parameters (on top of
  the spec's fixed and sampled ones) on the same Dask cluster, and scores the p95 of the metric over
  the flights; a failed flight, or one without the metric, counts as +inf. When more than 5 % fail
  the p95 is infinite and the score is ``1e6 x`` that fraction instead (fewer failures first).
- Trial 0 is the registry defaults (the "before" of the table). TPE is seeded by ``[campaign] seed``.
  Trials are kept in DIR/tune.db (SQLite): an interrupted tuning resumes.
- Output: DIR/best_params.toml (a flat NAME = value table, loadable with ``fc --param-file``) and
  DIR/tune.json (every trial), and the before/after table on stdout.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from mavlink_tools.campaign.spec import CampaignSpec, SpecError

FAIL_SCORE = 1e6


def search_space(spec: CampaignSpec, controller: str) -> dict[str, tuple[float, float, bool, float]]:
    """NAME -> (low, high, log, default) from the registry; SpecError naming the bad key."""
    from fc.registry import default_store
    from mavlink_tools.campaign.controllers import CONTROLLERS

    if controller not in CONTROLLERS:
        raise SpecError(f"--controller: unknown controller {controller!r} (known: {', '.join(CONTROLLERS)})")
    names = spec.tune.params or CONTROLLERS[controller].tune
    store = default_store()
    sampled = {d.name for d in spec.dists if d.target == "param"}
    out = {}
    for n in names:
        if n not in store:
            raise SpecError(f"tune.params: unknown fc parameter {n!r}")
        if n == "FC_CTRL":
            raise SpecError("tune.params: FC_CTRL selects the controller (use --controller)")
        if n in sampled:
            raise SpecError(f"tune.params: {n} is also sampled (sample.\"fc.param.{n}\"): tune it or sample it")
        d = store.definition(n)
        lo, hi = spec.tune.ranges.get(n, (d.min, d.max))
        if lo < d.min or hi > d.max:
            raise SpecError(f"tune.range.{n}: [{lo:g}, {hi:g}] outside the registry's [{d.min:g}, {d.max:g}]")
        out[n] = (float(lo), float(hi), lo > 0 and hi / lo >= 20.0, float(d.default))
    for n in spec.tune.ranges:
        if n not in out:
            raise SpecError(f"tune.range.{n}: not a tuned parameter (tuned: {', '.join(out)})")
    return out


def score(rows: list[dict], metric: str) -> tuple[float, float, float]:
    """(objective, p95 with failures as +inf, success rate) of one trial's rows."""
    import numpy as np

    vals = [float(r[metric]) if r.get("success") and r.get(metric) is not None else math.inf for r in rows]
    if not vals:
        return math.inf, math.inf, 0.0
    ok = sum(1 for r in rows if r.get("success")) / len(rows)
    v = np.sort(np.asarray(vals))
    k = 0.95 * (len(v) - 1)  # numpy's linear percentile, written out so that +inf stays +inf
    lo, hi = int(math.floor(k)), int(math.ceil(k))
    p95 = float(v[lo]) if lo == hi or v[hi] == v[lo] else (
        math.inf if not math.isfinite(v[hi]) else float(v[lo] + (v[hi] - v[lo]) * (k - lo)))
    bad = sum(1 for x in vals if not math.isfinite(x)) / len(vals)  # failed or without the metric
    return (p95 if math.isfinite(p95) else FAIL_SCORE * bad), p95, ok


def tune(spec: CampaignSpec, out_dir: Path | str, trials: int, metric: str, controller: str = "asmc",
         scheduler: str | None = None, workers: int | None = None, progress: bool | None = None,
         say=print, cluster=None) -> dict:
    """Run the tuning (``cluster``: an open runner.Cluster to use instead of starting one)."""
    from contextlib import nullcontext

    import optuna

    from mavlink_tools.campaign import tomlw
    from mavlink_tools.campaign.api import check_metric
    from mavlink_tools.campaign.flight import metric_names
    from mavlink_tools.campaign.runner import LAND_EST_S, Cluster, Progress, RunInfo, batch_size, run_flights

    out = Path(out_dir)
    metrics = metric_names()
    check_metric(metric, metrics, "--metric")
    space = search_space(spec, controller)
    spec.plan(controllers=(controller,))  # every sample valid (errors name the key) before any trial
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(out / 'tune.db').resolve()}"
    name = f"{spec.name}-{controller}-{metric}-{spec.digest()}"
    study = optuna.create_study(study_name=name, storage=storage, direction="minimize", load_if_exists=True,
                                sampler=optuna.samplers.TPESampler(seed=spec.seed))
    finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not any(t.user_attrs.get("defaults") for t in study.trials):
        study.enqueue_trial({n: s[3] for n, s in space.items()}, user_attrs={"defaults": True})
    todo = max(0, trials - len(finished))
    if finished:
        say(f"resuming: {len(finished)} of {trials} trials already in {out / 'tune.db'}")
    rate = float(spec.base.get("rate_hz", 500.0))
    with (Cluster(scheduler, workers) if cluster is None else nullcontext(cluster)) as cl:
        nw = cl.workers
        b = batch_size(spec.n_samples, (spec.duration + LAND_EST_S) * rate, nw, spec.batch)
        say(f"tuning {controller} on {len(space)} parameters for the p95 of {metric}: {todo} trials x "
            f"{spec.n_samples} flights on {scheduler or f'an embedded LocalCluster of {nw} workers'}")

        def objective(trial):
            params = {n: trial.suggest_float(n, lo, hi, log=lg) for n, (lo, hi, lg, _) in space.items()}
            plan = spec.plan(controllers=(controller,), params=params, validate=False)
            rows: list[dict] = []
            info = RunInfo(total=len(plan))
            prog = Progress(len(plan), 0, progress)
            try:
                run_flights(cl, plan, b, rows.extend, prog, info)
            finally:
                prog.close()
            if info.lost:
                raise RuntimeError(f"{info.lost} flights lost ({'; '.join(info.lost_errors[:2])})")
            obj, p95, ok = score(rows, metric)
            trial.set_user_attr("p95", p95 if math.isfinite(p95) else None)
            trial.set_user_attr("success_rate", ok)
            best = min([obj] + [t.value for t in study.trials
                                if t.state == optuna.trial.TrialState.COMPLETE and t.value is not None])
            say(f"trial {trial.number}: p95 {metric} = {_f(p95)}, success {ok:.0%}"
                + (" (defaults)" if trial.user_attrs.get("defaults") else "") + f"; best so far {_f(best)}")
            return obj

        if todo:
            study.optimize(objective, n_trials=todo, catch=())
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    before = next((t for t in done if t.user_attrs.get("defaults")), None)
    best = study.best_trial
    best_params = {n: float(best.params[n]) for n in space}
    from mavlink_tools.campaign.controllers import CONTROLLERS

    file_params = {"FC_CTRL": CONTROLLERS[controller].fc_ctrl, **best_params}
    head = (f"best parameters of `mavtool campaign tune {spec.path} --metric {metric} --controller {controller}`\n"
            f"p95 {metric}: {_f(before.user_attrs.get('p95') if before else None)} with the defaults -> "
            f"{_f(best.user_attrs.get('p95'))} (trial {best.number} of {len(done)}); load with fc --param-file")
    (out / "best_params.toml").write_text(tomlw.dumps(file_params, header=head))
    table = [("parameter", "default", "best")] + [(n, f"{space[n][3]:.6g}", f"{best_params[n]:.6g}") for n in space]
    table += [(f"p95 {metric}", _f(before.user_attrs.get("p95") if before else None), _f(best.user_attrs.get("p95"))),
              ("success rate", _pct(before.user_attrs.get("success_rate") if before else None),
               _pct(best.user_attrs.get("success_rate")))]
    res = {"controller": controller, "metric": metric, "trials": [
        {"number": t.number, "params": t.params, "objective": t.value, "p95": t.user_attrs.get("p95"),
         "success_rate": t.user_attrs.get("success_rate"), "defaults": bool(t.user_attrs.get("defaults"))}
        for t in done], "best": {"number": best.number, "params": best_params, "p95": best.user_attrs.get("p95"),
                                 "success_rate": best.user_attrs.get("success_rate")},
        "before": None if before is None else {"p95": before.user_attrs.get("p95"),
                                               "success_rate": before.user_attrs.get("success_rate")},
        "table": table}
    (out / "tune.json").write_text(json.dumps(res, indent=2) + "\n")
    return res


def _f(v) -> str:
    return "-" if v is None else ("inf" if not math.isfinite(v) else f"{v:.5g}")


def _pct(v) -> str:
    return "-" if v is None else f"{v:.1%}"


def format_table(rows: list[tuple]) -> str:
    w = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(str(c).ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    return "\n".join([lines[0], "  ".join("-" * x for x in w)] + lines[1:])

