"""Tests of plant_sim.model: accuracy against scipy Radau, limits, delay, properties.

The reference solution (``radau_reference``) integrates the same equations
(``derivatives``, itself checked term by term against the reference document
below) with scipy's Radau at rtol 1e-10: the hydraulics in one solve per
constant valve command, the wheel and vehicle in chunks that end wherever the
delayed pressure or the surface has a kink, reading p_w = x2(t − T(t)) from the
hydraulic dense output. Valve commands come from a crude slip-threshold ABS run
on the plant itself, then are replayed to the reference (commands are inputs).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from abs_common.frames import ValveCommand
from abs_common.params import NOMINAL, SURFACES, DelaySchedule, Surface
from plant_sim.config import PlantConfig, Sine, SurfaceChange
from plant_sim.model import MAX_STEP, Plant, caliper_modes, collocation_weights, derivatives, friction_slope_bound
from plant_sim.wheel import rk4_step

scipy_integrate = pytest.importorskip("scipy.integrate")
scipy_linalg = pytest.importorskip("scipy.linalg")

# The paper's disturbances (scenarios/paper.toml).
D1 = (Sine(10.0, 3.0),)
D2 = (Sine(1.34045e7, 1.5), Sine(8.0427e6, 4.0, 1.0), Sine(5.3618e6, 9.0, 2.0))

HOLD = ValveCommand(0.0, 0.0)
BUILD = ValveCommand(1.0, 0.0)
DUMP = ValveCommand(0.0, 1.0)


def config(*surfaces: tuple[float, str], speed: float = 30.0, **kw) -> PlantConfig:
    changes = tuple(SurfaceChange(at, SURFACES[name]) for at, name in (surfaces or ((0.0, "dry"),)))
    return PlantConfig(surfaces=changes, initial_vehicle_speed=speed, **kw)


def slip_of(state) -> float:
    w, v = state[0], state[1]
    return (v - NOMINAL.wheel_radius * w) / max(v, 0.1)


# --------------------------------------------------------------------------- valve patterns

def crude_abs_commands(cfg: PlantConfig, steps: int, dt: float, block: int = 6, max_pressure: float = 4.5e6,
                       modulated: tuple[int, int] = (200, 240)) -> list[tuple[float, float]]:
    """Build / hold / dump decided every ``block`` steps from the plant's own slip,
    plus a stretch where the duty changes at every step. Returns (inlet, outlet) per step."""
    plant = Plant(cfg)
    commands: list[tuple[float, float]] = []
    current = (1.0, 0.0)
    for k in range(steps):
        if k % block == 0:
            target = plant.surface.slip_target
            slip = slip_of(plant.state)
            pressure = plant.state[2]
            if slip > 1.4 * target and pressure > 1.2e6:
                current = (0.0, 0.7)
            elif slip < 0.6 * target and pressure < max_pressure:
                current = (0.6, 0.0)
            else:
                current = (0.0, 0.0)
        if modulated[0] <= k < modulated[1]:
            phase = 2.0 * math.pi * (k - modulated[0]) / 13.0
            cmd = (max(0.0, 0.3 * math.sin(phase)), max(0.0, -0.3 * math.sin(phase)))
        else:
            cmd = current
        commands.append(cmd)
        plant.step(ValveCommand(*cmd), dt)
    return commands


def run_plant(cfg: PlantConfig, commands, dt: float) -> tuple[np.ndarray, Plant]:
    plant = Plant(cfg)
    states = [plant.state]
    for cmd in commands:
        plant.step(ValveCommand(*cmd), dt)
        states.append(plant.state)
    return np.array(states), plant


def run_angles(cfg: PlantConfig, commands, dt: float) -> np.ndarray:
    """The wheel angle after each step, integrated by the plant with the production sensors on."""
    from plant_sim.sensors import SensorsConfig

    plant = Plant(replace(cfg, sensors=SensorsConfig("production")))
    angles = [plant.wheel_angle]
    for cmd in commands:
        plant.step(ValveCommand(*cmd), dt)
        angles.append(plant.wheel_angle)
    return np.array(angles)


# --------------------------------------------------------------------------- reference

@dataclass
class Reference:
    times: np.ndarray
    states: np.ndarray          # (steps + 1, 7): x1, v, x2, x3, x4, distance, wheel angle
    x2_at: object               # callable: x2 at any past time (dense output)


def _delay_image(delay: DelaySchedule, t_k: float) -> float:
    """τ with τ − T(τ) = t_k (Newton), where a change of x2 at t_k reaches the wheel."""
    w = 2.0 * math.pi * delay.frequency
    tau = t_k + delay.at(t_k)
    for _ in range(6):
        tau -= (tau - delay.at(tau) - t_k) / (1.0 - delay.amplitude * w * math.cos(w * tau))
    return tau


def radau_reference(cfg: PlantConfig, commands, dt: float, rtol: float = 1e-10,
                    hydraulic_atol: tuple[float, float, float] = (1e-3, 1e-10, 1e-13)) -> Reference:
    p = cfg.params
    steps = len(commands)
    x2_0 = cfg.initial_chamber_pressure
    a = p.piston_area / (p.caliper_mass * p.chamber_compliance)
    # Constant-command pieces.
    pieces = []
    k = 0
    while k < steps:
        j = k
        while j < steps and commands[j] == commands[k]:
            j += 1
        pieces.append((k * dt, j * dt, commands[k]))
        k = j
    y = np.array([x2_0, 0.0, p.piston_area * x2_0 / p.caliper_stiffness])
    hyd = []
    for ta, tb, (d_in, d_out) in pieces:
        def f(t, yy, d_in=d_in, d_out=d_out):
            return derivatives(cfg, t, (1.0, 1.0, yy[0], yy[1], yy[2], 0.0), d_in, d_out, 0.0)[2:5]

        def jac(t, yy, d_in=d_in, d_out=d_out):
            x2 = yy[0]
            dq = (-0.5 * p.inlet_gain * d_in / math.sqrt(max(p.supply_pressure - x2, 1.0))
                  - 0.5 * p.outlet_gain * d_out / math.sqrt(max(x2, 1.0)))
            return np.array([[dq, -a, 0.0],
                             [p.piston_area, -p.caliper_damping / p.caliper_mass, -p.caliper_stiffness],
                             [0.0, 1.0 / p.caliper_mass, 0.0]])

        sol = scipy_integrate.solve_ivp(f, (ta, tb), y, method="Radau", rtol=rtol, atol=hydraulic_atol,
                                        jac=jac, dense_output=True)
        assert sol.success, sol.message
        hyd.append(sol.sol)
        y = sol.y[:, -1]
    starts = np.array([pc[0] for pc in pieces])

    def x2_at(s: float) -> float:
        if s <= 0.0:
            return x2_0
        i = int(np.searchsorted(starts, s, side="right")) - 1
        return float(hyd[i](s)[0])

    delay = cfg.delay
    t_end = steps * dt
    breaks = {_delay_image(delay, pc[0]) for pc in pieces} | {c.at for c in cfg.surfaces[1:]} | {t_end}
    breaks = sorted(b for b in breaks if 0.0 < b <= t_end)
    w0 = cfg.initial_vehicle_speed / p.wheel_radius if cfg.initial_wheel_speed is None else cfg.initial_wheel_speed
    z = np.array([w0, cfg.initial_vehicle_speed, 0.0, 0.0])
    wheel = []
    ta = 0.0
    for tb in breaks:
        if tb - ta < 1e-12:
            continue
        # The surface is constant inside a chunk (Radau also evaluates at the chunk's end).
        chunk_cfg = replace(cfg, surfaces=(SurfaceChange(0.0, cfg.surface_at(0.5 * (ta + tb))),))

        def g(t, zz, chunk_cfg=chunk_cfg):
            r = derivatives(chunk_cfg, t, (zz[0], zz[1], 0.0, 0.0, 0.0, zz[2]), 0.0, 0.0, x2_at(t - delay.at(t)))
            return [r[0], r[1], r[5], zz[0]]

        sol = scipy_integrate.solve_ivp(g, (ta, tb), z, method="Radau", rtol=rtol, atol=1e-11, dense_output=True)
        assert sol.success, sol.message
        wheel.append((ta, sol.sol))
        z = sol.y[:, -1]
        ta = tb
    wheel_starts = np.array([w[0] for w in wheel])
    times = np.arange(steps + 1) * dt
    out = np.zeros((steps + 1, 7))
    for n, t in enumerate(times):
        i = max(0, int(np.searchsorted(wheel_starts, t, side="left")) - 1)
        zz = wheel[i][1](t)
        if n == 0:
            yy = np.array([x2_0, 0.0, p.piston_area * x2_0 / p.caliper_stiffness])
        else:
            j = max(0, int(np.searchsorted(starts, t, side="left")) - 1)
            yy = hyd[j](t)
        out[n] = (zz[0], zz[1], yy[0], yy[1], yy[2], zz[2], zz[3])
    return Reference(times, out, x2_at)


ACCURACY_CASES = {
    # name: (config, steps at dt = 1 ms, crude_abs_commands keywords)
    "dry": (config((0.0, "dry"), d1=D1, d2=D2), 600, {}),
    "dry-to-wet": (config((0.0, "dry"), (0.2505, "wet"), d1=D1, d2=D2), 600, {}),
    "slow-dry": (config((0.0, "dry"), speed=6.0, d1=D1, d2=D2), 400,
                 {"block": 2, "max_pressure": 3e6, "modulated": (100, 130)}),
    "dry-8%-downhill": (config((0.0, "dry"), d1=D1, d2=D2, grade_percent=-8.0), 600, {}),
    "wet-12%-uphill": (config((0.0, "wet"), d1=D1, d2=D2, grade_percent=12.0), 600, {}),
}
ANGLE_TOL = 1e-4         # rad (1/1300 of a tooth pitch at 48 teeth; 0.7 µs at 134 rad/s)
DT = 1e-3
PRESSURE_TOL = 1e3       # Pa
WHEEL_TOL = 1e-3         # rad/s


@functools.cache
def accuracy_reference(name: str) -> tuple[PlantConfig, tuple, Reference]:
    """(config, commands, Radau reference) of one accuracy case, computed once per session."""
    cfg, steps, pattern = ACCURACY_CASES[name]
    commands = tuple(crude_abs_commands(cfg, steps, DT, **pattern))
    return cfg, commands, radau_reference(cfg, commands, DT)


@pytest.fixture(scope="module", params=sorted(ACCURACY_CASES))
def accuracy_case(request):
    return (request.param, *accuracy_reference(request.param))


def _errors(states: np.ndarray, ref: Reference) -> tuple[float, float]:
    return (float(np.max(np.abs(states[:, 2] - ref.states[:, 2]))),
            float(np.max(np.abs(states[:, 0] - ref.states[:, 0]))))


# --------------------------------------------------------------------------- accuracy

@pytest.mark.slow
def test_matches_radau_reference(accuracy_case):
    """|Δx2| ≤ 1 kPa and |Δω| ≤ 1e-3 rad/s at every 1 ms step against Radau (rtol 1e-10)."""
    name, cfg, commands, ref = accuracy_case
    # The comparison is meaningful only where the reference is smooth: no lock, no empty chamber.
    assert np.all(ref.states[:, 0] > 0.0) and np.all(ref.states[1:, 2] > 1e5), name
    slips = (ref.states[:, 1] - NOMINAL.wheel_radius * ref.states[:, 0]) / ref.states[:, 1]
    assert slips.max() > 0.3, "the pattern must brake past the friction peak"
    states, plant = run_plant(cfg, commands, DT)
    angles = run_angles(cfg, commands, DT)
    assert np.max(np.abs(angles - ref.states[:, 6])) <= ANGLE_TOL, name       # θ' = ω, with the sensors on
    pressure_error, wheel_error = _errors(states, ref)
    assert pressure_error <= PRESSURE_TOL, (name, pressure_error)
    assert wheel_error <= WHEEL_TOL, (name, wheel_error)
    assert np.max(np.abs(states[:, 1] - ref.states[:, 1])) <= 1e-4          # v, m/s
    piston_tol = PRESSURE_TOL * NOMINAL.piston_area / NOMINAL.caliper_stiffness      # x4, m: PRESSURE_TOL as travel
    assert np.max(np.abs(states[:, 4] - ref.states[:, 4])) <= piston_tol
    assert np.max(np.abs(states[:, 5] - ref.states[:, 5])) <= 1e-4          # distance, m
    # The modal caliper states and the wheel-cylinder pressure agree too.
    t_end = ref.times[-1]
    p_w_ref = ref.x2_at(t_end - cfg.delay.at(t_end))
    assert plant.truth().wheel_cylinder_pressure == pytest.approx(p_w_ref, abs=PRESSURE_TOL)


@pytest.mark.parametrize("change", ["delay +0.5 ms", "k_p +0.5 %", "inlet area +0.2 %", "exponential Euler",
                                    "one collocation pass"])
def test_the_accuracy_test_can_fail(change, monkeypatch):
    """Small but real errors in the plant exceed the tolerances against the same reference."""
    cfg, commands, ref = accuracy_reference("dry")
    if change == "delay +0.5 ms":
        wrong = replace(cfg, delay=replace(cfg.delay, mean=cfg.delay.mean + 5e-4))
    elif change == "k_p +0.5 %":
        wrong = replace(cfg, params=replace(cfg.params, brake_gain=cfg.params.brake_gain * 1.005))
    elif change == "inlet area +0.2 %":
        wrong = replace(cfg, params=replace(cfg.params, inlet_orifice_area=cfg.params.inlet_orifice_area * 1.002))
    else:
        # The hydraulic scheme, truncated: no pass freezes q over each 1 ms sub-step
        # (exponential Euler, 1st order); one pass leaves it 2nd order.
        import plant_sim.hydraulics as hydraulics
        monkeypatch.setattr(hydraulics, "COLLOCATION_PASSES", 0 if change == "exponential Euler" else 1)
        wrong = cfg
    states, _ = run_plant(wrong, commands, DT)
    pressure_error, wheel_error = _errors(states, ref)
    assert pressure_error > PRESSURE_TOL or wheel_error > WHEEL_TOL, (change, pressure_error, wheel_error)


def _critical_damping(p) -> float:
    """R_d at which the caliper's two non-zero eigenvalues coincide."""
    return 2.0 * math.sqrt(p.caliper_mass * (p.caliper_stiffness + p.piston_area ** 2 / p.chamber_compliance))


