"""SPEC.toml of `mavtool campaign`: parsing (errors name the key), sampling, seeds, the flight plan.

    [campaign]
    flights = 1000          # sampled flights; each is flown by every controller (same sample, same seed)
    seed = 1
    duration = 20.0         # s of the profile flown, then LAND
    profile = "paper_tracking"   # a bundled scenario's name (scenarios/NAME.toml) or a .toml path
    controllers = ["asmc", "pid"]
    land = true             # ours: LAND at `duration` and judge the landing (default true)
    batch = 0               # ours: flights per Dask task (0: sized automatically)

    [scenario]              # ours: fixed changes to the profile, scenario-file syntax ([scenario.noise], ...)
    [fc.airframe]           # ours: fixed believed airframe ([vehicle] keys)
    [fc.param]              # ours: fixed fc parameters NAME = value

    [sample]                # one entry per key
    "vehicle.mass" = {uniform = [0.35, 0.70]}
    "noise.accel" = {choice = [0.0, 0.05, 0.2]}
    "environment.wind" = {normal = [0, 2], shape = [3]}
    "event[0].efficiency" = {grid = [0.6, 0.8, 1.0]}
    "fc.airframe.Ixx" = {uniform = [3e-3, 5e-3]}
    "fc.param.ASMC_GAMMA" = {uniform = [0.05, 0.3]}

    [envelope]              # ours: the success envelope (mavlink_tools.campaign.flight.Envelope)
    [report]                # ours: map = ["KEY_X", "KEY_Y"], metric = "alt_rmse_m", bins = 8, worst = 5
    [tune]                  # ours: params = [...] (default: the controller table's), range = {NAME = [lo, hi]}

Sampling is deterministic and independent of how the flights are spread over workers: the value of
key K in sample (grid point g, replicate r) is drawn from a generator seeded by
``(seed, crc32(K), g, r)``, and the flight's noise seed from ``(seed, 0x5EED, g, r)``. Adding a key
or more flights leaves the other keys' values and the existing flights unchanged.
"""
from __future__ import annotations

import hashlib
import json
import math
import tomllib
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

from mavlink_tools.campaign.controllers import CONTROLLERS
from mavlink_tools.campaign.flight import Envelope, FlightSpec, copy_data, parse_path, set_path

DISTS = ("uniform", "normal", "choice", "grid")
_TOP = {"campaign", "sample", "scenario", "fc", "envelope", "report", "tune"}
_CAMPAIGN = {"flights", "seed", "duration", "profile", "controllers", "land", "batch"}
_FORBIDDEN = {"seed": "the seed is derived per flight from [campaign] seed",
              "duration": "the profile length is [campaign] duration",
              "fc.controller": "controllers are listed in [campaign] controllers",
              "fc.param.FC_CTRL": "controllers are listed in [campaign] controllers"}
SEED_TAG = 0x5EED


class SpecError(ValueError):
    """A SPEC.toml that cannot be used; the message names the file and the key."""


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Dist:
    """One [sample] entry."""

    key: str  # as written
    kind: str  # uniform | normal | choice | grid
    args: tuple  # (low, high) | (mean, sd) | values
    shape: int | None = None  # vector length of uniform / normal / choice draws

    @property
    def target(self) -> str:
        return "airframe" if self.key.startswith("fc.airframe.") else "param" if self.key.startswith("fc.param.") \
            else "scenario"

    @property
    def name(self) -> str:
        """The key inside its target (scenario path, airframe key, parameter name)."""
        return self.key.split(".", 2)[2] if self.target != "scenario" else self.key

    def width(self) -> int | None:
        """Vector length of the values (None for scalars)."""
        if self.shape is not None:
            return self.shape
        if self.kind in ("choice", "grid") and isinstance(self.args[0], list):
            return len(self.args[0])
        return None

    def columns(self) -> list[str]:
        w = self.width()
        return [self.key] if w is None else [f"{self.key}[{i}]" for i in range(w)]

    def draw(self, rng):
        n = self.shape
        if self.kind == "uniform":
            lo, hi = self.args
            return [float(v) for v in rng.uniform(lo, hi, n)] if n else float(rng.uniform(lo, hi))
        if self.kind == "normal":
            mu, sd = self.args
            return [float(v) for v in rng.normal(mu, sd, n)] if n else float(rng.normal(mu, sd))
        if self.kind == "choice":
            vals = self.args
            if n:
                return [_plain(vals[int(i)]) for i in rng.integers(0, len(vals), n)]
            return _plain(vals[int(rng.integers(0, len(vals)))])
        raise AssertionError(self.kind)


