"""The production sensors (plant_sim.sensors): each model's statistics match its parameters
(noise σ, offset and bias, lag, tooth pitch error, quantisation), the tone wheel's edges
are where the wheel angle reaches a tooth, a run is a function of its seed, and the frame
carries what the models give (widths, ranges, no vehicle speed)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from abs_common.busload import BUDGET_PERCENT, bus_load
from abs_common.codec import default_codec
from abs_common.errors import ConfigError
from abs_common.frames import SENSOR_PRESETS, ProductionReading, SensorReading, ValveCommand
from abs_common.params import NOMINAL, SURFACES
from plant_sim.config import PlantConfig, SurfaceChange
from plant_sim.model import Plant
from plant_sim.scenario import load_scenario, scenario_from_dict
from plant_sim.sensors import (PRESET_ONSET, FirstOrderLag, ProductionSensors, SensorsConfig, ToneWheel,
                               hermite_crossing, wire_limits)

HOLD = ValveCommand(0.0, 0.0)
LIMITS = wire_limits()


def sensors(x2: float = 0.0, force: float = 0.0, **keys) -> ProductionSensors:
    """The production sensors alone, at t = 0, fed by hand."""
    return ProductionSensors(SensorsConfig("production", **keys), LIMITS, start=0.0, gravity=9.81, grade_sin=0.0,
                             x2=x2, specific_force=force)


def feed(model: ProductionSensors, x2: list[float], v: list[float], dt: float = 1e-3) -> list[ProductionReading]:
    """Samples for an input path: chamber pressure x2[k] and vehicle speed v[k] at step k's end."""
    out = []
    knots = [(0.0, 0.0, 0.0), (dt, 0.0, 0.0)]          # the wheel does not turn
    for k in range(len(x2)):
        out.append(model.sample(knots, (k + 1) * dt, x2[k], v[k - 1] if k else v[0], v[k], dt))
    return out


# --------------------------------------------------------------------------- pressure

@settings(max_examples=12, deadline=None)
@given(noise_lsb=st.floats(1.0, 30.0), offset=st.floats(-2e5, 2e5), bits=st.integers(8, 12),
       pressure=st.floats(2e6, 1.8e7), seed=st.integers(0, 2**32))
def test_the_pressure_sensor_reads_offset_and_noise_of_its_parameters_on_its_adc_grid(noise_lsb, offset, bits,
                                                                                       pressure, seed):
    """Noise of at least an LSB (it dithers the ADC): the error's mean is the offset, its σ
    that of the noise and the quantisation together, every reading an ADC code."""
    n = 6000
    lsb = 25e6 / (2**bits - 1)
    noise = min(noise_lsb * lsb, 1e6)
    model = sensors(pressure, pressure_noise_pa=noise, pressure_offset_pa=offset, pressure_adc_bits=bits,
                    seed=seed)
    readings = np.array([r.brake_pressure for r in feed(model, [pressure] * n, [10.0] * n)])
    codes = readings / lsb
    assert np.all(np.abs(codes - np.round(codes)) < 1e-6)                # on the ADC's grid
    error = readings - pressure
    expected_sd = math.sqrt(noise**2 + lsb**2 / 12.0)                    # noise and quantisation
    assert abs(error.mean() - offset) < 5.0 * expected_sd / math.sqrt(n) + 0.05 * lsb
    assert abs(error.std() / expected_sd - 1.0) < 0.06


@pytest.mark.parametrize("bits", [8, 10, 12])
def test_without_noise_the_adc_reads_the_nearest_code(bits):
    lsb = 25e6 / (2**bits - 1)
    x2 = list(np.linspace(0.0, 2.4e7, 777))
    model = sensors(x2[0], pressure_noise_pa=0.0, pressure_offset_pa=12345.0, pressure_lag_s=0.0,
                    pressure_adc_bits=bits)
    readings = np.array([r.brake_pressure for r in feed(model, x2, [10.0] * len(x2))])
    error = readings - (np.array(x2) + 12345.0)
    assert np.all(np.abs(error) <= lsb / 2 + 1e-6)
    assert np.abs(error).max() > 0.4 * lsb                   # the quantisation is there


def test_the_pressure_adc_clips_to_its_range():
    model = sensors(0.0, pressure_offset_pa=-1e5, pressure_noise_pa=0.0)
    assert {r.brake_pressure for r in feed(model, [0.0] * 50, [0.0] * 50)} == {0.0}
    model = sensors(3e7, pressure_noise_pa=0.0)
    assert {round(r.brake_pressure, 3) for r in feed(model, [3e7] * 50, [0.0] * 50)} == {25e6}