CALIPERS = {
    "nominal": NOMINAL,                                                   # −6667 ± 3950j rad/s
    "overdamped": replace(NOMINAL, caliper_damping=2.0e4),                # two real eigenvalues
    "critical": replace(NOMINAL, caliper_damping=_critical_damping(NOMINAL)),
}


@pytest.mark.parametrize("caliper", sorted(CALIPERS))
def test_modal_propagator_matches_expm(caliper):
    """The closed-form caliper modes and the collocation weights reproduce scipy.linalg.expm of the
    linear block driven by a quadratic valve flow, at the middle and end of a sub-step."""
    modes = caliper_modes(CALIPERS[caliper])
    m = np.array(modes.matrix)

    def key(z):
        return (round(z.real, 3), z.imag)

    assert np.allclose(sorted(np.linalg.eigvals(m), key=key), sorted(modes.eigenvalues, key=key),
                       rtol=1e-5, atol=1e-3)
    assert sum(modes.betas) == pytest.approx(1.0, abs=1e-12)
    y0 = np.array([3e6, 0.01, 1e-4])
    q0, qm, qe = 2.0e8, 1.7e8, -1.0e8          # the valve flow at τ = 0, h/2, h
    for h in (1e-6, 1e-4, 1e-3, 2e-2):
        a1 = (4 * qm - 3 * q0 - qe) / h        # q(τ) = q0 + a1·τ + a2·τ²
        a2 = 2 * (qe - 2 * qm + q0) / h ** 2
        for span in (0.5 * h, h):
            aug = np.zeros((6, 6))             # (y, q, q', q''/2 … as a chain)
            aug[:3, :3] = m * span
            aug[0, 3] = aug[3, 4] = aug[4, 5] = span
            exact = scipy_linalg.expm(aug) @ np.r_[y0, q0, a1, 2 * a2]
            u = modes.to_modes(*y0)
            out = []
            for s, b, uj in zip(modes.eigenvalues, modes.betas, u, strict=True):
                e, w0, wm, we = collocation_weights(s, b, span, h)
                out.append(e * uj + w0 * q0 + wm * qm + we * qe)
            ours = np.array(modes.from_modes(out[0].real, out[1], out[2]))
            assert ours[0] == pytest.approx(exact[0], rel=1e-9, abs=1e-3)
            assert ours[1] == pytest.approx(exact[1], rel=1e-6, abs=1e-11)
            assert ours[2] == pytest.approx(exact[2], rel=1e-6, abs=1e-14)


