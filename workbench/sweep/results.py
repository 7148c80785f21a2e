"""What the sweep measures of one variant, as frozen records with their JSON form.

:class:`VariantMetrics` (:func:`workbench.sweep.metrics.variant_metrics`) holds the PID's margins
(:class:`PidMetrics`), the paper's scenarios (:class:`ScenarioMetrics` of :class:`ScenarioRun` of
:class:`SegmentResult`) and the nominal point (:class:`NominalMetrics`, with
:class:`SwitchedNominal`); :class:`FalsifySummary` is one envelope search of a ``full`` study.
Each ``to_dict`` gives the JSON the sweep writes, whose keys are the fields' names (the names of
quantities of ``docs/design.md``), and ``from_dict`` reads it back (a finished variant's
``result.json`` when a rerun reuses it): ``from_dict(d).to_dict() == d``.
Values pass unchanged in both directions; a number the computation made infinite is written as
null, as every JSON file of the workbench writes one (:func:`workbench.core.io.to_jsonable`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..controllers.pid import PIDGains
    from ..study.requirements import Requirements
    from ..tuning.margins import MarginSpec

__all__ = ["PidMetrics", "SegmentResult", "ScenarioRun", "ScenarioMetrics", "SwitchedNominal", "NominalMetrics",
           "VariantMetrics", "FalsifySummary"]


@dataclass(frozen=True)
class PidMetrics:
    """The variant's PID over its design and validation grids (from the independent margins file).

    Attributes
    ----------
    gains : PIDGains
        The designed gains.
    spec : MarginSpec
        The margin specification the design was held to.
    n_points : int
        Grid points over both grids.
    all_stable : bool
        Every loop stable.
    slowest_crossover_hz : float or None
        The slowest gain crossover [Hz] (None: no grid gave one).
    worst_phase_margin_deg, worst_gain_margin_db : float or None
        The smallest phase margin [deg] and gain margin (both directions) [dB]; None: infinite.
    worst_ms, worst_mt : float or None
        The largest peak sensitivity and complementary sensitivity [-].
    worst_phase_margin_deg_at, worst_gain_margin_db_at, worst_ms_at, worst_mt_at : str or None
        The grid point of each (its label, as the margins file gives it under the same key).
    spec_met : bool
        The margins within ``spec`` (to a relative :data:`workbench.sweep.metrics.SPEC_TOLERANCE`)
        and every loop stable.
    """

    gains: PIDGains
    spec: MarginSpec
    n_points: int
    all_stable: bool
    slowest_crossover_hz: float | None
    worst_phase_margin_deg: float | None
    worst_phase_margin_deg_at: str | None
    worst_gain_margin_db: float | None
    worst_gain_margin_db_at: str | None
    worst_ms: float | None
    worst_ms_at: str | None
    worst_mt: float | None
    worst_mt_at: str | None
    spec_met: bool

    def to_dict(self) -> dict:
        """The row's ``pid`` entry."""
        d = {"gains": self.gains.to_dict(), "spec": self.spec.to_dict()}
        for name in list(self.__dataclass_fields__)[2:]:
            d[name] = getattr(self, name)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PidMetrics:
        """The inverse of :meth:`to_dict`."""
        from ..controllers.pid import PIDGains
        from ..tuning.margins import MarginSpec

        rest = {name: d[name] for name in list(cls.__dataclass_fields__)[2:]}
        return cls(PIDGains(**d["gains"]), MarginSpec(**d["spec"]), **rest)


@dataclass(frozen=True)
class SegmentResult:
    """One segment of a scenario run with the variant's PID.

    Attributes
    ----------
    segment : int
        Its number in the scenario, from 1.
    v_ref_V, irradiance_W_m2 : float
        Its reference [V] and irradiance [W/m2].
    feasible : bool
        The reference is reachable at that irradiance (else the segment is judged on the power-limit hold).
    settling_time_s : float or None
        Settling time into the requirements' band [s].
    settled : bool
    overshoot_pct : float
        Overshoot [% of the reference].
    steady_state_error_V : float
        Steady-state error [V].
    margins : dict or None
        ``{requirement: margin}`` of the segment (negative: violated); None for the steady lead-in
        of a scenario that starts in steady state (its initial condition, not judged).
    """

    segment: int
    v_ref_V: float
    irradiance_W_m2: float
    feasible: bool
    settling_time_s: float | None
    settled: bool
    overshoot_pct: float
    steady_state_error_V: float
    margins: dict[str, float] | None = None

    def to_dict(self) -> dict:
        """One entry of ``segments``."""
        d = {name: getattr(self, name) for name in list(self.__dataclass_fields__)[:-1]}
        if self.margins is not None:
            d["margins"] = dict(self.margins)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SegmentResult:
        """The inverse of :meth:`to_dict`."""
        return cls(**{name: d[name] for name in list(cls.__dataclass_fields__)[:-1]}, margins=d.get("margins"))