def _plain(v):
    """A value as it goes into the scenario: lists copied, everything else as parsed (ints stay
    ints: ``motor = 2`` must be an integer; the parser made a list of numbers all floats if any was)."""
    return list(v) if isinstance(v, list) else v


def _normalise(vals: list) -> tuple:
    """choice / grid values: numbers all float when any is a float (one column type), else as given."""
    flat = [x for v in vals for x in (v if isinstance(v, list) else [v])]
    if any(isinstance(x, float) for x in flat) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                       for x in flat):
        return tuple([float(x) for x in v] if isinstance(v, list) else float(v) for v in vals)
    return tuple(vals)


@dataclass(frozen=True)
class Sample:
    flight: int
    grid: int  # grid point index (0 without grid keys)
    rep: int  # replicate at that grid point
    seed: int
    values: dict  # key as written -> value (float, str, or list for vectors)


@dataclass(frozen=True)
class ReportOptions:
    map: tuple[str, ...] = ()  # two sampled keys (columns) for the robustness maps
    metric: str = "alt_rmse_m"
    bins: int = 8
    worst: int = 5


@dataclass(frozen=True)
class TuneOptions:
    params: tuple[str, ...] = ()
    ranges: dict = field(default_factory=dict)  # NAME -> (lo, hi)


@dataclass(frozen=True)
class CampaignSpec:
    path: Path
    flights: int
    seed: int
    duration: float
    profile: str
    controllers: tuple[str, ...]
    land: bool
    batch: int
    base: dict  # scenario data: the profile merged with [scenario]
    airframe: dict
    params: dict
    dists: tuple[Dist, ...]
    envelope: Envelope
    report: ReportOptions
    tune: TuneOptions
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def grid_dists(self) -> tuple[Dist, ...]:
        return tuple(d for d in self.dists if d.kind == "grid")

    @property
    def grid_points(self) -> int:
        n = 1
        for d in self.grid_dists:
            n *= len(d.args)
        return n

    @property
    def n_samples(self) -> int:
        return self.flights * self.grid_points

    def sample_columns(self) -> list[str]:
        return [c for d in self.dists for c in d.columns()]

    def digest(self) -> str:
        """Hash of everything that decides the flights (not [report] / [tune]): resume checks it."""
        keep = {k: v for k, v in self.raw.items() if k not in ("report", "tune")}
        blob = json.dumps({"spec": keep, "base": self.base}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    # -- sampling ---------------------------------------------------------------------------------
    def samples(self) -> list[Sample]:
        import numpy as np

        grids = self.grid_dists
        out = []
        for g in range(self.grid_points):
            gv = {}
            k = g
            for d in reversed(grids):  # the last grid key varies fastest
                k, i = divmod(k, len(d.args))
                gv[d.key] = _plain(d.args[i])
            for r in range(self.flights):
                vals = {}
                for d in self.dists:
                    if d.kind == "grid":
                        vals[d.key] = gv[d.key]
                    else:
                        rng = np.random.default_rng([self.seed, zlib.crc32(d.key.encode()), g, r])
                        vals[d.key] = d.draw(rng)
                seed = int(np.random.default_rng([self.seed, SEED_TAG, g, r]).integers(0, 2**31 - 1))
                out.append(Sample(flight=g * self.flights + r, grid=g, rep=r, seed=seed, values=vals))
        return out

    def flight_spec(self, s: Sample, controller: str, params: dict | None = None) -> FlightSpec:
        """The FlightSpec of one sample for one controller (``params``: extra fc parameters, e.g. a
        tuning trial's, applied last)."""
        data = copy_data(self.base)
        air = dict(self.airframe)
        prm = dict(self.params)
        for d in self.dists:
            v = s.values[d.key]
            if d.target == "airframe":
                air[d.name] = v
            elif d.target == "param":
                prm[d.name] = v
            else:
                set_path(data, d.key, v)
        data["seed"] = s.seed
        data["duration"] = self.duration
        if params:
            prm.update(params)
        return FlightSpec(flight=s.flight, controller=controller, seed=s.seed, scenario=data, airframe=air,
                          params=prm, duration_s=self.duration, land=self.land, envelope=self.envelope,
                          sample=dict(s.values), source=str(self.path))

    def plan(self, controllers: tuple[str, ...] | None = None, params: dict | None = None,
             validate: bool = True) -> list[FlightSpec]:
        """Every flight, flight-major (each sample flown by every controller in turn). With
        ``validate`` each sampled scenario, airframe and parameter set is checked first: a value the
        scenario, airframe or parameter registry refuses is a SpecError naming the key and flight."""
        from fc.airframe import ConfigError
        from mavlink_tools.campaign.flight import build

        out = []
        for s in self.samples():
            for c in controllers or self.controllers:
                fs = self.flight_spec(s, c, params)
                if validate and c == (controllers or self.controllers)[0]:
                    try:
                        build(fs)
                    except ConfigError as exc:
                        raise SpecError(f"{self.path}: [sample] flight {s.flight} "
                                        f"({_fmt_values(s.values)}): {exc}") from None
                out.append(fs)
        return out


def _fmt_values(vals: dict) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in vals.items()) or "no sampled keys"