@pytest.mark.parametrize("caliper", ["overdamped", "critical"])
def test_other_calipers_settle_and_hold_like_the_nominal_one(caliper):
    """The general (real-mode) path: build, then hold; finite, static caliper, and as a 10× finer run."""
    params = CALIPERS[caliper]
    plant = Plant(PlantConfig(params=params, initial_vehicle_speed=20.0))
    fine = Plant(PlantConfig(params=params, initial_vehicle_speed=20.0))
    for k in range(60):
        command = BUILD if k < 15 else HOLD
        plant.step(command, DT)
        for _ in range(10):
            fine.step(command, DT / 10)
    x1, _v, x2, _x3, x4, _ = plant.state
    assert all(math.isfinite(x) for x in plant.state)
    assert x4 == pytest.approx(params.piston_area * x2 / params.caliper_stiffness, rel=1e-6)
    assert x2 == pytest.approx(fine.state[2], abs=50.0)
    assert x1 == pytest.approx(fine.state[0], abs=1e-3)


@pytest.mark.parametrize("grade", [0.0, 7.0, -4.0])
def test_derivatives_follow_the_reference_equations(grade):
    """``derivatives`` against a separate transcription of model-and-controller.md, at random
    points; on a grade θ: F_z = m·g·cos θ and m·v' = −μ·F_z − m·g·sin θ."""
    rng = np.random.default_rng(7)
    cfg = config((0.0, "wet"), d1=D1, d2=D2, grade_percent=grade)
    c, s_ = 1.0 / math.sqrt(1.0 + (grade / 100) ** 2), (grade / 100) / math.sqrt(1.0 + (grade / 100) ** 2)
    p = cfg.params
    wet = SURFACES["wet"]
    for _ in range(200):
        v = rng.uniform(0.5, 40.0)
        x1 = rng.uniform(0.0, 1.2) * v / p.wheel_radius
        x2 = rng.uniform(0.0, p.supply_pressure)
        x3 = rng.uniform(-0.05, 0.05)
        x4 = rng.uniform(0.0, 1e-3)
        t = rng.uniform(0.0, 5.0)
        d_in, d_out = rng.uniform(0.0, 1.0, 2)
        p_w = rng.uniform(0.0, 1e7)
        lam = min(max((v - 0.3 * x1) / v, 0.0), 1.0)
        mu = 0.82 * math.sin(2.3 * math.atan(12 * lam - 1.0 * (12 * lam - math.atan(12 * lam))))
        g2 = 0.7 * 8e-7 / 3.4e-13 * math.sqrt(2 * (1.5e7 - x2) / 850)
        g3 = 0.7 * 8e-7 / 3.4e-13 * math.sqrt(2 * x2 / 850)
        d1 = 10 * math.sin(6 * math.pi * t)
        d2 = (1.34045e7 * math.sin(3 * math.pi * t) + 8.0427e6 * math.sin(8 * math.pi * t + 1)
              + 5.3618e6 * math.sin(18 * math.pi * t + 2))
        expected = [
            mu * 400 * 9.81 * c * 0.3 / 0.6 - 3e-4 / 0.6 * p_w + d1,
            -mu * 9.81 * c - 9.81 * s_,
            -1.963e-3 / (0.75 * 3.4e-13) * x3 + g2 * d_in - g3 * d_out + d2,
            1.963e-3 * x2 - 1e4 / 0.75 * x3 - 3.37e7 * x4,
            x3 / 0.75,
            v,
        ]
        got = derivatives(cfg, t, (x1, v, x2, x3, x4, 0.0), d_in, d_out, p_w)
        if x1 == 0.0 and expected[0] < 0:
            expected[0] = 0.0
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-6)
        assert wet.friction(lam) == pytest.approx(mu, rel=1e-12)