@dataclass(frozen=True)
class ScenarioRun:
    """One of the paper's scenarios: ``wall_s`` (its run time [s]) and its ``segments``."""

    wall_s: float
    segments: tuple[SegmentResult, ...]

    def to_dict(self) -> dict:
        """``{"wall_s": ..., "segments": [...]}``."""
        return {"wall_s": self.wall_s, "segments": [s.to_dict() for s in self.segments]}

    @classmethod
    def from_dict(cls, d: dict) -> ScenarioRun:
        """The inverse of :meth:`to_dict`."""
        return cls(d["wall_s"], tuple(SegmentResult.from_dict(s) for s in d["segments"]))


@dataclass(frozen=True)
class ScenarioMetrics:
    """The paper's scenarios with the variant's PID on the switched simulation, judged on the requirements.

    Attributes
    ----------
    worst_settling_s : float or None
        The longest settling time [s] over the feasible segments; None: a segment did not settle.
    worst_settling_at : str or None
        Where (``paper-d #1``): the longest one's, or the first segment that did not settle.
    all_settled : bool
    unsettled : tuple of str
        The segments that did not settle.
    worst_overshoot_pct : float or None
        The largest overshoot [% of the reference] over the feasible segments, and ``worst_overshoot_at`` where.
    worst_overshoot_at : str or None
    requirements_held : bool
        No segment violates a requirement.
    violations : dict
        ``{requirement: number of segments violating it}``.
    worst_margin : float or None
        The smallest requirement margin over the segments (relative; negative: violated), of
        ``worst_requirement`` at ``worst_margin_at``.
    worst_requirement, worst_margin_at : str or None
    requirements : Requirements
        What the segments were judged on.
    runs : dict
        ``{scenario: ScenarioRun}`` (JSON key ``scenarios``).
    """

    worst_settling_s: float | None
    worst_settling_at: str | None
    all_settled: bool
    unsettled: tuple[str, ...]
    worst_overshoot_pct: float | None
    worst_overshoot_at: str | None
    requirements_held: bool
    violations: dict[str, int]
    worst_margin: float | None
    worst_requirement: str | None
    worst_margin_at: str | None
    requirements: Requirements
    runs: dict[str, ScenarioRun]

    def to_dict(self) -> dict:
        """The row's ``scenarios`` entry."""
        d = {name: getattr(self, name) for name in list(self.__dataclass_fields__)[:-2]}
        d["unsettled"], d["violations"] = list(self.unsettled), dict(self.violations)
        d["requirements"] = self.requirements.to_dict()
        d["scenarios"] = {name: run.to_dict() for name, run in self.runs.items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ScenarioMetrics:
        """The inverse of :meth:`to_dict`."""
        from ..study.requirements import Requirements

        rest = {name: d[name] for name in list(cls.__dataclass_fields__)[:-2]}
        rest["unsettled"] = tuple(rest["unsettled"])
        return cls(**rest, requirements=Requirements(**d["requirements"]),
                   runs={name: ScenarioRun.from_dict(r) for name, r in d["scenarios"].items()})


@dataclass(frozen=True)
class SwitchedNominal:
    """The closed loop at the nominal point on the switched simulation, over the last ``window_s`` of ``run_s``.

    Attributes
    ----------
    efficiency : float
        P_out / P_pv from the period averages [-] (JSON key ``efficiency_switched``).
    p_out_W, p_pv_W : float
        Output and PV power [W].
    v_out_mean_V : float
        Mean output voltage [V].
    duty_mean : float
        Mean duty [-].
    v_out_ripple_pp_V, i_L1_ripple_pp_A : float
        The largest peak-to-peak output voltage [V] and ``L1`` current [A] within one switching period.
    window_s, run_s : float
        The window measured and the run's length [s].
    devices : str
        The plant's device level.
    """

    efficiency: float
    p_out_W: float
    p_pv_W: float
    v_out_mean_V: float
    duty_mean: float
    v_out_ripple_pp_V: float
    i_L1_ripple_pp_A: float
    window_s: float
    run_s: float
    devices: str

    def to_dict(self) -> dict:
        """Its entries of the row's ``nominal``."""
        d = {name: getattr(self, name) for name in self.__dataclass_fields__}
        return {"efficiency_switched": d.pop("efficiency"), **d}

    @classmethod
    def from_dict(cls, d: dict) -> SwitchedNominal:
        """The inverse of :meth:`to_dict` (extra keys of ``d`` are ignored)."""
        return cls(d["efficiency_switched"], **{name: d[name] for name in list(cls.__dataclass_fields__)[1:]})


@dataclass(frozen=True)
class NominalMetrics:
    """The variant at the nominal point (:func:`workbench.sweep.metrics.nominal_point`).

    Attributes
    ----------
    irradiance_W_m2, v_ref_V : float
        The point: irradiance [W/m2] and reference [V].
    load_ohm : float
        The plant's load [ohm].
    temperature_C : float
        The plant's cell temperature [degC].
    feasible : bool
        The averaged model's operating point exists there; ``reason`` says why not.
    reason : str or None
    duty_averaged : float or None
        The averaged model's duty there [-].
    efficiency_averaged : float or None
        The averaged model's efficiency there [-] (None where infeasible).
    resonance_hz, resonance_damping : float or None
        The least-damped complex pole pair of the averaged plant's linearisation [Hz] and its damping [-].
    rhp_zero_hz : float or None
        Its lowest right-half-plane zero of duty to output voltage [Hz].
    switched : SwitchedNominal or None
        The closed loop on the switched simulation (None where the point is infeasible).
    note : str or None
        Why ``switched`` is None.
    """

    irradiance_W_m2: float
    v_ref_V: float
    load_ohm: float
    temperature_C: float
    feasible: bool
    reason: str | None
    duty_averaged: float | None
    efficiency_averaged: float | None
    resonance_hz: float | None
    resonance_damping: float | None
    rhp_zero_hz: float | None
    switched: SwitchedNominal | None = None
    note: str | None = None

    @property
    def efficiency_switched(self) -> float | None:
        """P_out / P_pv on the switched simulation [-] (None where infeasible)."""
        return None if self.switched is None else self.switched.efficiency

    @property
    def v_out_ripple_pp_V(self) -> float | None:
        """Peak-to-peak output ripple [V] on the switched simulation (None where infeasible)."""
        return None if self.switched is None else self.switched.v_out_ripple_pp_V

    @property
    def i_L1_ripple_pp_A(self) -> float | None:
        """Peak-to-peak ``L1`` current ripple [A] on the switched simulation (None where infeasible)."""
        return None if self.switched is None else self.switched.i_L1_ripple_pp_A

    def to_dict(self) -> dict:
        """The row's ``nominal`` entry."""
        d = {name: getattr(self, name) for name in list(self.__dataclass_fields__)[:-2]}
        if self.switched is not None:
            return {**d, **self.switched.to_dict()}
        return {**d, "efficiency_switched": None, "note": self.note}

    @classmethod
    def from_dict(cls, d: dict) -> NominalMetrics:
        """The inverse of :meth:`to_dict`."""
        rest = {name: d[name] for name in list(cls.__dataclass_fields__)[:-2]}
        if d.get("efficiency_switched") is None:
            return cls(**rest, note=d.get("note"))
        return cls(**rest, switched=SwitchedNominal.from_dict(d))


@dataclass(frozen=True)
class VariantMetrics:
    """What the sweep compares for one variant (:func:`workbench.sweep.metrics.variant_metrics`)."""

    pid: PidMetrics
    scenarios: ScenarioMetrics
    nominal: NominalMetrics

    def to_dict(self) -> dict:
        """``{"pid": ..., "scenarios": ..., "nominal": ...}``."""
        return {"pid": self.pid.to_dict(), "scenarios": self.scenarios.to_dict(), "nominal": self.nominal.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> VariantMetrics:
        """The inverse of :meth:`to_dict` (extra keys of ``d`` are ignored)."""
        return cls(PidMetrics.from_dict(d["pid"]), ScenarioMetrics.from_dict(d["scenarios"]),
                   NominalMetrics.from_dict(d["nominal"]))


@dataclass(frozen=True)
class FalsifySummary:
    """One envelope search of a variant's study (``falsify/CONTROLLER/summary.json``).

    Attributes
    ----------
    cases : int or None
        Cases run.
    cases_with_violation : int or None
        Cases violating a requirement.
    worst_margin : float or None
        The smallest requirement margin over the worst cases (relative; negative: violated).
    """

    cases: int | None
    cases_with_violation: int | None
    worst_margin: float | None

    def to_dict(self) -> dict:
        """``{"cases": ..., "cases_with_violation": ..., "worst_margin": ...}``."""
        return {"cases": self.cases, "cases_with_violation": self.cases_with_violation, "worst_margin": self.worst_margin}

    @classmethod
    def from_dict(cls, d: dict) -> FalsifySummary:
        """The inverse of :meth:`to_dict`."""
        return cls(d["cases"], d["cases_with_violation"], d["worst_margin"])