# -- parsing ------------------------------------------------------------------------------------------
def load_spec(path: str | Path) -> CampaignSpec:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SpecError(f"{p}: campaign spec not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{p}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{p}: not valid TOML: {exc}") from None
    try:
        return parse_spec(data, p)
    except SpecError as exc:
        raise SpecError(f"{p}: {exc}") from None


def _int(v, key: str, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise SpecError(f"{key}: expected an integer >= {lo}, got {v!r}")
    return v


def _number(v, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise SpecError(f"{key}: expected a finite number, got {v!r}")
    return float(v)


def _table(v, key: str, known: set | None = None) -> dict:
    if not isinstance(v, dict):
        raise SpecError(f"{key}: must be a table")
    if known is not None:
        for k in v:
            if k not in known:
                raise SpecError(f"{key}.{k}: unknown key (known: {', '.join(sorted(known))})")
    return v


def _profile(name, key: str) -> dict:
    if not isinstance(name, str) or not name:
        raise SpecError(f"{key}: expected a bundled scenario's name or a .toml path, got {name!r}")
    p = Path(name)
    if p.suffix != ".toml":
        p = repo_root() / "scenarios" / f"{name}.toml"
        if not p.exists():
            known = sorted(x.stem for x in (repo_root() / "scenarios").glob("*.toml"))
            raise SpecError(f"{key}: no bundled scenario {name!r} (known: {', '.join(known)})")
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SpecError(f"{key}: scenario file {p} not found") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"{key}: cannot read {p}: {exc}") from None


def _merge(base: dict, over: dict) -> dict:
    """Tables merge key by key; ``event`` arrays are appended (profile's first); other values replace."""
    out = copy_data(base)
    for k, v in over.items():
        if k == "event":
            prev = out.get("event", [])
            prev = [prev] if isinstance(prev, dict) else list(prev)
            out["event"] = prev + ([v] if isinstance(v, dict) else list(v) if isinstance(v, list) else [v])
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy_data(v) if isinstance(v, (dict, list)) else v
    return out


def _dist(key: str, v) -> Dist:
    where = f'sample."{key}"'
    if not isinstance(v, dict):
        raise SpecError(f"{where}: expected a table like {{uniform = [low, high]}}, got {v!r}")
    kinds = [k for k in v if k in DISTS]
    for k in v:
        if k not in DISTS and k != "shape":
            raise SpecError(f"{where}.{k}: unknown key (known: {', '.join(DISTS)}, shape)")
    if len(kinds) != 1:
        raise SpecError(f"{where}: give exactly one of {', '.join(DISTS)}")
    kind = kinds[0]
    a = v[kind]
    shape = None
    if "shape" in v:
        s = v["shape"]
        if not (isinstance(s, list) and len(s) == 1 and isinstance(s[0], int) and not isinstance(s[0], bool)
                and s[0] >= 1):
            raise SpecError(f"{where}.shape: expected [n] with n >= 1 (vectors only), got {s!r}")
        if kind == "grid":
            raise SpecError(f"{where}.shape: not with grid (give the vectors themselves: grid = [[..], [..]])")
        shape = s[0]
    if kind in ("uniform", "normal"):
        if not (isinstance(a, list) and len(a) == 2):
            raise SpecError(f"{where}.{kind}: expected [{'low, high' if kind == 'uniform' else 'mean, sd'}], got {a!r}")
        x, y = _number(a[0], f"{where}.{kind}[0]"), _number(a[1], f"{where}.{kind}[1]")
        if kind == "uniform" and x > y:
            raise SpecError(f"{where}.uniform: low {x:g} > high {y:g}")
        if kind == "normal" and y < 0:
            raise SpecError(f"{where}.normal: sd must be >= 0, got {y:g}")
        return Dist(key, kind, (x, y), shape)
    if not isinstance(a, list) or not a:
        raise SpecError(f"{where}.{kind}: expected a non-empty list of values, got {a!r}")
    vec = [isinstance(x, list) for x in a]
    if any(vec) and not all(vec):
        raise SpecError(f"{where}.{kind}: mixes vectors and scalars")
    if all(vec):
        n = len(a[0])
        if shape is not None:
            raise SpecError(f"{where}.shape: not with vector values")
        for i, x in enumerate(a):
            if len(x) != n or not all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in x):
                raise SpecError(f"{where}.{kind}[{i}]: expected a list of {n} numbers, got {x!r}")
    else:
        types = {type(x) if not isinstance(x, bool) else bool for x in a}
        if types - {int, float, str, bool} or ({str, bool} & types and len(types) > 1):
            raise SpecError(f"{where}.{kind}: values must be all numbers, all strings or all booleans")
    if kind == "grid" and len(set(json.dumps(x) for x in a)) != len(a):
        raise SpecError(f"{where}.grid: repeated values")
    return Dist(key, kind, _normalise(a), shape)


