"""The ECU's side of the bus contract (ecu/bus_io.py), frame by frame: what the input stage
accepts, which faults it raises (foreign sender, babble, plausibility over the sender's time),
the SI inputs it hands on; the recovery gate; the output stage's clamps and status fields."""

from __future__ import annotations

import math

import pytest

from antishuffle.bus import AscMode, FaultFlag, RoadClass
from antishuffle.bus.codec import MessageCodec
from antishuffle.bus.contract import RAD_S_PER_RPM
from antishuffle.physics import VehicleParams
from ecu.bus_io import InputGate, InputStage, OutputStage
from ecu.plausibility import PlausibilityLimits

PARAMS = VehicleParams()
LIMITS = PlausibilityLimits(stuck_frames=0)
MS = 1_000_000
ENGINE_ID, REAR_ID, FRONT_ID, TORQUE_ID = 256, 272, 273, 288


class Feeder:
    """Correct frames of the three input messages, counters advanced per message."""

    def __init__(self, physical_frame):
        self.build = physical_frame
        self.counter = {ENGINE_ID: 0, REAR_ID: 0, FRONT_ID: 0}
        self.names = {ENGINE_ID: "EMS_EngineData", REAR_ID: "ESC_WheelSpeedRear", FRONT_ID: "ESC_WheelSpeedFront"}

    def frame(self, frame_id, values, *, step=1):
        counter = self.counter[frame_id]
        self.counter[frame_id] = (counter + step) % 15
        return self.build(self.names[frame_id], values, counter=counter)

    def cycle(self, stage, t_ns, *, rpm=2000.0, fl=20.0, fr=20.0, rl=19.5, rr=19.5, demand=80.0):
        """One cycle's three frames; True when the trigger (front wheels) was accepted."""
        stage.feed(ENGINE_ID, self.frame(ENGINE_ID, {"EngineSpeed": rpm, "DriverDemandTorque": demand,
                                                     "ActualTorque": demand}), t_ns, 8, False)
        stage.feed(REAR_ID, self.frame(REAR_ID, {"WheelSpeedRL": rl, "WheelSpeedRR": rr}), t_ns, 8, False)
        return stage.feed(FRONT_ID, self.frame(FRONT_ID, {"WheelSpeedFL": fl, "WheelSpeedFR": fr}), t_ns, 8, False)


@pytest.fixture
def stage(database):
    return InputStage(database, PARAMS, timeout_cycles=3.0, plausibility=LIMITS, max_unknown_frames_per_cycle=5)


@pytest.fixture
def feeder(physical_frame):
    return Feeder(physical_frame)


def plausible_rpm(wheel_rad_s: float) -> float:
    """The engine speed of a shaft without twist at this wheel speed."""
    return wheel_rad_s * PARAMS.gear_ratio / RAD_S_PER_RPM


def test_only_an_accepted_trigger_frame_triggers(stage, feeder, raw_frame):
    engine = feeder.frame(ENGINE_ID, {"EngineSpeed": 2000.0, "DriverDemandTorque": 0.0, "ActualTorque": 0.0})
    assert stage.feed(ENGINE_ID, engine, 0, 8, False) is False           # accepted, not the trigger
    front = feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0})
    assert stage.feed(FRONT_ID, front, 0, 8, True) is False              # the trigger's id, but 29-bit
    assert stage.feed(FRONT_ID, front, 0, 8, False) is True
    bad = raw_frame("ESC_WheelSpeedFront", {"WheelSpeedFL": 4000, "WheelSpeedFR": 4000}, counter=1, crc_ok=False)
    assert stage.feed(FRONT_ID, bad, 20 * MS, 8, False) is False         # CRC error: no trigger


def test_the_inputs_in_si_units(stage, feeder):
    wheel = 20.0
    rpm = plausible_rpm(wheel)
    assert feeder.cycle(stage, 0, rpm=rpm, fl=19.9, fr=20.1, rl=19.0, rr=19.4, demand=85.5)
    snapshot = stage.snapshot(1 * MS)
    assert snapshot.invalid_messages == () and snapshot.plausibility_faults == FaultFlag(0)
    inputs = snapshot.inputs
    engine_raw = round(rpm / 0.25) * 0.25                                # the DBC's resolution
    assert inputs.engine_speed_rad_s == pytest.approx(engine_raw * RAD_S_PER_RPM, rel=1e-12)
    assert inputs.wheel_speed_rad_s == pytest.approx(20.0, abs=1e-9)     # the driven (front) pair's mean
    assert inputs.vehicle_speed_m_s == pytest.approx(PARAMS.wheel_radius_m * 19.2, abs=1e-9)   # rear mean x r
    assert inputs.demand_torque_nm == pytest.approx(85.5, abs=1e-9)


