"""The sensor model between plant and ECU (firmware_sim/vehicle/sensors.py, calib/sensor_config.py).

Each property is checked against the plant's own signals or a hand
computation: ideal sensors pass the plant's values on bit for bit; a
vehicle's noise does not depend on the batch it runs in; edge timing, tooth
counting, the CAN period and delay and the resolver's quantisation do what
their definitions say.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.errors import ConfigError
from calib.sensor_config import PRESETS, Sensors, sensors_option, sensors_preset
from firmware_sim.vehicle.plant import HybridPlant, PlantParams
from firmware_sim.vehicle.scenario import load_scenario
from firmware_sim.vehicle.sensors import SensorModel, make_sensors
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.spec_loop import SpecLoop


@pytest.fixture(scope="module")
def dataset(default_config):
    from calib.sweep import map_dataset, sweep

    return map_dataset(sweep(default_config))


def _constant_speed_run(default_config, spec, omega_w, n_samples=60, n=1):
    """The sensor model on a wheel turning at ``omega_w`` rad/s and a motor at ``i omega_w``."""
    p = PlantParams.from_config(default_config, mass=np.full(n, 1800.0))
    plant = HybridPlant(p, default_config.controller.ts)
    model = SensorModel(spec, p, plant.ts, plant.substeps)
    state = plant.settled_state(0.0, np.full(n, omega_w))
    state.omega_m[:] = p.i * omega_w
    seen = []
    for _ in range(n_samples):
        seen.append(model.measure(state, 1800.0, 8.658))
        z = np.zeros((plant.substeps, n, 6))
        z[:, :, 1], z[:, :, 2] = state.omega_m, state.omega_w
        model.advance(state, z)
    return tuple(np.array([s[j][0] for s in seen]) for j in range(3))


def test_ideal_sensors_are_the_plants_values_bit_for_bit(default_config, dataset):
    """The default (ideal) passes the plant's speeds and the given mass on:
    a run with ideal sensors equals one without a sensor model, bit for bit,
    and the logged ECU speeds are the plant's at each sample."""
    sc = load_scenario("tip_out")
    loop = SpecLoop(dataset.tables("empc_lash"), "empc_lash")
    a = simulate(sc, loop, scenario_plant(default_config, sc))
    b = simulate(sc, loop, scenario_plant(default_config, sc), sensors=sensors_preset("ideal"))
    for key in a.signals:
        np.testing.assert_array_equal(a.signals[key], b.signals[key])
    assert make_sensors(sensors_preset("ideal"), a.plant.params, 0.01, 4) is None
    sub = a.plant.substeps
    np.testing.assert_array_equal(a.signals["ecu_omega_m"][:-1:sub], a.signals["omega_m"][:-1:sub])


def test_a_vehicles_signals_do_not_depend_on_its_batch(default_config, dataset):
    """Vehicle with key 7 reads the same realistic signals alone and in a
    batch of three (other keys), so campaign metrics do not depend on the chunking."""
    sc = load_scenario("tip_out")
    spec = sensors_preset("realistic")
    loop = SpecLoop(dataset.tables("empc"), "empc")
    alone = simulate(sc, loop, scenario_plant(default_config, sc), sensors=spec, sensor_keys=[7])
    p = PlantParams.from_config(default_config, mass=np.full(3, 1800.0))
    batch = simulate(sc, loop, HybridPlant(p, default_config.controller.ts), sensors=spec, sensor_keys=[3, 7, 11])
    for key in ("ecu_omega_m", "ecu_omega_w", "motor_torque"):
        np.testing.assert_array_equal(alone.signals[key][:, 0], batch.signals[key][:, 1])
    # and the noise is there, and another seed gives another realisation
    assert not np.array_equal(alone.signals["ecu_omega_m"][:, 0], alone.signals["omega_m"][:, 0])
    other = simulate(sc, loop, scenario_plant(default_config, sc), sensors=sensors_preset("realistic", seed=1),
                     sensor_keys=[7])
    assert not np.array_equal(alone.signals["ecu_omega_m"], other.signals["ecu_omega_m"])


def test_edge_timing_reads_the_pitch_over_the_edge_interval(default_config):
    """At a constant 15 rad/s with a perfect 48-tooth wheel, edge timing reads
    15 rad/s (nominal pitch over the exact edge interval); with a 1 % pitch
    error it reads 15 (1 + e_j)^-1 for the tooth j just passed, so the
    readings spread by about that much and average 15."""
    exact = Sensors.model_validate({"wheel_speed": {"method": "edges", "teeth": 48}})
    _, w, _ = _constant_speed_run(default_config, exact, 15.0)
    np.testing.assert_allclose(w[1:], 15.0, rtol=1e-9)
    rough = Sensors.model_validate({"wheel_speed": {"method": "edges", "teeth": 48, "pitch_error": 0.01}})
    _, w, _ = _constant_speed_run(default_config, rough, 15.0, n_samples=400)
    spread = np.std(w[10:] / 15.0 - 1.0)
    assert 0.004 < spread < 0.02
    assert np.mean(w[10:]) == pytest.approx(15.0, rel=2e-3)