def _check_key(key: str) -> None:
    where = f'sample."{key}"'
    if key in _FORBIDDEN:
        raise SpecError(f"{where}: cannot be sampled ({_FORBIDDEN[key]})")
    if key.startswith("fc.airframe."):
        name = key[len("fc.airframe."):]
        from fc.airframe import Vehicle

        known = [f for f in Vehicle.__dataclass_fields__]
        if name not in known:
            raise SpecError(f"{where}: unknown airframe key {name!r} (known: {', '.join(known)})")
        return
    if key.startswith("fc.param."):
        name = key[len("fc.param."):]
        from fc.registry import default_store

        if name not in default_store():
            raise SpecError(f"{where}: unknown fc parameter {name!r}")
        return
    if key.startswith("fc.") and not key.startswith("fc.mass_guess"):
        raise SpecError(f"{where}: use fc.airframe.KEY, fc.param.NAME or the scenario key fc.mass_guess")
    try:
        parse_path(key)
    except ValueError as exc:
        raise SpecError(f"{where}: {exc}") from None


def parse_spec(data: dict, path: Path) -> CampaignSpec:
    for k in data:
        if k not in _TOP:
            raise SpecError(f"{k}: unknown key (known: {', '.join(sorted(_TOP))})")
    camp = _table(data.get("campaign", {}), "campaign", _CAMPAIGN)
    flights = _int(camp.get("flights", 10), "campaign.flights", 1)
    seed = _int(camp.get("seed", 1), "campaign.seed", 0)
    duration = _number(camp.get("duration", 20.0), "campaign.duration")
    if duration <= 0:
        raise SpecError(f"campaign.duration: must be > 0, got {duration:g}")
    profile = camp.get("profile", "paper_tracking")
    ctrls = camp.get("controllers", ["asmc", "pid"])
    if isinstance(ctrls, str):
        ctrls = [ctrls]
    if not isinstance(ctrls, list) or not ctrls:
        raise SpecError(f"campaign.controllers: expected a non-empty list of names, got {ctrls!r}")
    for c in ctrls:
        if c not in CONTROLLERS:
            raise SpecError(f"campaign.controllers: unknown controller {c!r} (known: {', '.join(CONTROLLERS)})")
    if len(set(ctrls)) != len(ctrls):
        raise SpecError("campaign.controllers: a controller is listed twice")
    land = camp.get("land", True)
    if not isinstance(land, bool):
        raise SpecError(f"campaign.land: expected true or false, got {land!r}")
    batch = _int(camp.get("batch", 0), "campaign.batch", 0)

    base = _profile(profile, "campaign.profile")
    over = _table(data.get("scenario", {}), "scenario")
    for k in ("seed", "duration"):
        if k in over:
            raise SpecError(f"scenario.{k}: set by the campaign ({_FORBIDDEN[k]})")
    base = _merge(base, over)
    base.pop("seed", None)
    base.pop("duration", None)
    fc = _table(data.get("fc", {}), "fc", {"airframe", "param"})
    airframe = dict(_table(fc.get("airframe", {}), "fc.airframe"))
    params = dict(_table(fc.get("param", {}), "fc.param"))
    if "FC_CTRL" in params:
        raise SpecError("fc.param.FC_CTRL: controllers are listed in [campaign] controllers")

    samp = _table(data.get("sample", {}), "sample")
    dists = []
    probe = copy_data(base)
    for key, v in samp.items():
        _check_key(key)
        dists.append(_dist(key, v))
        if dists[-1].target == "scenario":
            try:
                set_path(probe, key, 0.0)  # the path exists in the profile (event[i], tables)
            except ValueError as exc:
                raise SpecError(f'sample."{key}": {exc}') from None

    env_t = _table(data.get("envelope", {}), "envelope", set(Envelope.__dataclass_fields__))
    env = Envelope(**{k: _number(v, f"envelope.{k}") for k, v in env_t.items()})

    rep_t = _table(data.get("report", {}), "report", {"map", "metric", "bins", "worst"})
    cols = [c for d in dists for c in d.columns()]
    rmap = rep_t.get("map")
    if rmap is None:
        numeric = [c for d in dists for c in d.columns()
                   if not (d.kind in ("choice", "grid") and any(isinstance(x, (str, bool)) for x in d.args))]
        rmap = numeric[:2]
    if not isinstance(rmap, list) or not all(isinstance(x, str) for x in rmap) or len(rmap) > 2:
        raise SpecError(f"report.map: expected one or two sampled keys, got {rmap!r}")
    for x in rmap:
        if x not in cols:
            raise SpecError(f"report.map: {x!r} is not a sampled column (sampled: {', '.join(cols) or 'none'})")
    metric = rep_t.get("metric", "alt_rmse_m")
    if not isinstance(metric, str):
        raise SpecError(f"report.metric: expected a metric name, got {metric!r}")
    report = ReportOptions(map=tuple(rmap), metric=metric,
                           bins=_int(rep_t.get("bins", 8), "report.bins", 2),
                           worst=_int(rep_t.get("worst", 5), "report.worst", 0))

    tune_t = _table(data.get("tune", {}), "tune", {"params", "range"})
    tparams = tune_t.get("params", [])
    if not isinstance(tparams, list) or not all(isinstance(x, str) for x in tparams):
        raise SpecError(f"tune.params: expected a list of parameter names, got {tparams!r}")
    ranges = {}
    for name, r in _table(tune_t.get("range", {}), "tune.range").items():
        if not (isinstance(r, list) and len(r) == 2):
            raise SpecError(f"tune.range.{name}: expected [low, high], got {r!r}")
        lo, hi = _number(r[0], f"tune.range.{name}[0]"), _number(r[1], f"tune.range.{name}[1]")
        if lo >= hi:
            raise SpecError(f"tune.range.{name}: low {lo:g} >= high {hi:g}")
        ranges[name] = (lo, hi)
    tune = TuneOptions(params=tuple(tparams), ranges=ranges)

    spec = CampaignSpec(path=path, flights=flights, seed=seed, duration=duration, profile=str(profile),
                        controllers=tuple(ctrls), land=land, batch=batch, base=base, airframe=airframe,
                        params=params, dists=tuple(dists), envelope=env, report=report, tune=tune, raw=data)
    _check_fixed(spec)
    return spec


