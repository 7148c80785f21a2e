"""Device-level switched simulation (levels ``capacitive`` and ``full``) on the exact kernel.

The circuit is :func:`workbench.model.device_topology.device_mode_equations`; per mode and load
resistance its Jacobians give the affine system ``x' = A x + b i_pv + c`` and the output rows
(v_pv, v_out, diode currents, guards), from which the augmented propagators of
:mod:`workbench.sim.device_kernel` are built: ``exp(M q)`` by its Taylor series for the quantum
``q = h / 2^K`` (after as many halvings as make ``||M q|| <= 0.05``), kept as ``F = exp - I`` and squared up
(``F <- 2 F + F^2``) to ``h / 2^j``, so the small increments of the slow states are not lost to
rounding against the identity.

:func:`workbench.sim.switched.simulate` dispatches here when ``plant.devices`` is not ``ideal``;
:class:`DeviceRun` offers the interface of its ideal run (per-period rows and the carry in the
ideal layout), so the closed loop, the measurements and the result are the same code.  The switch
node voltages and the switching energy taken in each period come with the result
(``SwitchedResult.x_devices``, ``edge_energy_J``).

The full level takes its switching energies (:class:`~workbench.model.devices.DeviceParams`) at
each gate edge from C1 (S1, D1) and Co (S2, S3, Do): the energy is dissipated in the real circuit
during a commutation of ~100 ns that this model does not resolve, and those are the capacitors
that supply the commutated current.  At each turn-on it also corrects the energy the linear
switch-node capacitance dumps into the channel (``c V^2 / 2``) to the nonlinear output
capacitance's ``E_oss(V)`` at the node voltage the switch turns on from
(:meth:`~workbench.model.devices.DeviceParams.e_oss_at`), and at each turn-off the flux the
slower rise of that nonlinear capacitance gives the inductors (:func:`~workbench.sim.device_kernel.edge_flux`).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..core.errors import ParameterError, SimulationDiverged, SolverFailed
from ..model.device_topology import (
    DEVICE_STATE_NAMES,
    N_DEVICE_STATES,
    device_mode_equations,
    device_mode_names,
    mode_flags,
    n_elements,
)
from ..model.devices import DeviceParams
from ..model.plant import ConverterParams, Plant
from . import device_kernel as DK
from . import kernel as K

__all__ = ["pv_rows", "K_QUANTA", "RING_STEPS", "internal_steps", "quanta_exponent", "DeviceRun", "device_sets", "device_initial_state", "device_period_map",
           "device_periodic_steady_state", "augmented_matrices"]

K_QUANTA = 20  #: fewest quanta per sub-step: 2^K_QUANTA (h / 2^20 is 0.8 ps at 40 sub-steps)


def pv_rows(plant: Plant, G, T_C) -> np.ndarray:
    """Single-diode rows ``(i_l, i_o, r_s, 1/r_sh, n_ns_vth)`` (n, 5) of the module at irradiances ``G`` [W/m2]."""
    p = plant.pv.at(np.atleast_1d(np.asarray(G, dtype=float)), T_C)
    with np.errstate(divide="ignore"):
        g_sh = np.where(np.isfinite(p.r_sh), 1.0 / np.asarray(p.r_sh, dtype=float), 0.0)
    rows = np.stack(np.broadcast_arrays(p.i_l, p.i_o, p.r_s, g_sh, p.n_ns_vth), axis=-1)
    return np.ascontiguousarray(rows, dtype=float)


@functools.lru_cache(maxsize=16)
def _affine_function(conv: ConverterParams, dev: DeviceParams) -> ca.Function:
    n_el = n_elements(dev)
    x = ca.SX.sym("x", N_DEVICE_STATES)
    u = ca.SX.sym("i_pv")
    R = ca.SX.sym("R")
    z = ca.vertcat(x, u)
    z0 = ca.DM.zeros(N_DEVICE_STATES + 1)
    parts = []
    for k in range(2 ** (n_el + 1)):
        gate, flags = mode_flags(k, n_el)
        e = device_mode_equations(x, u, R, conv, dev, gate, flags)
        y = ca.vertcat(e.v_pv, e.v_out, e.i_d1, e.i_do, e.guards)
        A, b = ca.jacobian(e.xdot, x), ca.jacobian(e.xdot, u)
        Cy, Dy = ca.jacobian(y, x), ca.jacobian(y, u)
        for name, m in (("A", A), ("b", b), ("C", Cy), ("D", Dy)):
            if ca.depends_on(m, z):
                raise SolverFailed(f"device mode {k}: {name} depends on the state; the equations must be affine")
        parts += [ca.reshape(A.T, -1, 1), b, ca.substitute(e.xdot, z, z0), ca.reshape(Cy.T, -1, 1), Dy,
                  ca.substitute(y, z, z0)]
    return ca.Function("hgbc_device_affine", [R], [ca.vertcat(*parts)])


def augmented_matrices(conv: ConverterParams, dev: DeviceParams, R: float) -> tuple[np.ndarray, np.ndarray]:
    """Augmented system matrices ``M`` (n_modes, NZ, NZ) and output rows (n_modes, n_rows, NZ) at load ``R``.

    Output rows: v_pv, v_out, i_d1, i_do, then one guard per element.
    """
    n_el = n_elements(dev)
    n_modes = 2 ** (n_el + 1)
    n_rows = 4 + n_el
    nx = N_DEVICE_STATES
    flat = np.array(_affine_function(conv, dev)(float(R)), dtype=float).ravel()
    size = nx * nx + 2 * nx + n_rows * nx + 2 * n_rows
    M = np.zeros((n_modes, DK.NZ, DK.NZ))
    rows = np.zeros((n_modes, n_rows, DK.NZ))
    for k in range(n_modes):
        v = flat[k * size:(k + 1) * size]
        A = v[:nx * nx].reshape(nx, nx)
        b = v[nx * nx:nx * nx + nx]
        c = v[nx * nx + nx:nx * nx + 2 * nx]
        o = nx * nx + 2 * nx
        Cy = v[o:o + n_rows * nx].reshape(n_rows, nx)
        Dy = v[o + n_rows * nx:o + n_rows * nx + n_rows]
        Ey = v[o + n_rows * nx + n_rows:]
        Mk = M[k]
        Mk[:nx, :nx] = A
        Mk[:nx, DK.IU] = b
        Mk[:nx, DK.IONE] = c
        Mk[DK.IU, DK.IDU] = 1.0
        Mk[DK.IINT:DK.IINT + nx, :nx] = np.eye(nx)
        Mk[DK.I_IU, DK.IU] = 1.0
        for r_int, r_out in ((DK.I_IVOUT, DK.R_VOUT), (DK.I_IVPV, DK.R_VPV)):
            Mk[r_int, :nx] = Cy[r_out]
            Mk[r_int, DK.IU] = Dy[r_out]
            Mk[r_int, DK.IONE] = Ey[r_out]
        rows[k, :, :nx] = Cy
        rows[k, :, DK.IU] = Dy
        rows[k, :, DK.IONE] = Ey
    return M, rows


RING_STEPS = 6  #: sub-steps per period of the fastest ringing (guards are checked at sub-step ends)


@functools.lru_cache(maxsize=64)
def internal_steps(conv: ConverterParams, dev: DeviceParams, R: float, n_grid: int) -> int:
    """Sub-steps per switching period: ``n_grid``, or more so that each lasts at most 1/:data:`RING_STEPS`
    of the fastest oscillation of any mode (an L-C_oss ring; 91 kHz with 1 nF and 3 mH, 2.9 MHz
    with 1 pF), since a guard is only checked at the end of a sub-step."""
    M, _ = augmented_matrices(conv, dev, R)
    w = max(float(np.max(np.abs(np.linalg.eigvals(M[k, :N_DEVICE_STATES, :N_DEVICE_STATES]).imag)))
            for k in range(M.shape[0]))
    need = int(np.ceil(conv.t_sw * w / (2.0 * np.pi) * RING_STEPS))
    return max(int(n_grid), min(need, 4000))


def quanta_exponent(M: np.ndarray, h: float) -> int:
    """``K`` with the quantum ``h / 2^K`` below 1/8 of the fastest time constant (bounded by the
    largest row sum of the state matrices), at least :data:`K_QUANTA`, at most 40."""
    norm = float(np.max(np.sum(np.abs(M[:, :N_DEVICE_STATES, :N_DEVICE_STATES]), axis=-1)))
    return int(min(40, max(K_QUANTA, np.ceil(np.log2(max(h * norm * 8.0, 1.0))))))


def _levels(M: np.ndarray, h: float, K_: int) -> np.ndarray:
    """``exp(M h / 2^j)`` for j = 0..K_ (n_modes, K_ + 1, NZ, NZ)."""
    q = h / 2.0 ** K_
    norm = float(np.max(np.sum(np.abs(M), axis=-1))) * q
    extra = max(0, int(np.ceil(np.log2(norm / 0.05)))) if norm > 0.05 else 0  # more squarings if stiffer
    Mq = M * (q / 2.0 ** extra)
    F = Mq.copy()
    term = Mq.copy()
    for k in range(2, 12):
        term = term @ Mq / k
        F += term
    for _ in range(extra):
        F = 2.0 * F + F @ F
    out = np.empty((M.shape[0], K_ + 1, DK.NZ, DK.NZ))
    eye = np.eye(DK.NZ)
    out[:, K_] = eye + F
    for j in range(K_ - 1, -1, -1):
        F = 2.0 * F + F @ F
        out[:, j] = eye + F
    return out


class _DeviceSets:
    """Propagators and output rows per load resistance, for one converter, level and grid."""

    def __init__(self, conv: ConverterParams, dev: DeviceParams, n_grid: int):
        self.conv, self.dev, self.n_grid = conv, dev, n_grid
        self.h = conv.t_sw / n_grid
        self.cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    K: int | None = None
    _last_key: tuple | None = None
    _last: tuple = ()

    def records(self, R_values):
        r = np.asarray(R_values, dtype=float)
        uniq, idx = np.unique(r, return_inverse=True)
        for v in uniq:
            if float(v) not in self.cache:
                M, rows = augmented_matrices(self.conv, self.dev, float(v))
                if self.K is None:
                    self.K = quanta_exponent(M, self.h)
                self.cache[float(v)] = (_levels(M, self.h, self.K), rows)
        if len(self.cache) > 8:
            self.cache = {float(v): self.cache[float(v)] for v in uniq}
        key = tuple(float(v) for v in uniq)
        if key != self._last_key:  # a closed loop asks every period: stack once per set of loads
            self._last = (np.ascontiguousarray(np.stack([self.cache[v][0] for v in key])),
                          np.ascontiguousarray(np.stack([self.cache[v][1] for v in key])))
            self._last_key = key
        return self._last[0], self._last[1], idx.astype(np.int64)


@functools.lru_cache(maxsize=8)
def device_sets(conv: ConverterParams, dev: DeviceParams, n_grid: int) -> _DeviceSets:
    """The (cached) propagator sets of a converter, device level and sub-step count."""
    return _DeviceSets(conv, dev, n_grid)


def _energy_params(conv: ConverterParams, dev: DeviceParams) -> np.ndarray:
    ep = np.zeros(DK.N_EPAR)
    ep[DK.E_ON], ep[DK.E_OFF], ep[DK.V_REF], ep[DK.I_REF] = dev.e_on, dev.e_off, dev.v_sw_ref, dev.i_sw_ref
    ep[DK.Q_RR], ep[DK.I_RR], ep[DK.C_C1], ep[DK.C_CO] = dev.q_rr, dev.i_rr_ref, conv.C1, conv.Co
    ep[DK.V_F] = dev.diode(conv)[0]
    ep[DK.T_D_ON], ep[DK.T_D_OFF] = dev.t_d_on, dev.t_d_off
    ep[DK.E_OSS], ep[DK.E_OSS_EXP] = dev.e_oss, dev.e_oss_exp
    ep[DK.C_S1], ep[DK.C_S2], ep[DK.C_S3] = dev.c_oss_S1, dev.c_oss_S2, dev.c_oss_S3
    ep[DK.L_1], ep[DK.L_2], ep[DK.L_3], ep[DK.T_SW] = conv.L1, conv.L2, conv.L3, conv.t_sw
    return ep


class DeviceRun:
    """Buffers and kernel calls of one device-level simulation (the interface of the ideal run)."""

    MAX_SETS = 8

    def __init__(self, plant: Plant, n_grid, t0, n_periods, duty, R, pvp, x0, full_from, record_raw):
        c = plant.converter
        self.dev = plant.device_model()
        self.n_el = n_elements(self.dev)
        self.mode_names = device_mode_names(self.n_el)
        self.T = c.t_sw
        self.n_grid, self.t0, self.n = n_grid, t0, n_periods
        self.duty, self.R, self.pvp = duty, R, pvp
        n_grid = internal_steps(c, self.dev, float(R[0]), n_grid)
        self.n_grid = n_grid
        self.src = device_sets(c, self.dev, n_grid)
        self.ep = _energy_params(c, self.dev)
        self.use_energy = self.dev.switching_energies
        self.full_from, self.rec = int(full_from), bool(record_raw)
        n_full = max(0, n_periods - max(0, self.full_from))
        cap = (n_full * (n_grid + 8) + (n_periods - n_full) + 2 * (n_grid + DK.MAX_EVENTS_PER_PERIOD) + 16
               if record_raw else 1)
        self.raw = np.empty((cap, DK.N_RAW))
        self.raw_m = np.empty((cap, 2), dtype=np.int64)
        self.cnt = np.zeros(1, dtype=np.int64)
        self.per_dev = np.empty((n_periods, DK.N_PER))
        self.per = np.empty((n_periods, K.N_PER))
        self.status = np.zeros(K.N_STATUS)
        self.carry = np.zeros(K.N_CARRY)
        self.z = np.zeros(DK.NZ)
        self.mode = np.zeros(1, dtype=np.int64)
        Es, rows, _ = self.src.records(R[:1])
        self.z[:N_DEVICE_STATES] = x0
        self.z[DK.IONE] = 1.0
        pvrow = pvp[0]
        m = DK.select_mode(rows[0], 0, 0, self.n_el, self.z)
        self.z[DK.IU] = DK._pv(rows[0], m, self.z, pvrow, pvrow[0])
        self.mode[0] = m
        self._fill_carry(rows[0])
        self.k = 0

    def _fill_carry(self, rows) -> None:
        z, m = self.z, int(self.mode[0])
        self.carry[:6] = z[:6]
        self.carry[K.C_U] = z[DK.IU]
        self.carry[K.C_MODE] = m
        self.carry[K.C_VOUT] = float(rows[m, DK.R_VOUT, :DK.IINT] @ z[:DK.IINT])
        self.carry[K.C_VPV] = float(rows[m, DK.R_VPV, :DK.IINT] @ z[:DK.IINT])

    def advance(self, n: int) -> None:
        """Simulate the next ``n`` periods."""
        stop = self.k + n
        while self.k < stop:
            k = self.k
            end = min(stop, k + self.MAX_SETS * 64)
            Es, rows, idx = self.src.records(self.R[k:end])
            done = DK.run_periods(k, end - k, self.t0, self.T, self.n_grid, self.src.K, self.n_el,
                                  self.duty[k:end], idx, Es, rows, self.pvp[k:end], self.ep, self.use_energy,
                                  self.z, self.mode, self.full_from, self.rec, self.raw, self.raw_m, self.cnt,
                                  self.per_dev[k:end], self.status)
            pd = self.per_dev[k:k + done]
            self.per[k:k + done, :6] = pd[:, :6]
            self.per[k:k + done, 6:9] = pd[:, 9:12]
            self.per[k:k + done, 9:15] = pd[:, DK.P_START:DK.P_START + 6]
            self.per[k:k + done, 15:18] = pd[:, DK.P_START + 9:DK.P_START + 12]
            self.k += done
            last = idx[done - 1] if done > 0 else idx[0]
            self._fill_carry(rows[last])
            code = int(self.status[0])
            if code == DK.ST_OK:
                continue
            if code == DK.ST_BUFFER:
                self._grow()
                continue
            t = self.status[1]
            if code == DK.ST_DIVERGED:
                i = int(self.status[2])
                raise SimulationDiverged(f"device-level simulation diverged at t = {t:.9g} s: state "
                                         f"{DEVICE_STATE_NAMES[i]} = {self.status[3]:g} (limit {DK.X_LIMIT:g})")
            if code == DK.ST_PV_FAILED:
                raise SolverFailed(f"PV current did not converge at t = {t:.9g} s (state {self._state_text()})")
            raise SolverFailed(f"more than {DK.MAX_EVENTS_PER_PERIOD} events in the period starting at "
                               f"{self.t0 + self.k * self.T:.9g} s (chattering near t = {t:.9g} s)")

    def _state_text(self) -> str:
        return ", ".join(f"{n} = {v:.6g}" for n, v in zip(DEVICE_STATE_NAMES, self.z[:N_DEVICE_STATES]))

    def _grow(self) -> None:
        left = self.n - self.k
        extra = max(left * (self.n_grid + 8), 2 * (self.n_grid + DK.MAX_EVENTS_PER_PERIOD)) + 16
        cap = self.raw.shape[0] + extra
        f = np.empty((cap, DK.N_RAW))
        i = np.empty((cap, 2), dtype=np.int64)
        n = int(self.cnt[0])
        f[:n], i[:n] = self.raw[:n], self.raw_m[:n]
        self.raw, self.raw_m = f, i

    def finish(self) -> None:
        """Raw buffers in the ideal run's layout (for :func:`workbench.sim.switched._result`)."""
        m = int(self.cnt[0]) if self.rec else 0
        self.raw_f = np.empty((m + 1, K.N_RAW))
        self.raw_i = np.empty((m + 1, 2), dtype=np.int64)
        if self.rec:
            r = self.raw[:m]
            self.raw_f[:m, K.R_T] = r[:, 0]
            self.raw_f[:m, K.R_X:K.R_X + 6] = r[:, 1:7]
            self.raw_f[:m, K.R_VOUT] = r[:, 10]
            self.raw_f[:m, K.R_VPV] = r[:, 11]
            self.raw_f[:m, K.R_IPV] = r[:, 12]
            self.raw_i[:m] = self.raw_m[:m]

    def extras(self) -> dict:
        """The device-level fields of the result."""
        m = int(self.cnt[0]) if self.rec else 0
        x = np.vstack([self.raw[:m, 1:1 + N_DEVICE_STATES], self.z[:N_DEVICE_STATES]]) if self.rec else \
            np.empty((0, N_DEVICE_STATES))
        return {"devices": self.dev.level, "x_devices": x, "x_devices_end": self.z[:N_DEVICE_STATES].copy(),
                "period_x_devices": self.per_dev[:, :N_DEVICE_STATES].copy(),
                "edge_energy_J": self.per_dev[:, DK.P_ENERGY].copy(), "mode_names": self.mode_names}