# --------------------------------------------------------------------------- limits and steady states

def test_holding_valves_settles_the_caliper_statically():
    """Valves closed, no disturbance: x3 → 0, x4 → A·x2/k_e, and x2 (the volume) stays put."""
    plant = Plant(config(speed=20.0))
    for _ in range(25):
        plant.step(BUILD, DT)
    for _ in range(50):
        plant.step(HOLD, DT)
    _x1, _v, x2, x3, x4, _ = plant.state
    assert 3e6 < x2 < 7e6
    assert abs(x3) < 1e-9
    assert x4 == pytest.approx(NOMINAL.piston_area * x2 / NOMINAL.caliper_stiffness, rel=1e-8)
    # The fluid volume x2 + (A/C_f)·x4 is conserved while both valves are shut.
    before = plant.state
    for _ in range(100):
        plant.step(HOLD, DT)
    after = plant.state

    def volume(s):
        return s[2] + NOMINAL.piston_area / NOMINAL.chamber_compliance * s[4]

    assert volume(after) == pytest.approx(volume(before), rel=1e-10)
    assert after[2] == pytest.approx(before[2], rel=1e-9)


@pytest.mark.parametrize("d2", [(), D2], ids=["no-d2", "paper-d2"])
def test_open_inlet_fills_to_supply_pressure_and_never_beyond(d2):
    plant = Plant(config(speed=20.0, d2=d2))
    pressures = []
    for _ in range(300):
        plant.step(BUILD, DT)
        pressures.append(plant.state[2])
        assert plant.truth().wheel_cylinder_pressure <= NOMINAL.supply_pressure
    pressures = np.array(pressures)
    assert pressures.max() <= NOMINAL.supply_pressure
    assert pressures[-1] >= 0.999 * NOMINAL.supply_pressure
    if not d2:
        assert np.all(np.diff(pressures) >= -1e-6 * NOMINAL.supply_pressure)   # rising (caliper ripple aside)


