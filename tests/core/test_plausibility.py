"""The plausibility checks at their limits: each one passes exactly at its bound and fails
just beyond it; stuck detection counts repeats exactly; a missing previous frame, a zero
time step and ``forget()`` start the history anew; only the input messages are checked."""

from __future__ import annotations

import pytest

from antishuffle.bus import FaultFlag
from antishuffle.bus.contract import RAD_S_PER_RPM
from ecu.plausibility import PlausibilityLimits, PlausibilityMonitor

LIMITS = PlausibilityLimits(max_twist_rate_rad_s=4.0, max_wheel_spread_rad_s=1.0, max_wheel_spread_fraction=0.125,
                            max_slip=0.25, max_engine_accel_rad_s2=2000.0, max_wheel_accel_rad_s2=250.0,
                            stuck_frames=4)
OK, BAD, STUCK = FaultFlag(0), FaultFlag.IMPLAUSIBLE_INPUT, FaultFlag.STUCK_INPUT


def monitor(limits: PlausibilityLimits = LIMITS) -> PlausibilityMonitor:
    return PlausibilityMonitor(limits, gear_ratio=4.0, wheel_radius_m=0.5)


def front(fl: float, fr: float | None = None) -> dict:
    return {"WheelSpeedFL": fl, "WheelSpeedFR": fl if fr is None else fr}


@pytest.mark.parametrize("step, flag", [(5.0, OK), (5.0001, BAD), (-5.0, OK), (-5.0001, BAD)])
def test_wheel_acceleration_limit(step, flag):
    m = monitor()
    assert m.on_frame("ESC_WheelSpeedFront", front(20.0), None) == OK
    # 250 rad/s^2 over 20 ms: 5 rad/s
    assert m.on_frame("ESC_WheelSpeedFront", front(20.0 + step, 20.0), 0.02) == flag
    rear = monitor()
    rear.on_frame("ESC_WheelSpeedRear", {"WheelSpeedRL": 20.0, "WheelSpeedRR": 20.0}, None)
    assert rear.on_frame("ESC_WheelSpeedRear", {"WheelSpeedRL": 20.0, "WheelSpeedRR": 20.0 + step}, 0.02) == flag


@pytest.mark.parametrize("step_rad_s, flag", [(40.0, OK), (40.001, BAD)])
def test_engine_acceleration_limit_in_rad_s(step_rad_s, flag):
    m = monitor()
    rpm = 2000.0
    m.on_frame("EMS_EngineData", {"EngineSpeed": rpm}, None)
    # 2000 rad/s^2 over 20 ms: 40 rad/s, the signal in rpm
    assert m.on_frame("EMS_EngineData", {"EngineSpeed": rpm + step_rad_s / RAD_S_PER_RPM}, 0.02) == flag


def test_the_time_step_is_the_senders_and_a_missing_one_checks_nothing():
    m = monitor()
    m.on_frame("ESC_WheelSpeedFront", front(20.0), None)
    assert m.on_frame("ESC_WheelSpeedFront", front(29.0), 0.04) == OK            # 10 rad/s in 40 ms: 250
    assert m.on_frame("ESC_WheelSpeedFront", front(39.1), 0.04) == BAD
    assert m.on_frame("ESC_WheelSpeedFront", front(90.0), None) == OK            # no previous time
    assert m.on_frame("ESC_WheelSpeedFront", front(10.0), 0.0) == OK             # no time passed


def test_stuck_is_reported_at_exactly_stuck_frames_repeats():
    m = monitor()
    flags = [m.on_frame("ESC_WheelSpeedFront", front(20.0, 21.0), 0.02 if k else None) for k in range(6)]
    # the first frame starts the history; its value repeated 4 times more is stuck
    assert flags == [OK, OK, OK, OK, STUCK, STUCK]
    assert m.on_frame("ESC_WheelSpeedFront", front(20.5, 21.0), 0.02) == STUCK    # FR still stuck
    assert m.on_frame("ESC_WheelSpeedFront", front(20.0, 21.5), 0.02) == OK       # both changed: counting anew