def test_a_missing_message_gives_no_inputs_and_names_it(stage, feeder):
    assert stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0}), 0, 8, False)
    snapshot = stage.snapshot(1 * MS)
    assert snapshot.inputs is None
    assert set(snapshot.invalid_messages) == {"EMS_EngineData", "ESC_WheelSpeedRear"}


def test_a_frame_with_an_ecu_id_nobody_here_sent_is_a_foreign_sender(stage, feeder):
    own = bytes([0x11] * 8)
    stage.note_sent(TORQUE_ID, own)
    assert stage.feed(TORQUE_ID, own, 0, 8, False) is False              # our own echo (udp_multicast)
    assert stage.check_inputs(0)[1] & FaultFlag.FOREIGN_SENDER == FaultFlag(0)
    assert stage.feed(TORQUE_ID, bytes([0x22] * 8), 0, 8, False) is False
    assert stage.check_inputs(0)[1] & FaultFlag.FOREIGN_SENDER
    assert stage.check_inputs(0)[1] & FaultFlag.FOREIGN_SENDER == FaultFlag(0)   # reported once, then cleared
    stage.feed(TORQUE_ID, bytes([0x22] * 8), 0, 8, True)                 # a 29-bit id is not ours
    assert stage.check_inputs(0)[1] & FaultFlag.FOREIGN_SENDER == FaultFlag(0)


def test_in_shadow_mode_the_live_ecus_frames_are_not_foreign(database, feeder):
    shadow = InputStage(database, PARAMS, timeout_cycles=3.0, plausibility=LIMITS, shadow=True)
    assert shadow.feed(TORQUE_ID, bytes([0x22] * 8), 0, 8, False) is False   # the live ECU's, not sent here
    assert shadow.check_inputs(0)[1] & FaultFlag.FOREIGN_SENDER == FaultFlag(0)


def test_the_applied_compensation_comes_from_this_cycles_engine_frame(stage, feeder):
    """ActualTorque - DriverDemandTorque of an EMS_EngineData received since the last cycle;
    None when none came (the last one describes the period before)."""
    rpm = plausible_rpm(20.0)
    engine = {"EngineSpeed": rpm, "DriverDemandTorque": 80.0, "ActualTorque": 92.5}
    stage.feed(ENGINE_ID, feeder.frame(ENGINE_ID, engine), 0, 8, False)
    stage.feed(REAR_ID, feeder.frame(REAR_ID, {"WheelSpeedRL": 19.5, "WheelSpeedRR": 19.5}), 0, 8, False)
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0}), 0, 8, False)
    inputs = stage.snapshot(1 * MS).inputs
    assert inputs.applied_compensation_nm == pytest.approx(12.5, abs=1e-9)
    assert inputs.demand_torque_nm == pytest.approx(80.0, abs=1e-9)
    # the next cycle's wheel frames only: the engine values stay valid, but describe the period before
    stage.feed(REAR_ID, feeder.frame(REAR_ID, {"WheelSpeedRL": 19.5, "WheelSpeedRR": 19.5}), 20 * MS, 8, False)
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0}), 20 * MS, 8, False)
    inputs = stage.snapshot(21 * MS).inputs
    assert inputs is not None and inputs.applied_compensation_nm is None
    assert inputs.demand_torque_nm == pytest.approx(80.0, abs=1e-9)


def test_a_foreign_sender_rejects_the_cycle(stage, feeder):
    feeder.cycle(stage, 0, rpm=plausible_rpm(20.0))
    stage.feed(TORQUE_ID, bytes(8), 0, 8, False)
    snapshot = stage.snapshot(1 * MS)
    assert snapshot.inputs is None and snapshot.invalid_messages == ()
    assert snapshot.plausibility_faults & FaultFlag.FOREIGN_SENDER