@pytest.mark.parametrize("d2", [(), D2], ids=["no-d2", "paper-d2"])
def test_open_outlet_empties_the_chamber_and_never_below_zero(d2):
    plant = Plant(config(speed=20.0, d2=d2, initial_chamber_pressure=8e6))
    pressures = []
    for _ in range(300):
        plant.step(DUMP, DT)
        pressures.append(plant.state[2])
        assert plant.truth().wheel_cylinder_pressure >= 0.0
    pressures = np.array(pressures)
    assert pressures.min() >= 0.0
    if d2:
        # The disturbance keeps feeding the chamber: it settles where g3(x2) ≈ |d2| (≈ 0.1 MPa).
        assert pressures[-50:].max() < 2.5e5
    else:
        assert pressures[-1] < 1.0
        assert np.all(np.diff(pressures) <= 1e-6 * 8e6)


def test_a_high_pressure_on_a_slow_wheel_locks_it_at_exactly_zero():
    cfg = config(speed=5.0, d1=D1, d2=D2, initial_chamber_pressure=8e6)
    plant = Plant(cfg)
    locked_at = None
    speeds = []
    for k in range(400):
        plant.step(HOLD, DT)
        w, v = plant.state[:2]
        assert w >= 0.0
        if locked_at is None and w == 0.0:
            locked_at = k
        if locked_at is not None:
            assert w == 0.0, "a locked wheel stays locked while the brake holds"
            speeds.append(v)
    assert locked_at is not None and locked_at < 60
    truth = plant.truth()
    assert truth.slip == 1.0
    # Sliding: v' = −μ(1)·g exactly while v is above the slip floor.
    mu_lock = SURFACES["dry"].friction(1.0)
    speeds = np.array(speeds)
    sliding = speeds > 0.2
    decel = -np.diff(speeds[sliding]) / DT
    assert decel == pytest.approx(np.full(decel.shape, mu_lock * NOMINAL.gravity), rel=1e-9)


def test_a_released_brake_lets_a_locked_wheel_spin_up_again():
    plant = Plant(config(speed=15.0, initial_chamber_pressure=9e6))
    for _ in range(100):
        plant.step(HOLD, DT)
    assert plant.state[0] == 0.0
    for _ in range(300):
        plant.step(DUMP, DT)
    assert plant.truth().slip < 0.05
    assert plant.state[0] > 0.9 * plant.state[1] / NOMINAL.wheel_radius


def test_the_vehicle_comes_to_rest_cleanly():
    """Held brake from 3 m/s to standstill: finite, v and ω reach exactly 0 and stay there."""
    plant = Plant(config(speed=3.0, d1=D1, d2=D2, initial_chamber_pressure=5e6))
    distance = 0.0
    for _ in range(1000):
        plant.step(HOLD, DT)
        w, v, _x2, _x3, _x4, s = plant.state
        assert all(math.isfinite(x) for x in plant.state)
        assert v >= 0.0 and w >= 0.0
        assert s >= distance - 1e-12
        distance = s
    assert plant.state[1] == 0.0
    assert plant.state[0] == 0.0
    truth = plant.truth()
    assert 0.0 <= truth.slip <= 1.0 and math.isfinite(truth.friction)
    # Stopping distance from 3 m/s locked on dry: about v²/(2·μ(1)·g).
    assert distance == pytest.approx(3.0 ** 2 / (2 * SURFACES["dry"].friction(1.0) * 9.81), rel=0.05)


# --------------------------------------------------------------------------- delay

def test_wheel_cylinder_pressure_is_chamber_pressure_delayed_by_t_of_t():
    """truth().wheel_cylinder_pressure(t) equals the recorded x2 at t − T(t), T = 0.02 + 0.005·sin(0.5 t)."""
    dt = 1e-4
    cfg = config(speed=30.0, delay=DelaySchedule(), d2=D2)
    plant = Plant(cfg)
    times, x2s, pws = [0.0], [plant.state[2]], [plant.truth().wheel_cylinder_pressure]
    command = ValveCommand(0.25, 0.0)
    for _ in range(3000):
        plant.step(command, dt)
        times.append(plant.time)
        x2s.append(plant.reading().chamber_pressure)
        pws.append(plant.truth().wheel_cylinder_pressure)
    times, x2s, pws = map(np.array, (times, x2s, pws))
    delayed = times - np.array([cfg.delay.at(t) for t in times])
    before = delayed < 0.0
    assert np.all(pws[before] == cfg.initial_chamber_pressure)
    check = delayed > 2e-3          # away from the start-up caliper transient
    expected = np.interp(delayed[check], times, x2s)
    assert np.max(np.abs(pws[check] - expected)) < 50.0
    # …and not with a delay 0.2 ms off: the comparison discriminates.
    wrong = np.interp(delayed[check] - 2e-4, times, x2s)
    assert np.max(np.abs(pws[check] - wrong)) > 1e4


