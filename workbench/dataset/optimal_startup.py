"""The fastest start-up of the averaged model: the optimal-control problem from the precharged state.

:func:`optimal_startup` solves :func:`workbench.dataset.ocp.solve_ocp` from
:func:`~workbench.dataset.ocp.precharged_state` (the module connected, the converter idle at
``d_min``) to a constant reference, and times the optimum's entry into the settling band for good
(:func:`workbench.sim.metrics.band_entry_time`: on the OCP's nodes, no dwell).  That is the
shortest start-up any controller of the averaged model can achieve from that state, the yardstick
the ANN study sets the switched start-ups beside.  The switched runs start earlier, from
discharged capacitors, and take a few milliseconds more to reach the precharged state.

IPOPT fails on long horizons at some points, and a horizon too short to settle in says nothing, so
the horizons are tried shortest first and the first whose optimum enters the band at least
``margin_s`` before its end gives the time.

Examples
--------
The paper's start-up, 1000 W/m2 to 250 V at the nominal 445 ohm (about 2 s):

>>> from workbench.model.plant import load_plant
>>> r = optimal_startup(load_plant("default"), 1000.0, 250.0, 445.0)   # doctest: +SKIP
>>> r.settling_time_s, r.horizon_s                                      # doctest: +SKIP
(0.045, 0.06)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..core.errors import ParameterError, SolverFailed
from ..core.validation import check_positive, check_range
from ..model.plant import Plant
from ..sim.metrics import DEFAULT_BAND, band_entry_time
from .ocp import OCPConfig, precharged_state, solve_ocp

__all__ = ["DEFAULT_HORIZONS_S", "DEFAULT_MARGIN_S", "OptimalStartup", "optimal_startup"]

#: Horizons tried, shortest first [s].
DEFAULT_HORIZONS_S = (0.06, 0.1, 0.15)
#: Time the optimum must spend inside the band before the horizon ends [s].
DEFAULT_MARGIN_S = 0.01
#: IPOPT iteration limit of the default OCP settings.
_MAX_ITER = 1000


@dataclass(frozen=True)
class OptimalStartup:
    """The fastest start-up at one operating point.

    Attributes
    ----------
    irradiance_W_m2 : float
        Irradiance [W/m2].
    v_ref_V : float
        Reference [V].
    load_ohm : float
        Load [ohm].
    settling_time_s : float or None
        Time the optimum enters the band for good, from the precharged state [s]; ``None`` when
        no horizon gave an optimum that settles ``margin_s`` before its end.
    horizon_s : float
        Horizon of the optimum timed [s]; the longest horizon tried when none settled.
    failures : tuple of str
        The horizons at which the solver failed, each ``"<horizon> s: <error>"``.
    """

    irradiance_W_m2: float
    v_ref_V: float
    load_ohm: float
    settling_time_s: float | None
    horizon_s: float
    failures: tuple[str, ...] = ()

    @property
    def settled(self) -> bool:
        """Whether a horizon gave a settling time."""
        return self.settling_time_s is not None

    def to_dict(self) -> dict:
        """JSON-ready dict; ``failures`` (a list) appears only when no horizon settled, where it
        explains the missing time."""
        d = {"irradiance_W_m2": self.irradiance_W_m2, "v_ref_V": self.v_ref_V, "load_ohm": self.load_ohm,
             "settling_time_s": self.settling_time_s, "horizon_s": self.horizon_s}
        if not self.settled:
            d["failures"] = list(self.failures)
        return d


def optimal_startup(plant: Plant, irradiance: float, v_ref: float, R_load: float, *, band: float = DEFAULT_BAND,
                    horizons_s: Sequence[float] = DEFAULT_HORIZONS_S, margin_s: float = DEFAULT_MARGIN_S,
                    config: OCPConfig | None = None) -> OptimalStartup:
    """Fastest start-up to ``v_ref`` at ``irradiance`` and ``R_load`` (see the module docstring).

    Parameters
    ----------
    plant : Plant
    irradiance : float
        Irradiance [W/m2], > 0.
    v_ref : float
        Output reference [V], > 0.
    R_load : float
        Load [ohm], > 0.
    band : float, optional
        Settling band as a fraction of ``v_ref``, in (0, 0.5); default 0.02.
    horizons_s : sequence of float, optional
        OCP horizons to try [s], each > 0, shortest first; default 60, 100, 150 ms.  Each is
        rounded to a whole number of control intervals.
    margin_s : float, optional
        Time the optimum must stay inside the band before its horizon ends [s], >= 0; default 10 ms.
    config : OCPConfig, optional
        OCP settings; default ``OCPConfig(max_iter=1000)``.

    Returns
    -------
    OptimalStartup
        The settling time of the first horizon that settles, or ``None`` with the failures.

    Raises
    ------
    ParameterError
        If an input is out of range.
    """
    irradiance = check_positive("irradiance", irradiance, "W/m2")
    v_ref = check_positive("v_ref", v_ref, "V")
    R_load = check_positive("R_load", R_load, "ohm")
    band = check_range("band", band, 0.0, 0.5, low_inclusive=False, high_inclusive=False)
    margin_s = check_range("margin_s", margin_s, 0.0, None, "s")
    if isinstance(horizons_s, (str, bytes)) or not isinstance(horizons_s, Sequence) or not horizons_s:
        raise ParameterError(f"horizons_s must be a non-empty sequence of horizons in s, got {horizons_s!r}")
    horizons = [check_positive(f"horizons_s[{k}]", h, "s") for k, h in enumerate(horizons_s)]
    cfg = OCPConfig(max_iter=_MAX_ITER) if config is None else config
    x0 = precharged_state(plant, irradiance, R_load=R_load)
    failures = []
    for h in horizons:
        n = int(round(h / cfg.interval_s(plant)))
        try:
            r = solve_ocp(plant, x0, v_ref, irradiance, R_load, n_intervals=n, config=cfg)
        except SolverFailed as err:
            failures.append(f"{h:g} s: {err}")
            continue
        t = band_entry_time(r.t_s, r.v_out_V, v_ref, band)
        if t is not None and t <= float(r.t_s[-1]) - margin_s:
            return OptimalStartup(irradiance, v_ref, R_load, t, float(r.t_s[-1]), tuple(failures))
    return OptimalStartup(irradiance, v_ref, R_load, None, horizons[-1], tuple(failures))