@pytest.mark.parametrize("unknown, babble", [(5, False), (6, True)])
def test_babble_is_more_unknown_frames_in_a_cycle_than_allowed(stage, unknown, babble):
    for k in range(unknown):
        stage.feed(0x7A0 + k, bytes(8), 0, 8, False)
    faults = stage.check_inputs(0)[1]
    assert bool(faults & FaultFlag.BUS_BABBLE) is babble
    for k in range(5):                                                    # the count starts again per cycle
        stage.feed(0x7A0 + k, bytes(8), 0, 8, False)
    assert stage.check_inputs(0)[1] & FaultFlag.BUS_BABBLE == FaultFlag(0)


@pytest.mark.parametrize("unknown, babble", [(100, False), (101, True)])
def test_by_default_babble_is_more_than_100_unknown_frames_a_cycle(database, unknown, babble):
    stage = InputStage(database, PARAMS, timeout_cycles=3.0)
    for k in range(unknown):
        stage.feed(0x700 + k % 0x80, bytes(8), 0, 8, False)
    assert bool(stage.check_inputs(0)[1] & FaultFlag.BUS_BABBLE) is babble


def test_faults_of_one_cycle_add_up(stage, feeder):
    """Babble, a foreign sender and an implausible jump in one cycle: all three reported, in
    whichever order they came."""
    feeder.cycle(stage, 0, rpm=plausible_rpm(20.0))
    stage.snapshot(MS)
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 40.0, "WheelSpeedFR": 40.0}), 20 * MS, 8, False)
    stage.feed(TORQUE_ID, bytes(8), 20 * MS, 8, False)
    stage.feed(REAR_ID, feeder.frame(REAR_ID, {"WheelSpeedRL": 19.5, "WheelSpeedRR": 19.5}), 20 * MS, 8, False)
    for k in range(6):
        stage.feed(0x7A0 + k, bytes(8), 20 * MS, 8, False)
    faults = stage.check_inputs(21 * MS)[1]
    assert faults == FaultFlag.IMPLAUSIBLE_INPUT | FaultFlag.FOREIGN_SENDER | FaultFlag.BUS_BABBLE


def test_faults_are_reported_with_the_invalid_messages(stage, feeder):
    stage.feed(TORQUE_ID, bytes(8), 0, 8, False)
    snapshot = stage.snapshot(MS)
    assert snapshot.inputs is None and len(snapshot.invalid_messages) == 3
    assert snapshot.plausibility_faults == FaultFlag.FOREIGN_SENDER


def test_the_frames_dlc_is_checked(stage, feeder):
    """A frame whose DLC disagrees with its data is rejected (DLC_ERROR), trigger or not."""
    front = feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0})
    assert stage.feed(FRONT_ID, front, 0, 7, False) is False
    assert stage.monitor.take_fault_flags() & FaultFlag.DLC_ERROR


def test_the_timeout_is_timeout_cycles_cycle_times(database, feeder):
    stage = InputStage(database, PARAMS, timeout_cycles=5.0, plausibility=LIMITS)
    feeder.cycle(stage, 0, rpm=plausible_rpm(20.0))
    assert stage.snapshot(100 * MS).inputs is not None                   # 5 x 20 ms: still valid
    assert set(stage.snapshot(100 * MS + 1).invalid_messages) == {"EMS_EngineData", "ESC_WheelSpeedRear",
                                                                  "ESC_WheelSpeedFront"}


def test_the_ecu_remembers_its_last_16_frames_sent(stage):
    """Its own echo is recognized for the last 16 frames it sent (memory stays bounded); one
    older than that is a frame nobody here sent."""
    frames = [bytes([k] * 8) for k in range(17)]
    for data in frames:
        stage.note_sent(TORQUE_ID, data)
    for data in frames[1:]:
        stage.feed(TORQUE_ID, data, 0, 8, False)
    assert stage.check_inputs(0)[1] & FaultFlag.FOREIGN_SENDER == FaultFlag(0)
    stage.feed(TORQUE_ID, frames[0], 0, 8, False)
    assert stage.check_inputs(0)[1] & FaultFlag.FOREIGN_SENDER