def test_constant_delay_on_the_step_grid_is_exact():
    cfg = config(speed=30.0, delay=DelaySchedule(mean=0.02, amplitude=0.0), d2=D2)
    plant = Plant(cfg)
    x2s = [plant.state[2]]
    rng = np.random.default_rng(3)
    for k in range(200):
        plant.step(ValveCommand(*rng.uniform(0, 0.6, 2)), DT)
        x2s.append(plant.state[2])
        if k + 1 >= 20:
            assert plant.truth().wheel_cylinder_pressure == pytest.approx(x2s[k + 1 - 20], rel=1e-9, abs=1e-6)


def test_zero_delay_and_steps_longer_than_the_delay_work():
    """p_w = x2 when T = 0; dt = 20 ms > T_min = 15 ms still reads the history it just wrote."""
    plant = Plant(config(delay=DelaySchedule(mean=0.0, amplitude=0.0)))
    for _ in range(10):
        plant.step(ValveCommand(0.3, 0.0), DT)
        assert plant.truth().wheel_cylinder_pressure == pytest.approx(plant.state[2], rel=1e-12)
    coarse, fine = Plant(config(d1=D1, d2=D2)), Plant(config(d1=D1, d2=D2))
    for k in range(25):
        command = ValveCommand(0.5, 0.0) if k < 3 else HOLD
        coarse.step(command, MAX_STEP)
        for _ in range(20):
            fine.step(command, DT)
    assert coarse.time == pytest.approx(fine.time)
    assert coarse.state[2] == pytest.approx(fine.state[2], abs=1e3)
    assert coarse.state[0] == pytest.approx(fine.state[0], abs=1e-2)
    assert coarse.state[1] == pytest.approx(fine.state[1], abs=1e-3)


@pytest.mark.parametrize("delay", [DelaySchedule(), DelaySchedule(mean=0.0, amplitude=0.0),
                                   DelaySchedule(mean=0.004, amplitude=0.001, frequency=20.0)],
                         ids=["paper", "zero", "shorter-than-a-step"])
def test_the_history_reads_ahead_without_changing_a_bit(delay, monkeypatch):
    """PressureHistory.pressure_integrals remembers its last point and segment (the next read
    usually starts there); a run that forgets both before every read is identical, bit for bit,
    also where new segments land on the remembered point (zero delay) or the step is longer
    than the delay."""
    from plant_sim.history import PressureHistory

    rng = np.random.default_rng(5)
    commands = [ValveCommand(*rng.choice([0.0, 0.4, 1.0], 2)) for _ in range(300)]
    dts = rng.choice([1e-3, 2.5e-3, 7e-3], len(commands))
    cfg = config(speed=20.0, d1=D1, d2=D2, delay=delay)

    def run() -> list:
        plant = Plant(cfg)
        out = []
        for command, dt in zip(commands, dts, strict=True):
            plant.step(command, float(dt))
            out.append(plant.state)
        return out

    remembering = run()
    read = PressureHistory.pressure_integrals

    def forgetful(self, *args):
        self._last_read = (math.nan, math.nan, math.nan)
        self._hint = 0
        return read(self, *args)

    monkeypatch.setattr(PressureHistory, "pressure_integrals", forgetful)
    assert run() == remembering


def test_history_stays_bounded():
    plant = Plant(config(d2=D2))
    sizes = []
    for k in range(5000):
        plant.step(ValveCommand(0.1 * (k % 3), 0.05 * (k % 2)), DT)
        sizes.append(plant.history_segments)
    assert max(sizes[1000:]) <= max(sizes[:1000]) + 1
    assert max(sizes) < 1000


# --------------------------------------------------------------------------- rolling and braking

def test_free_rolling_keeps_zero_slip():
    plant = Plant(config(speed=25.0))          # x2(0) = 0.01 Pa: a brake torque of 3 µN·m
    for _ in range(500):
        plant.step(HOLD, DT)
        assert plant.truth().slip < 1e-9
    w, v, *_, s = plant.state
    assert v == pytest.approx(25.0, rel=1e-9)
    assert w == pytest.approx(25.0 / NOMINAL.wheel_radius, rel=1e-9)
    assert s == pytest.approx(25.0 * 0.5, rel=1e-9)
    empty = Plant(config(speed=25.0, initial_chamber_pressure=0.0))
    for _ in range(500):
        empty.step(HOLD, DT)
    assert empty.truth().slip == 0.0 and empty.truth().friction == 0.0
    assert empty.state[1] == 25.0


def test_free_rolling_with_the_wheel_disturbance_stays_near_zero_slip():
    plant = Plant(config(speed=25.0, d1=D1))
    for _ in range(1000):
        plant.step(HOLD, DT)
        assert plant.truth().slip < 5e-3
    assert plant.state[1] > 25.0 - 0.05


def test_braking_decelerates_the_vehicle_by_mu_g():
    plant = Plant(config(speed=30.0))
    for _ in range(15):
        plant.step(ValveCommand(0.4, 0.0), DT)
    for _ in range(25):                          # let the pressure reach the wheel
        plant.step(HOLD, DT)
    energy = 0.5 * NOMINAL.quarter_mass * plant.state[1] ** 2
    for _ in range(150):
        before = plant.truth()
        plant.step(HOLD, 1e-4)
        after = plant.truth()
        decel = (before.vehicle_speed - after.vehicle_speed) / 1e-4
        assert decel == pytest.approx(0.5 * (before.friction + after.friction) * NOMINAL.gravity, rel=1e-3, abs=1e-6)
        assert after.vehicle_speed <= before.vehicle_speed
        new_energy = 0.5 * NOMINAL.quarter_mass * after.vehicle_speed ** 2
        assert new_energy <= energy
        energy = new_energy
    assert plant.truth().friction > 0.3


