"""Scenario sampling plans for the optimal-trajectory dataset (TOML files in ``designs/``).

A plan names the plant, a seed, the train/validation/test fractions, optional
:class:`~workbench.dataset.ocp.OCPConfig` overrides and a list of scenario groups::

    [meta]
    name = "smoke"
    description = "a handful of short trajectories"

    [plan]
    format_version = 1
    seed = 7
    plant = "default"                        # models/plants name or path
    split = { train = 0.6, val = 0.2, test = 0.2 }
    tail_ms = 15                             # each OCP runs this far beyond what is kept
    replan_ms = 2.5                          # re-planning period during irradiance ramps

    [ocp]                                    # optional OCPConfig fields
    control_periods = 15

    [[groups]]
    name = "vref_up"
    kind = "vref_step"
    count = 20
    duration_ms = 30
    irradiance = [200, 1000]                 # a number, or [low, high] sampled uniformly
    v_ref_from = [150, 280]
    v_ref_delta = [10, 80]
    step_ms = 1

Kinds and their keys (all ranges inside the plant's envelope: irradiance, ``v_ref``, load factor):

=============== ==============================================================================
kind            keys (besides ``name, kind, count, duration_ms, load_factor``)
=============== ==============================================================================
startup         ``irradiance, v_ref`` (from :func:`~workbench.dataset.ocp.precharged_state`)
vref_step       ``irradiance, v_ref_from, v_ref_delta, step_ms``
irradiance_step ``irradiance_from, irradiance_to, v_ref, step_ms``
irradiance_ramp ``irradiance_from, irradiance_to, v_ref, step_ms, ramp_ms``
combined        ``irradiance_from, irradiance_to, v_ref_from, v_ref_delta, step_ms, vref_step_ms``
load_step       ``irradiance, v_ref, load_factor_from, load_factor_to, step_ms``
=============== ==============================================================================

The labels must be what a causal controller could do, so no OCP sees a change before it happens:
a trajectory is solved in *chunks* that start at every change of the conditions (reference,
irradiance, load); the OCP of a chunk starts from where the previous one ended, knows the
conditions of its chunk and assumes that the last of them persist.  Before the first change the
plant rests in its initial steady state (those samples need no OCP).  During an irradiance ramp
the conditions change every interval; there the chunks are ``replan_ms`` long (the ramp is known
only that far ahead).  Each chunk's OCP runs ``tail_ms`` beyond the chunk and the tail is
dropped: a finite-horizon optimum spends the energy stored in Cin and C1 near its end (up to about
15 ms at low irradiance), which a controller running forever should not imitate.

Every scenario except ``startup`` starts in the steady state of its initial conditions (the best
reachable one when the initial reference is power-limited).  Values are drawn per group from
``numpy.random.default_rng(SeedSequence([seed, group index]))`` in a fixed key order, rounded
(0.1 V, 1 W/m2, 0.001 load factor) and changes are snapped to the control-interval grid, so a plan
and its seed define every scenario exactly.  Each scenario is assigned to a split when it is
sampled (stratified per group, see :func:`_split_labels`), independently of whether its OCP later
succeeds.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import ModelFileError, ParameterError
from ..core.paths import designs_dir
from ..model.files import read_toml
from ..model.plant import Plant, load_plant
from .ocp import OCPConfig

__all__ = ["PLAN_FORMAT_VERSION", "KINDS", "SPLITS", "Plan", "Group", "PlanScenario",
           "find_plan", "load_plan", "sample_scenarios"]

PLAN_FORMAT_VERSION = 1
KINDS = ("startup", "vref_step", "irradiance_step", "irradiance_ramp", "combined", "load_step")
SPLITS = ("train", "val", "test")
_COMMON = ("name", "kind", "count", "duration_ms", "load_factor")
_KEYS = {
    "startup": ("irradiance", "v_ref"),
    "vref_step": ("irradiance", "v_ref_from", "v_ref_delta", "step_ms"),
    "irradiance_step": ("irradiance_from", "irradiance_to", "v_ref", "step_ms"),
    "irradiance_ramp": ("irradiance_from", "irradiance_to", "v_ref", "step_ms", "ramp_ms"),
    "combined": ("irradiance_from", "irradiance_to", "v_ref_from", "v_ref_delta", "step_ms", "vref_step_ms"),
    "load_step": ("irradiance", "v_ref", "load_factor_from", "load_factor_to", "step_ms"),
}
_MAX_DURATION_MS = 200.0
_MAX_COUNT = 100000




def find_plan(name_or_path: str) -> Path:
    """Path of a plan: a TOML file, or a built-in name (``workbench/data/designs/dataset_plan_<name>.toml``)."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        if not p.exists():
            raise ModelFileError(f"plan file not found: {p}")
        return p
    cand = designs_dir() / f"dataset_plan_{name_or_path}.toml"
    if cand.exists():
        return cand
    known = sorted(f.stem[len("dataset_plan_"):] for f in designs_dir().glob("dataset_plan_*.toml"))
    raise ModelFileError(f"unknown dataset plan '{name_or_path}'; known: {', '.join(known) or 'none'} "
                         "(or give a path to a .toml file)")