def test_frames_of_known_messages_are_not_babble(stage, feeder):
    for _ in range(8):
        stage.feed(FRONT_ID, bytes(8), 0, 8, False)                      # CRC errors of a watched message
        stage.feed(0x300, bytes(8), 0, 8, False)                         # ASC_Status: in the DBC, not watched
    assert stage.check_inputs(0)[1] & FaultFlag.BUS_BABBLE == FaultFlag(0)


@pytest.mark.parametrize("counter_step, flagged", [(1, True), (2, False)])
def test_the_acceleration_check_uses_the_senders_time(database, feeder, counter_step, flagged):
    """A wheel-speed jump of 8 rad/s: over one 20 ms cycle 400 rad/s^2 (over the 300 limit),
    over two cycles (one frame lost, counter step 2) 200: the arrival times do not count."""
    stage = InputStage(database, PARAMS, timeout_cycles=3.0, plausibility=LIMITS)
    feeder.frame(FRONT_ID, {}, step=0)
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0}, step=counter_step),
               0, 8, False)
    stage.check_inputs(0)
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 28.0, "WheelSpeedFR": 28.0}), 1 * MS, 8, False)
    faults = stage.check_inputs(1 * MS)[1]
    assert bool(faults & FaultFlag.IMPLAUSIBLE_INPUT) is flagged


@pytest.mark.parametrize("jump_rad_s, flagged", [(6.0, False), (6.005, True)])
def test_one_counter_step_is_one_dbc_cycle_time(database, feeder, jump_rad_s, flagged):
    """300 rad/s^2 over one 20 ms cycle: a jump of exactly 6 rad/s passes, one scale step more
    does not."""
    stage = InputStage(database, PARAMS, timeout_cycles=3.0, plausibility=LIMITS)
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0}), 0, 8, False)
    wheel = 20.0 + jump_rad_s
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": wheel, "WheelSpeedFR": 20.0}), 500_000, 8, False)
    assert bool(stage.check_inputs(MS)[1] & FaultFlag.IMPLAUSIBLE_INPUT) is flagged


@pytest.mark.parametrize("jump_rad_s, flagged", [(11.0, False), (13.0, True)])
def test_the_counter_wraps_in_the_senders_time(database, feeder, jump_rad_s, flagged):
    """Counter 14 -> 1 is two cycles, 40 ms (profile 1 counts 0..14): 11 rad/s in 40 ms is
    275 rad/s^2, within the 300 limit, 13 rad/s is 325, beyond it."""
    stage = InputStage(database, PARAMS, timeout_cycles=3.0, plausibility=LIMITS)
    feeder.counter[FRONT_ID] = 14
    stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": 20.0, "WheelSpeedFR": 20.0}, step=2), 0, 8, False)
    assert feeder.counter[FRONT_ID] == 1
    wheel = 20.0 + jump_rad_s
    assert stage.feed(FRONT_ID, feeder.frame(FRONT_ID, {"WheelSpeedFL": wheel, "WheelSpeedFR": wheel}), MS, 8, False)
    assert bool(stage.check_inputs(MS)[1] & FaultFlag.IMPLAUSIBLE_INPUT) is flagged


def test_after_a_timeout_the_history_starts_anew(stage, feeder):
    """A timeout forgets the plausibility history and the counters: the first frames after it
    are judged against nothing, whatever their value."""
    rpm = plausible_rpm(20.0)
    feeder.cycle(stage, 0, rpm=rpm)
    assert stage.snapshot(MS).inputs is not None
    assert stage.snapshot(200 * MS).invalid_messages                    # 3 cycle times passed
    feeder.counter = {k: 7 for k in feeder.counter}                      # a sender restarted
    rpm = plausible_rpm(60.0)
    assert feeder.cycle(stage, 201 * MS, rpm=rpm, fl=60.0, fr=60.0, rl=59.0, rr=59.0)
    snapshot = stage.snapshot(202 * MS)
    assert snapshot.plausibility_faults == FaultFlag(0) and snapshot.inputs is not None
    assert snapshot.inputs.wheel_speed_rad_s == pytest.approx(60.0, abs=1e-9)