def _check_fixed(spec: CampaignSpec) -> None:
    """The fixed tables alone (before any sample): scenario, airframe, parameters, setpoints."""
    from fc.airframe import ConfigError
    from fc.registry import default_store
    from mavlink_tools.campaign.flight import build

    store = default_store()
    for k, _v in spec.params.items():
        if k not in store:
            raise SpecError(f"fc.param.{k}: unknown fc parameter")
    data = copy_data(spec.base)
    data["seed"] = spec.seed
    data["duration"] = spec.duration
    fs = FlightSpec(flight=0, controller=spec.controllers[0], seed=spec.seed, scenario=data,
                    airframe=spec.airframe, params=spec.params, duration_s=spec.duration)
    try:
        sc, _, _ = build(fs)
    except ConfigError as exc:
        raise SpecError(f"[scenario] / [fc] (profile {spec.profile!r} with the fixed changes): {exc}") from None
    if not sc.setpoints:
        raise SpecError(f"campaign.profile: {spec.profile!r} has no [[setpoint]] to fly")


def with_flights(spec: CampaignSpec, flights: int) -> CampaignSpec:
    return replace(spec, flights=flights)


def parse_param_assignments(items) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` (``--param`` of the bench and figure commands) -> {NAME: value}, each
    checked against the parameter registry; ValueError naming the bad item."""
    from fc.params import ParamError
    from fc.registry import default_store

    store = default_store()
    out: dict[str, float] = {}
    for item in items or ():
        name, sep, val = str(item).partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE")
        try:
            out[name] = store.check(name, float(val))
        except ValueError as exc:  # ParamError is a ValueError; float() too
            msg = exc if isinstance(exc, ParamError) else f"not a number: {val!r}"
            raise ValueError(f"--param {item!r}: {msg}") from None
    return out