def test_edge_timing_decays_and_times_out_at_standstill(default_config):
    """Without edges the reading never exceeds pitch / time since the last
    edge, and is 0 after the time-out; a wheel at standstill reads 0."""
    spec = Sensors.model_validate({"wheel_speed": {"method": "edges", "teeth": 48, "timeout": 0.2}})
    _, w, _ = _constant_speed_run(default_config, spec, 0.0)
    np.testing.assert_array_equal(w, 0.0)
    # 0.5 rad/s: one tooth (0.131 rad) every 0.26 s, longer than the time-out
    _, w, _ = _constant_speed_run(default_config, spec, 0.5, n_samples=200)
    pitch = 2 * math.pi / 48
    assert (w <= 0.5 + 1e-9).all() and (w == 0.0).any() and (w > 0.0).any()
    assert w.max() <= pitch / 0.01  # never above what one tooth per sample gives


def test_counting_resolution_is_one_tooth_per_window(default_config):
    """Counting 48 teeth over 10 ms resolves 2 pi / 48 / 0.01 = 13.1 rad/s:
    at 20 rad/s the readings are whole multiples of it, around 20."""
    spec = Sensors.model_validate({"wheel_speed": {"method": "count", "teeth": 48, "window": 0.01}})
    _, w, _ = _constant_speed_run(default_config, spec, 20.0, n_samples=200)
    step = 2 * math.pi / 48 / 0.01
    np.testing.assert_allclose(w[5:] / step, np.round(w[5:] / step), atol=1e-9)
    assert set(np.round(w[5:] / step).astype(int)) <= {1, 2}
    assert np.mean(w[5:]) == pytest.approx(20.0, rel=0.02)


def test_can_period_and_delay_hold_and_shift_the_reading(default_config, dataset):
    """Over CAN every 20 ms with 30 ms delay, the ECU reads the wheel speed
    the brake ECU had 3 samples ago, refreshed every second sample."""
    sc = load_scenario("tip_out")
    loop = SpecLoop(dataset.tables("empc"), "empc")
    spec = Sensors.model_validate({"wheel_speed": {"period": 0.02, "delay": 0.03}})
    r = simulate(sc, loop, scenario_plant(default_config, sc), sensors=spec)
    sub = r.plant.substeps
    true = r.signals["omega_w"][:-1:sub, 0]
    seen = r.signals["ecu_omega_w"][:-1:sub, 0]
    k = np.arange(10, true.size)
    frame = (k - 3) - ((k - 3) % 2)  # newest frame sent at least 3 samples ago
    np.testing.assert_array_equal(seen[k], true[frame])


def test_resolver_noise_and_quantisation(default_config):
    """Motor speed: the noise has the configured RMS, the reading is a whole
    number of resolution steps, and the ripple has its amplitude."""
    spec = Sensors.model_validate({"motor_speed": {"noise": 0.5, "resolution": 0.024}})
    m, _, _ = _constant_speed_run(default_config, spec, 15.0, n_samples=2000)
    true = 8.658 * 15.0
    assert np.std(m - true) == pytest.approx(0.5, rel=0.08)
    np.testing.assert_allclose(m / 0.024, np.round(m / 0.024), atol=1e-6)
    ripple = Sensors.model_validate({"motor_speed": {"ripple_2x": 0.3}})
    m, _, _ = _constant_speed_run(default_config, ripple, 15.0, n_samples=500)
    assert np.max(np.abs(m - true)) == pytest.approx(0.3, rel=0.02)


def test_mass_estimate_bias_and_steps(default_config):
    spec = Sensors.model_validate({"mass": {"error": 0.05, "resolution": 10.0}})
    _, _, mass = _constant_speed_run(default_config, spec, 15.0, n_samples=3)
    np.testing.assert_array_equal(mass, 1890.0)


def test_presets_and_overrides():
    """The realistic preset holds the documented figures; a field given
    beside a preset overrides only that field."""
    r = sensors_preset("realistic")
    assert (r.motor_speed.noise, r.wheel_speed.method, r.wheel_speed.teeth, r.wheel_speed.delay) == (0.5, "edges", 48,
                                                                                                     0.01)
    assert not r.ideal and sensors_preset("ideal").ideal
    s = Sensors.model_validate({"preset": "realistic", "wheel_speed": {"delay": 0.02}})
    assert s.wheel_speed.delay == 0.02 and s.wheel_speed.teeth == 48 and s.motor_speed == r.motor_speed
    assert set(PRESETS) == {"ideal", "realistic"}


def test_sensors_option_errors(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("sensors: {preset: realistic, wheel_speed: {teeth: 0}}\n")
    with pytest.raises(ConfigError, match=r"sensors\.wheel_speed\.teeth"):
        sensors_option(str(bad), Sensors())
    with pytest.raises(ConfigError, match="no such file"):
        sensors_option(str(tmp_path / "missing.yaml"), Sensors())
    other = tmp_path / "o.yaml"
    other.write_text("preset: realistic\n")
    with pytest.raises(ConfigError, match="must hold one mapping"):
        sensors_option(str(other), Sensors())
    assert sensors_option("realistic", Sensors(seed=4)).seed == 4