def test_an_implausible_cycle_gives_no_inputs(stage, feeder):
    """Engine speed / i 5.5 rad/s above the driven wheels: more twist rate than the limit (5);
    the next cycle at 4.5 is used again."""
    feeder.cycle(stage, 0, rpm=plausible_rpm(25.5), fl=20.0, fr=20.0)
    snapshot = stage.snapshot(MS)
    assert snapshot.inputs is None and snapshot.invalid_messages == ()
    assert snapshot.plausibility_faults == FaultFlag.IMPLAUSIBLE_INPUT
    feeder.cycle(stage, 20 * MS, rpm=plausible_rpm(24.5), fl=20.0, fr=20.0)
    snapshot = stage.snapshot(21 * MS)
    assert snapshot.plausibility_faults == FaultFlag(0) and snapshot.inputs is not None


@pytest.mark.parametrize("recovery_s", [0.1, 0.3])
def test_the_gate_opens_after_recovery_s_of_valid_inputs(recovery_s):
    gate = InputGate(recovery_s)
    assert gate.update(True, 0.02) is True                                # never invalid: no wait
    assert gate.update(False, 0.02) is False
    cycles = round(recovery_s / 0.02)
    opened = [gate.update(True, 0.02) for _ in range(cycles + 1)]
    assert opened == [False] * (cycles - 1) + [True, True]                # open at exactly recovery_s
    assert gate.update(False, 0.02) is False
    assert gate.update(True, 0.02) is False                               # the wait starts again


def test_the_gate_allows_for_the_round_off_of_its_sum():
    """Valid for recovery_s less 1 ns (what a sum of periods can lose to round-off) is open;
    2 ns less is not."""
    for valid_s, opened in [(0.5 - 1e-9, True), (0.5 - 2e-9, False)]:
        gate = InputGate(0.5)
        gate.update(False, 0.02)
        assert gate.update(True, valid_s) is opened


def test_the_output_stage_clamps_the_torque_to_the_dbc(database):
    stage = OutputStage(database, period_s=0.02)
    codec = MessageCodec(database)
    for torque, sent in [(1000.0, 400.0), (-1000.0, -400.0), (12.35, 12.35)]:
        frame = stage.compensation(torque, AscMode.ACTIVE, True)
        signals = codec.decode(frame.frame_id, frame.data).signals
        assert signals["TorqueComp"] == pytest.approx(sent, abs=0.025)
        assert signals["Active"] == 1


def test_the_status_every_status_cycle(database):
    assert OutputStage(database, period_s=0.02).status_every == 5        # 100 ms / 20 ms
    assert OutputStage(database, period_s=0.04).status_every == 2        # round(2.5) to even
    assert OutputStage(database, period_s=0.2).status_every == 1         # never less than every cycle
    assert OutputStage(database, period_s=1 / 15).status_every == 2      # 1.5 periods, rounded


@pytest.mark.parametrize("regime, road_class", [("dry", RoadClass.DRY_ASPHALT), ("none", RoadClass.NONE_LOW_MU),
                                                ("gravel", RoadClass.UNKNOWN)])
def test_the_status_fields(database, regime, road_class):
    stage = OutputStage(database, period_s=0.02)
    codec = MessageCodec(database)

    def sent(slope, faults=FaultFlag(0), overruns=0):
        frame = stage.status(regime, slope, faults, overruns)
        return codec.decode(frame.frame_id, frame.data).signals

    signals = sent(17.03, FaultFlag.CRC_ERROR | FaultFlag.FOREIGN_SENDER, 7)
    assert signals["RoadClass"] == road_class
    assert signals["SlopeEstimate"] == pytest.approx(17.03, abs=0.005)
    assert signals["FaultFlags"] == int(FaultFlag.CRC_ERROR | FaultFlag.FOREIGN_SENDER)
    assert signals["OverrunCount"] == 7
    assert sent(math.nan)["SlopeEstimate"] == 0.0                         # a non-finite estimate is sent as 0
    assert sent(math.inf)["SlopeEstimate"] == 0.0
    assert sent(500.0)["SlopeEstimate"] == 80.0                           # clamped to the DBC range
    assert sent(-3.0)["SlopeEstimate"] == 0.0
    assert sent(1.0, overruns=255)["OverrunCount"] == 255
    assert sent(1.0, overruns=256)["OverrunCount"] == 255                 # saturates, never wraps
    assert sent(1.0, faults=FaultFlag(0x1_8001))["FaultFlags"] == 0x8001  # 16 bits on the wire