def test_stuck_detection_off():
    m = monitor(PlausibilityLimits(stuck_frames=0))
    assert all(m.on_frame("ESC_WheelSpeedFront", front(20.0), 0.02 if k else None) == OK for k in range(30))


def test_forget_starts_anew_and_other_messages_are_not_checked():
    m = monitor()
    m.on_frame("ESC_WheelSpeedFront", front(20.0), None)
    m.forget()
    assert m.on_frame("ESC_WheelSpeedFront", front(80.0), 0.02) == OK
    assert m.on_frame("ESC_WheelSpeedFront", front(90.0), 0.02) == BAD
    assert m.on_frame("ASC_Status", {"SlopeEstimate": 1e9}, 0.02) == OK


@pytest.mark.parametrize("engine, flag", [(4.0 * 24.0, OK), (4.0 * 24.0 + 0.001, BAD), (4.0 * 16.0, OK),
                                          (4.0 * 16.0 - 0.001, BAD)])
def test_twist_rate_limit(engine, flag):
    # driven wheels 20 rad/s: engine / i may differ by 4 rad/s
    assert monitor().check_cycle(engine, 20.0, 20.0, 20.0, 20.0) == flag


@pytest.mark.parametrize("spread, flag", [(3.5, OK), (3.5001, BAD)])
def test_wheel_spread_limits_front_and_rear(spread, flag):
    # driven 20 rad/s: 1 + 0.125 * 20 = 3.5 rad/s allowed between left and right
    fl, fr = 20.0 + spread / 2, 20.0 - spread / 2
    assert monitor().check_cycle(80.0, fl, fr, 20.0, 20.0) == flag
    assert monitor().check_cycle(80.0, 20.0, 20.0, fl, fr) == flag


@pytest.mark.parametrize("rear, flag", [(15.0, OK), (14.9999, BAD), (26.66, OK), (26.7, BAD)])
def test_slip_limit(rear, flag):
    # slip = |driven - rear| / max(driven, rear), at most 0.25; driven 20 rad/s (10 m/s)
    engine = 4.0 * 20.0
    assert monitor(PlausibilityLimits(max_twist_rate_rad_s=100.0, max_slip=0.25)).check_cycle(
        engine, 20.0, 20.0, rear, rear) == flag


def test_slip_is_not_judged_below_1_m_s():
    # 0.5 m wheel radius: below 2 rad/s the car barely rolls and slip is meaningless
    loose = PlausibilityLimits(max_twist_rate_rad_s=100.0, max_slip=0.25)
    assert monitor(loose).check_cycle(4.0 * 1.0, 1.0, 1.0, 2.0, 2.0) == OK          # rolling 2 rad/s = 1 m/s
    assert monitor(loose).check_cycle(4.0 * 1.0, 1.0, 1.0, 2.001, 2.001) == BAD


def test_after_a_change_the_stuck_count_starts_again():
    m = monitor()
    values = [20.0, 20.0, 20.0, 21.0, 21.0, 21.0, 21.0, 21.0]
    flags = [m.on_frame("ESC_WheelSpeedFront", front(v, 19.0 + 0.01 * k), 0.02 if k else None)
             for k, v in enumerate(values)]
    # FL: 21.0 is new at frame 3; its 4th repeat (frame 7) is stuck, not its 3rd
    assert flags == [OK, OK, OK, OK, OK, OK, OK, STUCK]


def test_one_frame_can_be_stuck_and_implausible_at_once():
    """Both flags, whichever signal of the frame raised which."""
    for stuck_side in ("FL", "FR"):
        m = monitor()
        for k in range(5):
            m.on_frame("ESC_WheelSpeedFront", front(20.0, 20.0), 0.02 if k else None)
        jump = {"FL": front(20.0, 30.0), "FR": front(30.0, 20.0)}[stuck_side]
        assert m.on_frame("ESC_WheelSpeedFront", jump, 0.02) == BAD | STUCK
