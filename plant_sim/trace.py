"""A closed-loop run as arrays: what the plant did (every plant step) and what the ECU said
(every ECU period).  Filled by the offline loop and by the plant service alike, so that the
metrics and figures of a bus run and of an offline run are computed by the same code."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.plant import Plant

_PLANT_COLUMNS = ("t_s", "engine_speed_rad_s", "wheel_speed_rad_s", "shaft_twist_rad", "vehicle_speed_m_s",
                  "accel_m_s2", "engine_torque_nm", "demand_torque_nm", "true_slope",
                  "ref_wheel_speed_rad_s", "ref_vehicle_speed_m_s")


@dataclass
class Trace:
    """Arrays at the plant step (``t_s`` ...) and at the ECU period (``ecu_*``)."""

    scenario: str
    controller: str
    road_ids: tuple[str, ...]
    regime_names: tuple[str, ...]     # index 0 is "none"
    tip_ins_s: list[float]
    t_s: np.ndarray
    engine_speed_rad_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    shaft_twist_rad: np.ndarray
    vehicle_speed_m_s: np.ndarray
    accel_m_s2: np.ndarray
    engine_torque_nm: np.ndarray
    demand_torque_nm: np.ndarray
    true_slope: np.ndarray
    ref_wheel_speed_rad_s: np.ndarray
    ref_vehicle_speed_m_s: np.ndarray
    road_index: np.ndarray
    ecu_t_s: np.ndarray
    ecu_compensation_nm: np.ndarray
    ecu_slope_estimate: np.ndarray
    ecu_true_slope: np.ndarray
    ecu_regime_index: np.ndarray
    ecu_road_index: np.ndarray


class TraceRecorder:
    """Preallocated columns for a run of ``n_periods`` ECU periods of ``per_period`` plant steps.

    The plant columns are the rows of one block (``_PLANT_COLUMNS`` order, that of
    antishuffle.physics._kernels.REC_*), so that a compiled plant can fill a whole period in
    one call (``plant_steps``)."""

    def __init__(self, plant: Plant, regime_names: tuple[str, ...], n_periods: int, per_period: int) -> None:
        self._plant = plant
        self._regime_names = regime_names
        n = n_periods * per_period
        self._plant_block = np.full((len(_PLANT_COLUMNS), n), np.nan)
        self._road_index = np.zeros(n, dtype=np.int32)
        self._per_period = per_period
        self._ecu_compensation = np.full(n_periods, np.nan)
        self._ecu_slope = np.full(n_periods, np.nan)
        self._ecu_regime = np.zeros(n_periods, dtype=np.int32)
        self._regime_index = {name: i for i, name in enumerate(regime_names)}
        self._row = 0
        self._period = 0

    def ecu_sample(self, compensation_nm: float, slope_estimate: float, regime: str) -> None:
        """What the ECU said for the period that starts now (before the period's plant rows:
        its time, true slope and road are those of the period's first row, filled in by
        ``finish``)."""
        k = self._period
        self._ecu_compensation[k] = compensation_nm
        self._ecu_slope[k] = slope_estimate
        self._ecu_regime[k] = self._regime_index.get(regime, 0)
        self._period += 1

    def plant_row(self, compensation_nm: float) -> None:
        """The plant's state now, with the compensation it is about to apply."""
        self._plant.record_row(compensation_nm, self._plant_block, self._road_index, self._row)
        self._row += 1

    def plant_steps(self, compensation_nm: float, n_steps: int) -> None:
        """``n_steps`` times: record the row, then step the plant (``plant_row`` +
        ``Plant.step``, in one call of the compiled plant)."""
        self._plant.advance(n_steps, compensation_nm, record=self._plant_block, road_record=self._road_index,
                            row=self._row)
        self._row += n_steps

    def buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The plant block and its road indices, the ECU's compensation, slope estimate and
        regime index per period: what a compiled loop writes itself (then ``filled``)."""
        return self._plant_block, self._road_index, self._ecu_compensation, self._ecu_slope, self._ecu_regime

    def filled(self, periods: int) -> None:
        """A compiled loop has written the next ``periods`` periods into ``buffers``."""
        self._period += periods
        self._row += periods * self._per_period

    def finish(self, controller: str) -> Trace:
        sc = self._plant.scenario
        rows = self._row
        # a period whose first plant row was not recorded (a run stopped early) is dropped
        periods = min(self._period, -(-rows // self._per_period))
        first_rows = np.arange(periods) * self._per_period
        block = self._plant_block
        ecu = {"ecu_t_s": block[_PLANT_COLUMNS.index("t_s"), first_rows],
               "ecu_compensation_nm": self._ecu_compensation[:periods],
               "ecu_slope_estimate": self._ecu_slope[:periods],
               "ecu_true_slope": block[_PLANT_COLUMNS.index("true_slope"), first_rows]}
        return Trace(
            scenario=sc.name, controller=controller, road_ids=sc.schedule.road_ids,
            regime_names=self._regime_names, tip_ins_s=sc.demand.tip_ins_s(),
            road_index=self._road_index[:rows], ecu_regime_index=self._ecu_regime[:periods],
            ecu_road_index=self._road_index[first_rows],
            **{k: block[i, :rows] for i, k in enumerate(_PLANT_COLUMNS)}, **ecu)