def device_initial_state(x0, plant: Plant, duty0, G0, T_C, R0, n_grid) -> np.ndarray:
    """Initial device-level state: None (discharged), 'pss', 6 states (switch nodes at 0 V) or 9 states."""
    if x0 is None:
        return np.zeros(N_DEVICE_STATES)
    if isinstance(x0, str):
        if x0 != "pss":
            raise ParameterError(f"x0 = {x0!r} is unknown: give a state vector (6 or 9,), None or 'pss'")
        return device_periodic_steady_state(plant, duty0, G0, T_C, R0, samples_per_period=n_grid)
    try:
        x = np.array(x0, dtype=float).ravel()
    except (TypeError, ValueError) as err:
        raise ParameterError(f"x0 must be a state vector, got {x0!r}") from err
    if x.size == 6:
        x = np.concatenate([x, np.zeros(3)])
    if x.size != N_DEVICE_STATES or not np.all(np.isfinite(x)):
        raise ParameterError(f"x0 must hold 6 or {N_DEVICE_STATES} finite values ({', '.join(DEVICE_STATE_NAMES)})")
    return x


def device_period_map(plant: Plant, duty: float, irradiance: float, x, temperature_C: float | None = None,
                      R_load: float | None = None, *, n_periods: int = 1, samples_per_period: int = 20) -> np.ndarray:
    """Device-level state (9,) after ``n_periods`` at constant duty from ``x`` (start of a period)."""
    T_C = plant.load.temperature_C if temperature_C is None else temperature_C
    R = plant.load.R_load if R_load is None else R_load
    c = plant.converter
    d = min(max(float(duty), c.d_min), c.d_max)
    pvp = np.repeat(pv_rows(plant, float(irradiance), float(T_C)), n_periods, axis=0)
    run = DeviceRun(plant, samples_per_period, 0.0, n_periods, np.full(n_periods, d), np.full(n_periods, float(R)),
                    np.ascontiguousarray(pvp), np.asarray(x, float), 0, False)
    run.advance(n_periods)
    return run.z[:N_DEVICE_STATES].copy()