@pytest.mark.parametrize("grade", [-6.0, 4.0])
def test_free_rolling_on_a_grade_follows_the_slope(grade):
    """m·v' = −μ·F_z − m·g·sin θ, F_z = m·g·cos θ. Downhill the vehicle pulls the wheel along
    through a small braking slip, which gives the wheel's inertia its share:
    v' = −g·sin θ·m/(m + J/Φ²). Uphill the wheel would turn faster than the vehicle rolls, a
    negative slip, which the model clips to 0 (no traction force, as the paper's λ ∈ [0, 1]):
    the vehicle slows at g·sin θ and the wheel keeps its speed."""
    plant = Plant(config(speed=25.0, grade_percent=grade, initial_chamber_pressure=0.0))
    for _ in range(300):                       # settle the rolling slip
        plant.step(HOLD, DT)
    w0, v0, t0 = plant.state[0], plant.state[1], plant.time
    for _ in range(1000):
        plant.step(HOLD, DT)
        assert abs(plant.truth().slip) < 1e-3
    theta = math.atan(grade / 100.0)
    p = NOMINAL
    rate = (plant.state[1] - v0) / (plant.time - t0)
    if grade < 0:
        share = p.quarter_mass / (p.quarter_mass + p.wheel_inertia / p.wheel_radius ** 2)
        assert rate == pytest.approx(-p.gravity * math.sin(theta) * share, rel=2e-3)
    else:
        assert rate == pytest.approx(-p.gravity * math.sin(theta), rel=1e-9)
        assert plant.state[0] == w0


@pytest.mark.parametrize("grade", [-10.0, 0.0, 10.0])
def test_a_locked_wheel_on_a_grade_decelerates_by_mu_g_cos_plus_g_sin(grade):
    plant = Plant(config(speed=20.0, grade_percent=grade, initial_chamber_pressure=1.2e7))
    for _ in range(100):
        plant.step(BUILD, DT)
    assert plant.state[0] == 0.0
    before, v0 = plant.truth(), plant.state[1]
    plant.step(BUILD, DT)
    theta = math.atan(grade / 100.0)
    decel = (v0 - plant.state[1]) / DT
    assert decel == pytest.approx(before.friction * NOMINAL.gravity * math.cos(theta)
                                  + NOMINAL.gravity * math.sin(theta), rel=1e-9)


def test_before_the_onset_the_valves_move_nothing_and_after_it_the_brake_is_the_same():
    """The lead-in: the run starts at t = −onset; no supply pressure, so an open inlet and d2
    leave the chamber at x2(0) and the wheel rolls free. From the onset the brake acts as on
    a plant started there in the lead-in's final state (no residue of the lead-in)."""
    onset = 0.4
    lead = Plant(config(speed=30.0, d2=D2, brake_onset=onset))
    assert lead.time == -onset and not lead.braking
    for _ in range(400):
        lead.step(BUILD, DT)
        assert lead.state[2] == 0.01 and lead.truth().wheel_cylinder_pressure == 0.01
        assert lead.truth().slip < 1e-9
    assert abs(lead.time) < 1e-12 and not lead.braking
    w, v, *_ = lead.state
    fresh = Plant(config(speed=v, initial_wheel_speed=w, d2=D2))
    rng = np.random.default_rng(4)
    for k in range(300):
        command = ValveCommand(float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.0, 0.5)) if k > 30 else 0.0)
        lead.step(command, DT)
        fresh.step(command, DT)
        assert lead.braking
        for a, b in zip(lead.state[:5], fresh.state[:5], strict=True):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-9)
    assert lead.state[2] > 1e5


def test_surface_changes_take_effect_on_time():
    plant = Plant(config((0.0, "dry"), (0.0105, "snow"), (0.02, "wet")))
    names = []
    for _ in range(30):
        names.append(plant.surface.name)
        plant.step(HOLD, DT)
    assert names[:11] == ["dry"] * 11
    assert names[11:20] == ["snow"] * 9
    assert names[20:] == ["wet"] * 10
    assert plant.truth().surface_code == SURFACES["wet"].code


# --------------------------------------------------------------------------- API

def test_duties_outside_their_range_are_clipped():
    a, b = Plant(config(d2=D2)), Plant(config(d2=D2))
    for _ in range(30):
        a.step(ValveCommand(1.7, -0.4), DT)
        b.step(ValveCommand(1.0, 0.0), DT)
    assert a.state == b.state


@pytest.mark.parametrize("dt", [0.0, -1e-3, 0.021, math.nan])
def test_step_rejects_a_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        Plant(config()).step(HOLD, dt)


def test_step_rejects_a_non_finite_duty():
    with pytest.raises(ValueError, match="duties"):
        Plant(config()).step(ValveCommand(math.nan, 0.0), DT)


