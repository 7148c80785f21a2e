"""Closed-loop requirements as data: what every case of the envelope must meet, and how far from it it is.

A requirements file (TOML; the shipped default is ``workbench/data/designs/requirements.toml``)
holds one ``[requirements]`` table of quantities with units and sources, in the format of the
model files::

    [requirements]
    settling_band = { value = 2, unit = "%", source = "..." }
    settling_time_min = { value = 100, unit = "ms", source = "..." }
    settling_time_factor = { value = 1.5, unit = "1", source = "..." }
    overshoot_max = { value = 5, unit = "%", source = "..." }
    steady_state_error_max = { value = 0.5, unit = "%", source = "..." }
    pv_collapse_fraction = { value = 70, unit = "%", source = "..." }
    power_limit_hold = { value = 98, unit = "%", source = "..." }

The settling-time limit of a change is relative to the physical limit of that very change
(:func:`workbench.study.bounds.settling_bound`): ``max(settling_time_min,
settling_time_factor * bound)``.  A change whose target is out of the module's power is judged on
the reachable voltage instead: the output must hold at least ``power_limit_hold`` of it (where
the module can bring it there within the segment at all), and no segment may collapse the PV
voltage below ``pv_collapse_fraction`` of the maximum-power voltage.

Every requirement is turned into a *margin*, positive when met and negative when violated,
normalised by its limit (``(limit - value) / limit``), so one search can drive the worst of them
down (:mod:`workbench.study.falsify`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from ..core.errors import ModelFileError, ParameterError
from ..core.paths import designs_dir
from ..core.validation import check_range
from ..model.files import read_quantities, read_toml

__all__ = ["Requirements", "REQUIREMENT_NAMES", "load_requirements", "default_requirements_path"]

#: The requirements every case is judged on, in report order.
REQUIREMENT_NAMES = ("settling", "overshoot", "steady_state_error", "pv_collapse", "power_limit_hold")

_SCHEMA = {"settling_band": "1", "settling_time_min": "s", "settling_time_factor": "1", "overshoot_max": "1",
           "steady_state_error_max": "1", "pv_collapse_fraction": "1", "power_limit_hold": "1"}


@dataclass(frozen=True)
class Requirements:
    """Closed-loop requirements (SI units; fractions as fractions, not percent).

    Parameters
    ----------
    settling_band : float
        Settling band as a fraction of the target [-], in (0, 0.2].
    settling_time_min : float
        Settling-time limit floor [s], > 0.
    settling_time_factor : float
        Settling-time limit as a multiple of the change's physical bound [-], >= 1.
    overshoot_max : float
        Overshoot limit as a fraction of the target (the paper's definition) [-], in (0, 1]; judged
        on steps (a change of the target by more than the settling band).
    steady_state_error_max : float
        Steady-state error limit as a fraction of the target [-], in (0, 0.2].
    pv_collapse_fraction : float
        The PV voltage must stay above this fraction of the maximum-power voltage [-], in (0, 1).
    power_limit_hold : float
        At the power limit the output must hold this fraction of the reachable voltage [-], in (0, 1].
    source : str
        Where the values came from (a file path, or "default").
    """

    settling_band: float = 0.02
    settling_time_min: float = 0.1
    settling_time_factor: float = 1.5
    overshoot_max: float = 0.05
    steady_state_error_max: float = 0.005
    pv_collapse_fraction: float = 0.7
    power_limit_hold: float = 0.98
    source: str = "default"

    def __post_init__(self):
        check_range("settling_band", self.settling_band, 0.0, 0.2, low_inclusive=False)
        check_range("settling_time_min", self.settling_time_min, 0.0, 10.0, "s", low_inclusive=False)
        check_range("settling_time_factor", self.settling_time_factor, 1.0, 100.0)
        check_range("overshoot_max", self.overshoot_max, 0.0, 1.0, low_inclusive=False)
        check_range("steady_state_error_max", self.steady_state_error_max, 0.0, 0.2, low_inclusive=False)
        check_range("pv_collapse_fraction", self.pv_collapse_fraction, 0.0, 1.0, low_inclusive=False,
                    high_inclusive=False)
        check_range("power_limit_hold", self.power_limit_hold, 0.0, 1.0, low_inclusive=False)

    def settling_limit(self, bound_s: float) -> float:
        """Settling-time limit [s] of a change whose physical bound is ``bound_s`` [s]."""
        return max(self.settling_time_min, self.settling_time_factor * float(bound_s))

    def to_dict(self) -> dict:
        """JSON-ready dict (SI units)."""
        return asdict(self)

    def describe(self) -> list[str]:
        """One line per requirement, for reports."""
        return [
            f"settling: into the {self.settling_band * 100:g} % band within max({self.settling_time_min * 1e3:g} ms, "
            f"{self.settling_time_factor:g} x the change's physical bound)",
            f"overshoot: below {self.overshoot_max * 100:g} % of the target on every step",
            f"steady-state error: below {self.steady_state_error_max * 100:g} % of the target",
            f"no PV collapse: the PV voltage stays above {self.pv_collapse_fraction * 100:g} % of the "
            "maximum-power voltage",
            f"power limit: the output holds at least {self.power_limit_hold * 100:g} % of the reachable voltage",
        ]


def default_requirements_path() -> Path:
    """The shipped requirements file."""
    return designs_dir() / "requirements.toml"


def _source(p: Path) -> str:
    """How a requirements file is named in results: the shipped one by its place in the package
    (``workbench/data/designs/requirements.toml``, the same on every machine), others by their path."""
    package = Path(__file__).resolve().parent.parent
    try:
        return str(Path(package.name) / p.resolve().relative_to(package))
    except ValueError:
        return str(p)


def load_requirements(path=None) -> Requirements:
    """Read a requirements file (default: the shipped one).

    Parameters
    ----------
    path : path-like, optional
        A requirements TOML file.

    Returns
    -------
    Requirements

    Raises
    ------
    ModelFileError
        For a missing or malformed file, unknown or missing keys, a quantity without a unit or in
        a unit that does not convert, or a value out of its range (the message names the key,
        the value and the allowed range).
    """
    p = Path(default_requirements_path() if path is None else path)
    if p.is_dir():
        raise ModelFileError(f"requirements file {p} is a directory")
    data = read_toml(p)
    unknown = sorted(set(data) - {"requirements", "meta"})
    if unknown:
        raise ModelFileError(f"{p}: unknown table(s) {', '.join(unknown)}; allowed: meta, requirements")
    if not isinstance(data.get("requirements"), dict):
        raise ModelFileError(f"{p}: missing table [requirements]")
    q = read_quantities(data["requirements"], _SCHEMA, f"{p} [requirements]")
    try:
        return Requirements(**{k: v.value for k, v in q.items()}, source=_source(p))
    except ParameterError as err:
        raise ModelFileError(f"{p}: {err}") from err