@pytest.mark.parametrize("lag", [5e-4, 2e-3, 1e-2])
@pytest.mark.parametrize("dt", [1e-4, 1e-3, 4e-3])
def test_the_first_order_lag_lags_a_ramp_by_tau_and_answers_a_step_as_one_minus_exp(lag, dt):
    rate = 1e9                                               # Pa/s
    lagged = FirstOrderLag(lag, 0.0)
    n = round(20 * lag / dt) + 5
    ys = [lagged.step(rate * (k + 1) * dt, dt) for k in range(n)]
    t_end = n * dt
    assert ys[-1] == pytest.approx(rate * (t_end - lag), rel=1e-9)     # exactly τ behind, at any dt
    step = FirstOrderLag(lag, 0.0)
    out = [step.step(1.0, dt) for _ in range(n)]
    for k in (0, n // 3, n - 1):
        t = (k + 1) * dt
        # the first sample of a step sees a ramp from 0 to 1 over dt (first-order hold)
        exact = 1.0 - lag / dt * (1.0 - math.exp(-dt / lag)) * math.exp(-(t - dt) / lag)
        assert out[k] == pytest.approx(exact, abs=1e-12)


def test_a_zero_lag_passes_the_input_through():
    lagged = FirstOrderLag(0.0, 3.0)
    assert [lagged.step(x, 1e-3) for x in (1.0, 5.0, -2.0)] == [1.0, 5.0, -2.0]


def test_the_pressure_reading_lags_the_chamber_by_its_lag():
    """On the sensor model: a pressure ramp is read τ late (noise and offset off, 12 bits)."""
    lag = 4e-3
    model = sensors(0.0, pressure_noise_pa=0.0, pressure_offset_pa=0.0, pressure_lag_s=lag)
    rate = 2e8
    x2 = [rate * (k + 1) * 1e-3 for k in range(60)]
    readings = feed(model, x2, [10.0] * 60)
    assert readings[-1].brake_pressure == pytest.approx(rate * (60e-3 - lag), abs=25e6 / 4095)


# --------------------------------------------------------------------------- accelerometer

@settings(max_examples=12, deadline=None)
@given(noise=st.floats(0.005, 0.5), bias=st.floats(-0.3, 0.3), decel=st.floats(-9.0, 2.0),
       seed=st.integers(0, 2**32), grade=st.floats(-0.1, 0.1))
def test_the_accelerometer_reads_the_specific_force_plus_its_bias_and_noise(noise, bias, decel, seed, grade):
    n = 6000
    dt = 1e-3
    model = ProductionSensors(SensorsConfig("production", accel_noise=noise, accel_bias=bias, seed=seed), LIMITS,
                              start=0.0, gravity=9.81, grade_sin=grade, x2=0.0, specific_force=decel + 9.81 * grade)
    v = [30.0 + decel * (k + 1) * dt for k in range(n)]
    readings = np.array([r.longitudinal_acceleration for r in feed(model, [0.0] * n, v, dt)])[10:]
    truth = decel + 9.81 * grade                      # a_x + g·sin θ
    assert abs(readings.mean() - (truth + bias)) < 5.0 * noise / math.sqrt(readings.size) + 1e-9
    assert abs(readings.std() / noise - 1.0) < 0.06


def test_the_accelerometer_lags_a_change_of_deceleration_by_its_lag():
    lag = 5e-3
    dt = 1e-3
    model = sensors(accel_noise=0.0, accel_bias=0.0, accel_lag_s=lag)
    v = [30.0] * 10 + [30.0 - 8.0 * (k + 1) * dt for k in range(100)]
    readings = [r.longitudinal_acceleration for r in feed(model, [0.0] * 110, v, dt)]
    # step to −8 m/s² at sample 10 (its step-mean: the decimating sensor), then 1 − e^(−t/τ)
    for k in (12, 15, 30):
        t = (k - 10) * dt
        exact = -8.0 * (1.0 - lag / dt * (1.0 - math.exp(-dt / lag)) * math.exp(-t / lag))
        assert readings[k] == pytest.approx(exact, abs=1e-9)


# --------------------------------------------------------------------------- the tone wheel

@settings(max_examples=30, deadline=None)
@given(teeth=st.integers(4, 100), sigma=st.floats(0.0, 0.05), seed=st.integers(0, 2**32))
def test_the_tone_wheels_pitches_close_the_circle_with_zero_mean_error(teeth, sigma, seed):
    wheel = ToneWheel(teeth, sigma, np.random.default_rng(seed))
    pitches = np.array(wheel.pitches())
    assert pitches.sum() == pytest.approx(2 * math.pi, abs=1e-12)
    errors = pitches / (2 * math.pi / teeth) - 1.0
    assert abs(errors.mean()) < 1e-12
    assert 0.0 <= wheel.phase < pitches[-1] + 1e-15


@pytest.mark.parametrize("sigma", [0.001, 0.003, 0.01])
def test_the_tooth_pitch_errors_have_the_sigma_of_their_parameter(sigma):
    """Pooled over many wheels, the relative pitch error's σ is σ·√(1 − 1/N) (zero mean per wheel)."""
    teeth = 48
    errors = np.concatenate([np.array(ToneWheel(teeth, sigma, np.random.default_rng(seed)).pitches())
                             / (2 * math.pi / teeth) - 1.0 for seed in range(400)])
    expected = sigma * math.sqrt(1.0 - 1.0 / teeth)
    assert abs(errors.std() / expected - 1.0) < 0.03


def test_hermite_crossing_is_exact_on_a_cubic():
    rng = np.random.default_rng(5)
    for _ in range(200):
        a, b, c = rng.uniform(50, 150), rng.uniform(-200, 200), rng.uniform(-1e4, 1e4)
        ta, tb = 0.3, 0.3 + rng.uniform(1e-4, 2e-3)

        def theta(t, a=a, b=b, c=c, ta=ta):
            return a * (t - ta) + b * (t - ta) ** 2 + c * (t - ta) ** 3

        def slope(t, a=a, b=b, c=c, ta=ta):
            return a + 2 * b * (t - ta) + 3 * c * (t - ta) ** 2

        if slope(tb) <= 0:
            continue
        t_true = ta + rng.uniform(0.01, 1.0) * (tb - ta)
        target = theta(t_true)
        got = hermite_crossing(ta, tb, theta(ta), theta(tb), slope(ta), slope(tb), target)
        assert got == pytest.approx(t_true, abs=1e-13)


def test_the_edges_are_where_the_angle_reaches_each_tooth_and_repeat_every_revolution():
    """A wheel turning at θ(t) = ω·t + ½·α·t² (given as knots): each edge is at the analytic
    time of its tooth's angle, and the edge intervals repeat every revolution."""
    teeth = 12
    wheel = ToneWheel(teeth, 0.01, np.random.default_rng(3))
    omega, alpha = 100.0, -40.0

    def theta(t):
        return omega * t + 0.5 * alpha * t * t

    def rate(t):
        return omega + alpha * t

    edges = []
    dt, h = 1e-3, 2.5e-4
    for k in range(300):
        knots = [(k * dt + i * h, theta(k * dt + i * h), rate(k * dt + i * h)) for i in range(5)]
        before = wheel.count
        wheel.advance(knots)
        if wheel.count > before:
            edges.append((wheel.count, wheel.last_edge))
    offsets = np.array(wheel.offsets)
    for count, t_edge in edges:
        k = count - 1
        angle = wheel.phase + (k // teeth) * 2 * math.pi + offsets[k % teeth]
        t_exact = (-omega + math.sqrt(omega * omega + 2 * alpha * angle)) / alpha
        assert t_edge == pytest.approx(t_exact, abs=1e-12)
    assert sum(1 for _ in edges) > 2 * teeth


def test_at_constant_speed_the_frame_gives_the_edge_count_and_age_on_the_timer_grid():
    """A free-rolling wheel (no disturbances) turns at a constant ω: count and age of every
    sample are the tooth angles' times latched by the capture timer (50 µs here)."""
    v0 = 20.0
    config = PlantConfig(surfaces=(SurfaceChange(0.0, SURFACES["dry"]),), initial_vehicle_speed=v0,
                         sensors=SensorsConfig("production", edge_timer_us=50, wheel_teeth=48, seed=9))
    plant = Plant(config)
    omega = v0 / NOMINAL.wheel_radius
    wheel = plant._sensors.wheel                            # the model's own tooth angles
    offsets = np.array(wheel.offsets)
    res = 50e-6
    checked = 0
    for k in range(1, 400):
        reading = plant.step(HOLD, 1e-3)
        t = k * 1e-3
        angles = wheel.phase + np.arange(0, 200)[:, None] * 2 * math.pi + offsets[None, :]
        times = np.sort(angles.ravel()) / omega
        passed = times[times <= t]
        assert reading.wheel_edge_count == passed.size % 256
        if passed.size:
            newest = passed[-1]
            if abs(newest / res - round(newest / res)) < 1e-6:
                continue                                    # on a tick boundary: either tick is right
            ticks = round(t / res) - math.floor(newest / res)
            assert reading.wheel_edge_age == pytest.approx(ticks * res, abs=1e-12)
            assert round(reading.wheel_edge_age / res, 6).is_integer()
            checked += 1
    assert checked > 300


def test_a_locked_wheel_gives_no_edges_and_the_age_saturates():
    config = PlantConfig(surfaces=(SurfaceChange(0.0, SURFACES["dry"]),), initial_vehicle_speed=5.0,
                         initial_wheel_speed=0.0, initial_chamber_pressure=1.2e7, sensors=SensorsConfig("production"))
    plant = Plant(config)
    readings = [plant.step(ValveCommand(1.0, 0.0), 1e-3) for _ in range(200)]
    assert {r.wheel_edge_count for r in readings} == {0}
    assert {r.wheel_edge_age for r in readings} == {LIMITS.edge_age_max}


# --------------------------------------------------------------------------- the plant's sensors

def production_paper(**keys) -> PlantConfig:
    sc = load_scenario("paper-production")
    return replace(sc.plant, sensors=replace(sc.plant.sensors, **keys))


def test_the_same_seed_gives_the_same_readings_and_another_seed_others():
    commands = [ValveCommand(0.4 if k % 40 < 15 else 0.0, 0.1 if k % 40 > 30 else 0.0) for k in range(1600)]

    def run(seed: int) -> list[ProductionReading]:
        plant = Plant(production_paper(seed=seed))
        return [plant.reading()] + [plant.step(c, 1e-3) for c in commands]

    assert run(4) == run(4)
    assert run(4) != run(5)


def test_reading_does_not_draw_noise():
    plant = Plant(production_paper())
    first = plant.reading()
    assert plant.reading() == first
    stepped = plant.step(HOLD, 1e-3)
    assert plant.reading() == stepped == plant.reading()


def test_the_sensors_change_no_state_of_the_plant_by_a_bit():
    """The angle, the knots and the sensor models read the state and never write it: the same
    commands give the same (ω, v, x2, x3, x4, distance) with the ideal and the production
    sensors, bit for bit (the grade and the lead-in as in paper-production)."""
    cfg = production_paper()
    ideal = Plant(replace(cfg, sensors=SensorsConfig()))
    production = Plant(cfg)
    rng = np.random.default_rng(2)
    for k in range(3000):
        command = ValveCommand(float(rng.uniform(0, 1)) if k % 7 else 0.0, float(rng.uniform(0, 0.3)))
        a = ideal.step(command, 1e-3)
        b = production.step(command, 1e-3)
        assert isinstance(a, SensorReading) and isinstance(b, ProductionReading)
        assert ideal.state == production.state
        assert ideal.time == production.time


def test_in_the_lead_in_the_sensors_read_their_offset_and_bias():
    """Free rolling, no pedal: the chamber holds x2(0) = 0.01 Pa, so the pressure reads its offset
    (plus noise); no friction (zero slip, no d1 here), so the accelerometer reads its bias."""
    cfg = replace(production_paper(seed=11), d1=(), brake_onset=5.0, grade_percent=0.0)
    plant = Plant(cfg)
    readings = [plant.step(ValveCommand(1.0, 0.0), 1e-3) for _ in range(4900)]
    assert not plant.braking and plant.state[2] == 0.01
    pressure = np.array([r.brake_pressure for r in readings])
    accel = np.array([r.longitudinal_acceleration for r in readings])
    assert abs(pressure.mean() - 30e3) < 5 * 20e3 / math.sqrt(pressure.size) + 25e6 / 4095 / 2
    assert abs(accel.mean() - 0.1) < 5 * 0.05 / math.sqrt(accel.size)


# --------------------------------------------------------------------------- configuration

@pytest.mark.parametrize("key, value, expected", [
    ("wheel_teeth", 101, "an integer in [4, 100]"),
    ("wheel_teeth", 2.5, "an integer in [4, 100]"),
    ("tooth_pitch_error", -0.1, "[0, 0.05]"),
    ("edge_timer_us", 0, "an integer in [1, 1000]"),
    ("pressure_adc_bits", 16, "an integer in [8, 12]"),
    ("pressure_noise_pa", -1.0, "[0, 1e+06]"),
    ("accel_lag_s", 1.0, "[0, 0.1]"),
    ("seed", -1, "an integer"),
    ("preset", "exact", "one of ideal, production"),
])
def test_a_bad_sensor_value_names_its_key_and_range(key, value, expected):
    import re

    table = {"preset": "production", key: value}
    with pytest.raises(ConfigError, match=rf"sensors\.{key}: expected .*{re.escape(expected)}"):
        SensorsConfig.from_table(table)


def test_the_ideal_preset_takes_no_sensor_keys_and_unknown_keys_are_named():
    with pytest.raises(ConfigError,
                       match=r"sensors\.accel_bias: expected no sensor parameters with preset = \"ideal\""):
        SensorsConfig.from_table({"preset": "ideal", "accel_bias": 0.2})
    with pytest.raises(ConfigError, match=r"sensors\.teeth: expected one of .*unknown key"):
        SensorsConfig.from_table({"preset": "production", "teeth": 48})


def test_each_preset_has_its_default_onset_and_the_table_round_trips():
    assert SENSOR_PRESETS == ("ideal", "production") and PRESET_ONSET == {"ideal": 0.0, "production": 1.0}
    config = SensorsConfig("production", wheel_teeth=60, seed=7)
    assert SensorsConfig.from_table(config.to_table()) == config
    assert SensorsConfig().to_table() == {"preset": "ideal"}
    base = {"initial": {"vehicle_speed": 30.0}, "surfaces": [{"at": 0.0, "name": "dry"}]}
    assert scenario_from_dict({**base, "sensors": {"preset": "production"}}).plant.brake_onset == 1.0
    assert scenario_from_dict(base).plant.brake_onset == 0.0


# --------------------------------------------------------------------------- the frame

def test_the_production_frame_carries_no_speed_and_its_fields_fit_their_ranges():
    codec = default_codec()
    name = codec.sensor_frame("production")
    assert name == "ProductionSensors" and codec.sensor_frame("ideal") == "PlantSensors"
    signals = set(codec.signals(name))
    assert signals == {"wheel_edge_count", "wheel_edge_age", "brake_pressure", "longitudinal_acceleration"}
    for preset in SENSOR_PRESETS:
        for message in codec.preset_messages(preset):
            if codec.database.get_message_by_name(message).senders == ["PLANT"] and message != "PlantTruth":
                if preset == "production":
                    assert not {"vehicle_speed", "ground_speed"} & set(codec.signals(message)), message
    # The 8-bit count cannot wrap within a step: 100 teeth at 600 rad/s in the longest step (20 ms).
    count = codec.message(name).get_signal_by_name("wheel_edge_count")
    w_max = codec.signal_range("PlantSensors", "wheel_speed")[1]
    assert w_max * 100 / (2 * math.pi) * 0.02 < 2 ** count.length
    assert LIMITS.edge_count_modulus == 2 ** count.length
    assert LIMITS.pressure_full_scale == 25e6                     # the sensor's range is the field's
    assert codec.message(name).get_signal_by_name("brake_pressure").conversion.scale == pytest.approx(25e6 / 4095)
    assert LIMITS.edge_age_max == pytest.approx(65535e-6)


@pytest.mark.parametrize("preset", SENSOR_PRESETS)
def test_each_presets_bus_load_is_within_the_budget(preset):
    load = bus_load(preset=preset)
    assert load.percent(500_000) <= BUDGET_PERCENT
    sent = {m.name for m in load.messages}
    assert default_codec().sensor_frame(preset) in sent
    assert {"PlantSensors", "ProductionSensors"} - {default_codec().sensor_frame(preset)} - sent == \
        {"PlantSensors", "ProductionSensors"} - {default_codec().sensor_frame(preset)}


@settings(max_examples=200, deadline=None)
@given(count=st.integers(0, 255), ticks=st.integers(0, 65535), code=st.integers(0, 4095),
       accel=st.floats(-32.768, 32.767))
def test_a_production_reading_crosses_the_bus_within_half_a_step(count, ticks, code, accel):
    codec = default_codec()
    reading = ProductionReading(count, ticks * 1e-6, code * 25e6 / 4095, accel)
    got = codec.quantise(reading)
    assert got.wheel_edge_count == count
    assert got.wheel_edge_age == pytest.approx(ticks * 1e-6, abs=1e-12)
    assert got.brake_pressure == pytest.approx(reading.brake_pressure, abs=1e-6)
    assert abs(got.longitudinal_acceleration - accel) <= 0.0005 + 1e-12
    assert codec.quantise(got) == got


# --------------------------------------------------------------------------- the fault campaign

def test_the_fault_cases_move_to_the_production_frame_and_the_onset_or_are_skipped_with_a_reason():
    from abs_hil.faults import case_for, default_cases

    cases = {c.name: c for c in default_cases()}
    paper = load_scenario("paper")
    assert case_for(cases["loss_1pct"], paper) == (cases["loss_1pct"], None)          # ideal, no lead-in
    production = load_scenario("paper-production")
    moved, reason = case_for(cases["loss_1pct"], production)
    assert reason is None and moved.faults[0].target == "ProductionSensors"
    assert (moved.faults[0].start, moved.faults[0].end) == (2.0, 6.0)                 # 1–5 s after the onset
    moved, _ = case_for(cases["command_burst_50ms"], production)
    assert moved.faults[0].target == "ValveCommand"
    moved, _ = case_for(cases["ecu_kill_restart"], production)
    assert moved.kill_ecu == (2.0, 2.1)
    moved, _ = case_for(cases["transport_loss_500ms"], production)
    assert "PlantSensors" not in {f.target for f in moved.faults} and \
        "ProductionSensors" in {f.target for f in moved.faults}
    _, reason = case_for(cases["out_of_range_50ms"], production)
    assert reason is not None and "PlantSensors." in reason
    for name, kind in (("stuck_wheel_speed_200ms", "edge_stop"), ("sensor_step_+10rad/s", "edge_rate"),
                       ("sensor_noise_1rad/s", "edge_jitter")):      # in edge terms (issue 17)
        moved, reason = case_for(cases[name], production)
        assert reason is None and moved.faults[0].kind == kind and moved.faults[0].target == "ProductionSensors"


def test_a_restarted_ecu_during_a_stop_sees_the_brake_on():
    """The ECU's measurement pipeline, started when the pressure is already up (a restart
    mid-stop), takes the brake as on after a few samples instead of commanding base braking
    (and keeps the nominal zero rather than calibrating on the brake's pressure)."""
    from ecu.estimation.pipeline import ProductionPipeline

    pipeline = ProductionPipeline()
    for k in range(12):
        pipeline.measure(ProductionReading(k % 256, 1e-4, 8e5, -3.0), 1e-3)
    assert pipeline.braking and pipeline.zero.zero == 0.0


def _edge_stream(omega: float, steps: int, teeth: int = 48, dt: float = 1e-3) -> list[ProductionReading]:
    """Frames of a wheel at constant ω whose edges are at n·pitch/ω, on a 1 µs timer."""
    period = 2 * math.pi / teeth / omega
    out = []
    for k in range(steps):
        t = (k + 1) * dt
        count = math.floor(t / period)
        age = round((t - count * period) * 1e6) * 1e-6
        out.append(ProductionReading(count % 256, age, 30e3, 0.1))
    return out


def test_the_ecu_reads_the_wheel_speed_from_the_edges_and_counts_lost_samples():
    from ecu.estimation.pipeline import ProductionPipeline

    frames = _edge_stream(100.0, 300)
    full = ProductionPipeline()
    for f in frames:
        out = full.measure(f, 1e-3)
    assert out.wheel_speed == pytest.approx(100.0, rel=1e-3)
    assert out.vehicle_speed == pytest.approx(0.3 * 100.0, rel=1e-3)
    lossy = ProductionPipeline()
    for k, f in enumerate(frames):
        if k in (150, 151, 152, 200):
            continue                                     # lost: the next fresh one is 4 or 2 samples on
        samples = 4 if k == 153 else (2 if k == 201 else 1)
        got = lossy.measure(f, 1e-3, samples)
    assert lossy.time == pytest.approx(full.time)
    assert got.wheel_speed == pytest.approx(out.wheel_speed)
    again = lossy.measure(frames[-1], 1e-3, 0)             # the same reading held: nothing moves
    assert again == got and lossy.time == pytest.approx(full.time)