@dataclass(frozen=True)
class Group:
    """One group of scenarios of a plan (values: a number or a ``(low, high)`` range)."""

    name: str
    kind: str
    count: int
    duration_ms: float
    params: tuple  # ((key, value-or-(lo, hi)), ...) in the kind's key order

    def to_dict(self) -> dict:
        d = {"name": self.name, "kind": self.kind, "count": self.count, "duration_ms": self.duration_ms}
        d.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in self.params})
        return d


@dataclass(frozen=True)
class Plan:
    """A parsed, validated dataset plan.

    Attributes
    ----------
    name : str
    path : str
        The file it came from.
    sha256 : str
        SHA-256 of the file bytes.
    seed : int
    plant_name : str
    split : tuple of float
        Train, validation and test fractions (sum 1).
    tail_ms : float
        Horizon of each chunk's OCP beyond the chunk [ms].
    replan_ms : float
        Chunk length during irradiance ramps [ms].
    ocp : OCPConfig
    groups : tuple of Group
    raw : dict
        The parsed TOML (recorded in the manifest).
    """

    name: str
    path: str
    sha256: str
    seed: int
    plant_name: str
    split: tuple
    tail_ms: float
    replan_ms: float
    ocp: OCPConfig
    groups: tuple
    raw: dict = field(repr=False, compare=False)

    def plant(self) -> Plant:
        """The plant the plan names."""
        return load_plant(self.plant_name)


@dataclass(frozen=True)
class PlanScenario:
    """One trajectory to solve: initial conditions and per-interval profiles.

    Attributes
    ----------
    scenario_id : int
        Index in the plan (stable for a plan and seed).
    group, kind : str
    split : str
        ``"train"``, ``"val"`` or ``"test"``.
    start : str
        ``"steady"`` (steady state at ``irradiance0_W_m2, v_ref0_V, load0_ohm``) or ``"precharged"``.
    irradiance0_W_m2, v_ref0_V, load0_ohm : float
        Initial conditions [W/m2, V, ohm].
    v_ref_V, irradiance_W_m2, load_ohm : tuple of float (N,)
        Profiles per control interval [V, W/m2, ohm].
    chunks : tuple of int
        First interval of every OCP chunk (the intervals before the first are steady).
    tail : int
        Intervals each chunk's OCP runs beyond its chunk.
    temperature_C : float
    sampled : tuple
        The drawn values ``((key, value), ...)`` (for reports).
    """

    scenario_id: int
    group: str
    kind: str
    split: str
    start: str
    irradiance0_W_m2: float
    v_ref0_V: float
    load0_ohm: float
    v_ref_V: tuple
    irradiance_W_m2: tuple
    load_ohm: tuple
    chunks: tuple
    tail: int
    temperature_C: float
    sampled: tuple

    @property
    def n_intervals(self) -> int:
        return len(self.v_ref_V)

    def solve_inputs(self) -> dict:
        """Everything the OCP's answer depends on (not the id, group or split).

        The keys are those of the scenario cache's key (:func:`workbench.dataset.generate.scenario_key`),
        a stored format: they keep the names the cache was written with.
        """
        return {"start": self.start, "G0": self.irradiance0_W_m2, "v_ref0": self.v_ref0_V, "R0": self.load0_ohm,
                "v_ref": list(self.v_ref_V), "irradiance": list(self.irradiance_W_m2),
                "R_load": list(self.load_ohm), "chunks": list(self.chunks), "tail": self.tail,
                "temperature_C": self.temperature_C}

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update({"v_ref_V": list(self.v_ref_V), "irradiance_W_m2": list(self.irradiance_W_m2),
                  "load_ohm": list(self.load_ohm), "chunks": list(self.chunks), "sampled": dict(self.sampled)})
        return d