def device_periodic_steady_state(plant: Plant, duty: float, irradiance: float, temperature_C: float | None = None,
                                 R_load: float | None = None, *, samples_per_period: int = 20, tol: float = 1e-9,
                                 max_iter: int = 30) -> np.ndarray:
    """Periodic steady state (9,) of the device level at constant duty (shooting).

    Newton on the one-period map with a finite-difference Jacobian, started from the ideal model's
    averaged steady state (or, where it has none, from 0.1 s settled from discharged capacitors).

    Raises
    ------
    SolverFailed
        If Newton on ``P(x) - x`` does not converge to ``tol`` (relative, per state).
    """
    from ..core.errors import InfeasibleOperatingPoint
    from ..model.operating import steady_state_at_duty

    def P(x, n=1):
        return device_period_map(plant, duty, irradiance, x, temperature_C, R_load, n_periods=n,
                                 samples_per_period=samples_per_period)

    try:  # the averaged steady state of the ideal model, then a few periods for the switch nodes
        x6 = np.asarray(steady_state_at_duty(plant, duty, irradiance, temperature_C, R_load)[0], dtype=float)
        x = P(np.concatenate([x6, np.zeros(3)]), 20)
    except (InfeasibleOperatingPoint, SolverFailed):
        x = P(np.zeros(N_DEVICE_STATES), 3000)
    for _ in range(max_iter):
        px = P(x)
        F = px - x
        scale = np.maximum(np.abs(x), 1e-3 * max(np.max(np.abs(x)), 1e-12))
        if np.all(np.abs(F) <= tol * scale):
            return px
        J = np.empty((N_DEVICE_STATES, N_DEVICE_STATES))
        for j in range(N_DEVICE_STATES):
            dx = 1e-6 * max(abs(x[j]), 1e-2 * max(np.max(np.abs(x)), 1.0))
            xp = x.copy()
            xp[j] += dx
            J[:, j] = (P(xp) - px) / dx
        try:
            x = x + np.linalg.solve(J - np.eye(N_DEVICE_STATES), -F)
        except np.linalg.LinAlgError:
            break
    raise SolverFailed(f"no device-level periodic steady state found at duty = {duty:g}, G = {irradiance:g} W/m2")