def test_readings_truth_and_state_agree():
    cfg = config(speed=30.0, initial_wheel_speed=99.0, initial_chamber_pressure=1e5)
    plant = Plant(cfg)
    assert plant.reading().wheel_speed == 99.0 and plant.reading().vehicle_speed == 30.0
    assert plant.reading().chamber_pressure == 1e5
    reading = plant.step(ValveCommand(0.5, 0.0), DT)
    assert reading == plant.reading()
    w, v, x2, x3, x4, s = plant.state
    truth = plant.truth()
    assert (reading.wheel_speed, reading.vehicle_speed, reading.chamber_pressure) == (w, v, x2)
    assert (truth.caliper_momentum, truth.caliper_displacement, truth.distance) == (x3, x4, s)
    assert truth.time == plant.time == pytest.approx(DT)
    assert truth.slip == pytest.approx((v - NOMINAL.wheel_radius * w) / v, rel=1e-12)
    assert truth.friction == SURFACES["dry"].friction(truth.slip)


def test_friction_slope_bound_bounds_the_slope():
    for surface in SURFACES.values():
        bound = friction_slope_bound(surface)
        lam = np.linspace(0.0, 1.0, 100001)
        mu = np.array([surface.friction(x) for x in lam])
        assert np.max(np.abs(np.diff(mu) / np.diff(lam))) <= bound
        assert bound < 1.1 * np.max(np.abs(np.diff(mu) / np.diff(lam)))


@pytest.mark.parametrize("grade", [0.0, -6.0, 9.0])
def test_the_wheels_inlined_friction_is_the_magic_formula(grade):
    """The wheel's RK4 inlines μ(λ) in its four stages (the plant's hottest code); on many
    surfaces, slips and speeds one step equals sub-steps of ``rk4_step``, which calls
    ``magic_formula``, bit for bit (no brake, no d1: the forcing is exactly zero), on a
    level road and on grades, the wheel angle (recorded with the production sensors) too."""
    from plant_sim.sensors import SensorsConfig

    rng = np.random.default_rng(11)
    surfaces = list(SURFACES.values()) + [
        Surface(f"random-{i}", B=rng.uniform(1.0, 30.0), C=rng.uniform(0.5, 2.5), D=rng.uniform(0.1, 1.5),
                E=rng.uniform(-3.0, 1.0), slip_target=0.1)
        for i in range(40)]
    dt = 2e-4
    theta = math.atan(grade / 100.0)
    cw = NOMINAL.normal_force * math.cos(theta) * NOMINAL.wheel_radius / NOMINAL.wheel_inertia
    g_cos, g_sin = NOMINAL.gravity * math.cos(theta), NOMINAL.gravity * math.sin(theta)
    compared = 0
    for surface in surfaces:
        coefficients = (surface.B, surface.C, surface.D, surface.E)
        for k in range(25):
            v0 = float(rng.uniform(3.0, 45.0))
            slip = float(rng.choice([rng.uniform(-0.2, 0.0), rng.uniform(0.05, 1.0)]))
            w0 = (1.0 - slip) * v0 / NOMINAL.wheel_radius
            sensors = SensorsConfig("production") if k % 2 else SensorsConfig()
            plant = Plant(PlantConfig(surfaces=(SurfaceChange(0.0, surface),), initial_vehicle_speed=v0,
                                      initial_wheel_speed=w0, initial_chamber_pressure=0.0, grade_percent=grade,
                                      sensors=sensors))
            plant.step(HOLD, dt)
            n = plant.friction_evaluations // 4
            w, v, distance, angle = w0, v0, 0.0, 0.0
            signs = {v - NOMINAL.wheel_radius * w > 0.0}
            for _ in range(n):
                w, v, travel, turn = rk4_step(w, v, dt / n, 0.0, 0.0, coefficients, NOMINAL.wheel_radius, cw,
                                              g_cos, g_sin)
                distance += travel
                angle += turn
                signs.add(v - NOMINAL.wheel_radius * w > 0.0)
            if len(signs) > 1:
                continue                   # the slip crossed 0: the plant split that sub-step
            state = plant.state
            assert (state[0], state[1], state[5]) == (w, v, distance), (surface, v0, slip)
            if sensors.production:
                assert plant.wheel_angle == angle
            compared += 1
    assert compared > 0.9 * 25 * len(surfaces)


# --------------------------------------------------------------------------- properties

@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(
    surface=st.sampled_from(sorted(SURFACES)),
    speed=st.floats(0.2, 45.0),
    pressure=st.floats(0.0, 1.5e7),
    dt=st.floats(1e-4, MAX_STEP),
    commands=st.lists(st.tuples(st.floats(-0.5, 1.5), st.floats(-0.5, 1.5), st.integers(1, 40)),
                      min_size=1, max_size=12),
)
def test_random_valve_sequences_keep_the_plant_physical(surface, speed, pressure, dt, commands):
    plant = Plant(config((0.0, surface), speed=speed, d1=D1, d2=D2, initial_chamber_pressure=pressure))
    p0 = NOMINAL.supply_pressure
    last_v, last_s = speed, 0.0
    for d_in, d_out, repeat in commands:
        for _ in range(repeat):
            plant.step(ValveCommand(d_in, d_out), dt)
            w, v, x2, _x3, _x4, s = plant.state
            truth = plant.truth()
            assert all(math.isfinite(x) for x in plant.state)
            assert 0.0 <= truth.slip <= 1.0
            assert math.isfinite(truth.friction) and 0.0 <= truth.friction <= SURFACES[surface].D
            assert 0.0 <= x2 <= p0 and 0.0 <= truth.wheel_cylinder_pressure <= p0
            assert w >= 0.0 and 0.0 <= v <= last_v + 1e-12
            assert s >= last_s - 1e-9
            last_v, last_s = v, s
