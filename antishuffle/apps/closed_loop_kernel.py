"""The offline closed loop in compiled calls: sensors, ECU period and plant, no Python in between.

apps.closed_loop runs it when the controller can (``runs_compiled_periods``).  Per period,
what the per-period loop of apps.closed_loop does with Python objects: read the sensors at
t_k (their noise drawn up front, ``SensorModel.noise_block``: the same numbers), one ECU
period on them (``ecu._kernels.ecu_period``), the plant's steps to t_k+1 with the
compensation held (``plant_advance``), the trace rows written in place.  The two loops give
the same trace bit for bit (tests/core/test_closed_loop_kernel.py); this one spends no
interpreter time per period, which was two thirds of a run (docs/performance.md).
"""

from __future__ import annotations

from collections.abc import Callable

from antishuffle.physics import _kernels as phys
from antishuffle.physics._kernels import jit
from ecu import _kernels as ecu_kernels
from ecu.controller import AntiShuffleController
from plant_sim.plant import Plant
from plant_sim.sensors import SensorModel
from plant_sim.trace import TraceRecorder

PROGRESS_EVERY_S = 1.0   # simulated time between progress calls (one kernel call each)


@jit
def closed_loop_periods(first, count, per_period, noise, wheel_radius_m, plant_x, plant_step, plant_consts,
                        record, road_record, ecu_compensation, ecu_slope, ecu_regime,
                        est, state, x_prior, s_prior, ecfg, min_slopes, regime_roads, tyres, weights,
                        input_weights, initial_cov, consts, cfg, horizon_steps, workspace, out):
    """Periods ``first`` .. ``first + count - 1`` (count >= 1); returns the plant's step index
    after them and the road then under the car (plant_advance's)."""
    n_regimes = min_slopes.shape[0]
    step = plant_step
    road = 0
    for k in range(first, first + count):
        u0 = phys.plant_demand(plant_consts, step)
        # plant_sim.sensors: SensorModel.read, SensorReadings' driven-wheel and vehicle speed
        engine = plant_x[0] + noise[k, 0]
        front_left = plant_x[1] + noise[k, 1]
        front_right = plant_x[1] + noise[k, 2]
        rolling = plant_x[3] / wheel_radius_m
        rear_left = rolling + noise[k, 3]
        rear_right = rolling + noise[k, 4]
        wheel = 0.5 * (front_left + front_right)
        vehicle = 0.5 * wheel_radius_m * (rear_left + rear_right)
        compensation, slope_estimate, active = ecu_kernels.ecu_period(
            est, state, x_prior, s_prior, engine, wheel, vehicle, u0, ecfg, min_slopes, regime_roads, tyres,
            weights, input_weights, initial_cov, consts, cfg, horizon_steps, workspace, out)
        ecu_compensation[k] = compensation
        ecu_slope[k] = slope_estimate
        ecu_regime[k] = 0 if active == n_regimes else active + 1   # closed_loop.regime_names_of
        step, road = phys.plant_advance(plant_x, step, per_period, compensation, plant_consts, record,
                                        road_record, k * per_period)
    return step, road


def run_compiled_periods(controller: AntiShuffleController, plant: Plant, sensors: SensorModel,
                         recorder: TraceRecorder, n_periods: int, per_period: int,
                         progress: Callable[[float], None] | None = None) -> None:
    """``n_periods`` periods of the closed loop into ``recorder``; ``progress`` is called with
    the simulated time every PROGRESS_EVERY_S (one kernel call in between)."""
    periods = controller.compiled_periods()
    plant_x, plant_consts = plant.kernel_view()
    noise = sensors.noise_block(n_periods)
    record, road_record, ecu_compensation, ecu_slope, ecu_regime = recorder.buffers()
    chunk = n_periods if progress is None else max(1, round(PROGRESS_EVERY_S / controller.settings.period_s))
    radius_m = plant.scenario.params.wheel_radius_m
    first = 0
    while first < n_periods:
        count = min(chunk, n_periods - first)
        step, road = closed_loop_periods(first, count, per_period, noise, radius_m, plant_x, plant.step_index,
                                   plant_consts, record, road_record, ecu_compensation, ecu_slope, ecu_regime,
                                   periods.est, periods.state, periods.x_prior, periods.s_prior,
                                   *periods.kernel_arguments())
        plant.advanced_to(step, road)
        recorder.filled(count)
        first += count
        if progress is not None:
            progress(plant.time_s)
    controller.resume(periods)