def _bad(path, where, msg) -> ModelFileError:
    return ModelFileError(f"{path} {where}: {msg}")


def _number(path, where, key, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _bad(path, where, f"'{key}' must be a finite number, got {v!r}")
    return float(v)


def _value(path, where, key, v, lo, hi, unit):
    """A number or a [low, high] range, each inside [lo, hi]."""
    if isinstance(v, list):
        if len(v) != 2:
            raise _bad(path, where, f"'{key}' range must be [low, high], got {v!r}")
        a, b = (_number(path, where, key, e) for e in v)
        if a > b:
            raise _bad(path, where, f"'{key}' range [{a:g}, {b:g}] has low > high")
        vals, out = (a, b), (a, b)
    else:
        a = _number(path, where, key, v)
        vals, out = (a,), a
    for e in vals:
        if not (lo <= e <= hi):
            raise _bad(path, where, f"'{key}' = {e:g} {unit} is out of range: allowed [{lo:g}, {hi:g}] {unit}".rstrip())
    return out


def _limits(plant: Plant, duration: float) -> dict:
    env = plant.load
    span = env.v_ref_max - env.v_ref_min
    return {
        "irradiance": (env.irradiance_min, env.irradiance_max, "W/m2"),
        "v_ref": (env.v_ref_min, env.v_ref_max, "V"),
        "v_ref_delta": (-span, span, "V"),
        "load_factor": (env.load_factor_min, env.load_factor_max, ""),
        "step_ms": (0.0, duration, "ms"),
        "vref_step_ms": (0.0, duration, "ms"),
        "ramp_ms": (0.0, duration, "ms"),
    }


def _limit_key(key: str) -> str:
    for base in ("irradiance", "v_ref_delta", "v_ref", "load_factor"):
        if key.startswith(base):
            return base
    return key


def _parse_group(path, k, g, plant) -> Group:
    where = f"[[groups]] #{k + 1}"
    if not isinstance(g, dict):
        raise _bad(path, where, "must be a table")
    kind = g.get("kind")
    if kind not in KINDS:
        raise _bad(path, where, f"kind = {kind!r}; allowed: {', '.join(KINDS)}")
    name = g.get("name", f"group{k + 1}")
    if not isinstance(name, str) or not name:
        raise _bad(path, where, "'name' must be a non-empty string")
    where = f"[[groups]] '{name}'"
    allowed = set(_COMMON) | set(_KEYS[kind])
    unknown = sorted(set(g) - allowed)
    if unknown:
        raise _bad(path, where, f"unknown key(s) {', '.join(unknown)}; allowed for kind '{kind}': "
                                f"{', '.join(sorted(allowed))}")
    missing = sorted(m for m in set(_KEYS[kind]) | {"count", "duration_ms"} if m not in g)
    if missing:
        raise _bad(path, where, f"missing key(s) {', '.join(missing)}")
    count = g["count"]
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= _MAX_COUNT:
        raise _bad(path, where, f"'count' must be an integer in [0, {_MAX_COUNT}], got {count!r}")
    dur = _value(path, where, "duration_ms", g["duration_ms"], 1.0, _MAX_DURATION_MS, "ms")
    if isinstance(dur, tuple):
        raise _bad(path, where, "'duration_ms' must be a number")
    lim = _limits(plant, dur)
    params = []
    for key in ("load_factor",) + _KEYS[kind]:
        v = g.get(key, 1.0)
        lo, hi, unit = lim[_limit_key(key)]
        params.append((key, _value(path, where, key, v, lo, hi, unit)))
    return Group(name, kind, count, dur, tuple(params))


def load_plan(name_or_path: str) -> Plan:
    """Read and validate a plan (built-in name or path).

    Raises
    ------
    ModelFileError
        Unknown plan, malformed TOML, unknown or missing keys, values out of the envelope (the
        message names the file, the group, the key, the value and the allowed range).
    """
    path = find_plan(name_or_path)
    data = read_toml(path)
    unknown = sorted(set(data) - {"meta", "plan", "ocp", "groups"})
    if unknown:
        raise _bad(path, "", f"unknown table(s) {', '.join(unknown)}; allowed: meta, plan, ocp, groups")
    plan = data.get("plan")
    if not isinstance(plan, dict):
        raise _bad(path, "", "missing [plan] table")
    extra = sorted(set(plan) - {"format_version", "seed", "plant", "split", "tail_ms", "replan_ms"})
    if extra:
        raise _bad(path, "[plan]", f"unknown key(s) {', '.join(extra)}")
    version = plan.get("format_version")
    if version != PLAN_FORMAT_VERSION:
        raise _bad(path, "[plan]", f"format_version = {version!r}; this workbench reads version {PLAN_FORMAT_VERSION}")
    seed = plan.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _bad(path, "[plan]", f"'seed' must be a non-negative integer, got {seed!r}")
    plant_name = plan.get("plant", "default")
    try:
        plant = load_plant(plant_name)
    except ModelFileError as err:
        raise _bad(path, "[plan]", f"plant: {err}") from err
    split = plan.get("split", {"train": 0.7, "val": 0.15, "test": 0.15})
    if not isinstance(split, dict) or set(split) != set(SPLITS):
        raise _bad(path, "[plan]", f"'split' must be a table with keys {', '.join(SPLITS)}")
    fr = tuple(_value(path, "[plan] split", s, split[s], 0.0, 1.0, "") for s in SPLITS)
    if any(isinstance(f, tuple) for f in fr) or abs(sum(fr) - 1.0) > 1e-9 or fr[0] <= 0:
        raise _bad(path, "[plan] split", f"fractions must be numbers summing to 1 with train > 0, got {split}")
    tail = _value(path, "[plan]", "tail_ms", plan.get("tail_ms", 15.0), 0.0, 100.0, "ms")
    replan = _value(path, "[plan]", "replan_ms", plan.get("replan_ms", 2.5), 0.1, 100.0, "ms")
    if isinstance(tail, tuple) or isinstance(replan, tuple):
        raise _bad(path, "[plan]", "'tail_ms' and 'replan_ms' must be numbers")
    try:
        ocp = OCPConfig(**data.get("ocp", {}))
    except TypeError as err:
        raise _bad(path, "[ocp]", f"unknown setting ({err}); allowed: {', '.join(OCPConfig().to_dict())}") from err
    except ParameterError as err:
        raise _bad(path, "[ocp]", str(err)) from err
    groups = data.get("groups", [])
    if not isinstance(groups, list) or not groups:
        raise _bad(path, "", "needs at least one [[groups]] table")
    parsed = tuple(_parse_group(path, k, g, plant) for k, g in enumerate(groups))
    names = [g.name for g in parsed]
    if len(set(names)) != len(names):
        raise _bad(path, "[[groups]]", f"group names must be unique, got {names}")
    meta = data.get("meta", {})
    name = meta.get("name", path.stem) if isinstance(meta, dict) else path.stem
    return Plan(name=str(name), path=str(path), sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
                seed=seed, plant_name=str(plant_name), split=fr, tail_ms=tail, replan_ms=replan, ocp=ocp, groups=parsed,
                raw=json.loads(json.dumps(data)))


def _draw(rng, v, ndigits):
    if isinstance(v, tuple):
        return round(float(rng.uniform(v[0], v[1])), ndigits)
    rng.uniform(0.0, 1.0)  # keep the stream aligned whether a key is fixed or a range
    return round(float(v), ndigits)


_DIGITS = {"irradiance": 0, "v_ref": 1, "v_ref_delta": 1, "load_factor": 3, "step_ms": 3,
           "vref_step_ms": 3, "ramp_ms": 3}


def _scenario(plan, plant, gi, group, j, sid, split, dt_ms) -> PlanScenario:
    rng = np.random.default_rng(np.random.SeedSequence([plan.seed, gi, j]))
    s = {k: _draw(rng, v, _DIGITS[_limit_key(k)]) for k, v in group.params}
    env = plant.load
    n = max(2, int(round(group.duration_ms / dt_ms)))
    t = np.arange(n) * dt_ms  # interval start times [ms]
    R_nom = env.R_load

    def step(k_ms, a, b):
        return np.where(t >= round(k_ms / dt_ms) * dt_ms - 1e-9, b, a)

    def clip_v(v):
        return float(np.clip(v, env.v_ref_min, env.v_ref_max))

    kind = group.kind
    R = np.full(n, R_nom * s["load_factor"])
    start = "steady"
    if kind == "startup":
        G, vr, start = np.full(n, s["irradiance"]), np.full(n, s["v_ref"]), "precharged"
    elif kind == "vref_step":
        G = np.full(n, s["irradiance"])
        vr = step(s["step_ms"], s["v_ref_from"], round(clip_v(s["v_ref_from"] + s["v_ref_delta"]), 1))
    elif kind == "irradiance_step":
        G, vr = step(s["step_ms"], s["irradiance_from"], s["irradiance_to"]), np.full(n, s["v_ref"])
    elif kind == "irradiance_ramp":
        t0, tr = round(s["step_ms"] / dt_ms) * dt_ms, max(s["ramp_ms"], dt_ms)
        frac = np.clip((t + 0.5 * dt_ms - t0) / tr, 0.0, 1.0)
        G = np.round(s["irradiance_from"] + (s["irradiance_to"] - s["irradiance_from"]) * frac, 1)
        vr = np.full(n, s["v_ref"])
    elif kind == "combined":
        G = step(s["step_ms"], s["irradiance_from"], s["irradiance_to"])
        vr = step(s["vref_step_ms"], s["v_ref_from"], round(clip_v(s["v_ref_from"] + s["v_ref_delta"]), 1))
    else:  # load_step
        G, vr = np.full(n, s["irradiance"]), np.full(n, s["v_ref"])
        R = step(s["step_ms"], R_nom * s["load_factor_from"], R_nom * s["load_factor_to"])
    R = np.round(R, 3)
    changed = np.flatnonzero((np.diff(G) != 0) | (np.diff(vr) != 0) | (np.diff(R) != 0)) + 1
    chunks = [0] if kind == "startup" else []
    gap = max(1, int(round(plan.replan_ms / dt_ms))) if kind == "irradiance_ramp" else 1
    for k in changed:
        if not chunks or k - chunks[-1] >= gap:
            chunks.append(int(k))
    return PlanScenario(scenario_id=sid, group=group.name, kind=kind, split=split, start=start,
                    irradiance0_W_m2=float(G[0]), v_ref0_V=float(vr[0]), load0_ohm=float(R[0]),
                    v_ref_V=tuple(float(v) for v in vr), irradiance_W_m2=tuple(float(v) for v in G),
                    load_ohm=tuple(float(v) for v in R), chunks=tuple(chunks),
                    tail=max(2, int(round(plan.tail_ms / dt_ms))), temperature_C=float(env.temperature_C),
                    sampled=tuple(s.items()))


def _split_labels(plan: Plan) -> dict:
    """Split of every ``(group index, member)``: stratified apportionment along a seeded order.

    The members of each group are shuffled (seeded), the groups concatenated, and the splits dealt
    along that order by largest remaining quota, so every group is spread over the splits in the
    plan's proportions and a plan of three or more scenarios has all three splits.
    """
    order = []
    for gi, g in enumerate(plan.groups):
        perm = np.random.default_rng(np.random.SeedSequence([plan.seed, 1_000_000 + gi])).permutation(g.count)
        order += [(gi, int(j)) for j in perm]
    given = [0, 0, 0]
    labels = {}
    for i, key in enumerate(order):
        deficit = [(i + 1) * f - a for f, a in zip(plan.split, given)]
        s = int(np.argmax(deficit))
        given[s] += 1
        labels[key] = SPLITS[s]
    return labels


def sample_scenarios(plan: Plan, plant: Plant | None = None) -> list[PlanScenario]:
    """All scenarios of a plan, in a fixed order (group by group)."""
    plant = plant or plan.plant()
    dt_ms = plan.ocp.interval_s(plant) * 1e3
    out, sid = [], 0
    labels = _split_labels(plan)
    for gi, g in enumerate(plan.groups):
        for j in range(g.count):
            out.append(_scenario(plan, plant, gi, g, j, sid, labels[(gi, j)], dt_ms))
            sid += 1
    return out
