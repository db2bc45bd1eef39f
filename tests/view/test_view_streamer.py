"""The view's clock: which samples it plots at what time, with rerun replaced by a recorder
that converts times to nanoseconds as rerun does (an absurd time raised there)."""

from __future__ import annotations

import pytest

from antishuffle.apps.view import MAX_CLOCK_STEP_S, _Streamer
from antishuffle.telemetry.subscriber import ReceivedSample

KEY = "antishuffle/ecu/telemetry"
PERIOD_S = 0.02


class FakeRerun:
    """What _Streamer calls of rerun; ``plotted`` holds (time, value) per compensation sample."""

    def __init__(self) -> None:
        self.plotted: list[tuple[float, float]] = []
        self._time_s = None

    def SeriesLines(self, **_kwargs):
        return None

    def Scalars(self, value):
        return value

    def set_time(self, _timeline, *, duration):
        round(1e9 * float(duration))   # rerun.time.to_nanos: OverflowError/ValueError for inf/NaN
        self._time_s = duration

    def log(self, path, value, static=False):
        if not static and path == "compensation/ECU_command":
            self.plotted.append((self._time_s, value))


def sample(t_s, received_s, value=1.0) -> ReceivedSample:
    return ReceivedSample(KEY, {"t_s": t_s, "compensation_nm": value}, received_unix_s=1.8e9 + received_s)


def stream(rr, streamer, start_s, count, *, t0_s=100.0):
    """``count`` regular samples of a publisher whose clock reads t0_s at start_s, 5 ms in flight."""
    for i in range(count):
        streamer(sample(t0_s + i * PERIOD_S, start_s + i * PERIOD_S + 0.005))


@pytest.mark.parametrize("t_s", [float("nan"), float("inf"), 1e300, -1e300, 1e12])
def test_a_sample_whose_t_s_is_no_time_is_skipped_and_counted(t_s, capsys):
    rr = FakeRerun()
    streamer = _Streamer(rr)
    stream(rr, streamer, 0.0, 10)
    streamer(sample(t_s, 0.3, value=400.0))
    stream(rr, streamer, 0.4, 10, t0_s=100.4)
    assert streamer.count == 20 and streamer.skipped == 1
    assert 400.0 not in [v for _, v in rr.plotted]
    assert "antishuffle view: skipped a sample of antishuffle/ecu/telemetry" in capsys.readouterr().err


@pytest.mark.parametrize("jump_s", [-1e6, -60.0, 60.0, 1e6])
def test_a_foreign_t_s_far_off_the_stream_moves_no_later_sample(jump_s):
    """Before: t_s 1e6 s ahead became the stream's least delay, so every later sample was
    drawn 1e6 s early; now such a sample, ahead or behind, is skipped."""
    clean, attacked = FakeRerun(), FakeRerun()
    for rr, foreign in ((clean, False), (attacked, True)):
        streamer = _Streamer(rr)
        stream(rr, streamer, 0.0, 10)
        if foreign:
            streamer(sample(100.2 + jump_s, 0.21, value=400.0))
            assert streamer.skipped == 1
        stream(rr, streamer, 0.4, 10, t0_s=100.4)
    assert attacked.plotted == clean.plotted


def test_within_the_step_the_least_delay_still_wins():
    """A burst of late receptions (a loaded machine) keeps the publisher's spacing."""
    rr = FakeRerun()
    streamer = _Streamer(rr)
    streamer(sample(100.0, 0.005))                 # 5 ms in flight: the view's time 0
    for t_s in (100.02, 100.04, 100.06):
        streamer(sample(t_s, 0.5))                 # held up, then all at once
    streamer(sample(100.5, 0.505))
    assert streamer.skipped == 0
    assert [round(t, 6) for t, _ in rr.plotted] == [0.0, 0.02, 0.04, 0.06, 0.5]


def test_a_publisher_whose_clock_restarts_is_followed_after_the_step():
    """An ECU restarted: its t_s begins at 0 again, 'behind' its stream; skipped for
    MAX_CLOCK_STEP_S of reception, then the stream follows the new clock."""
    rr = FakeRerun()
    streamer = _Streamer(rr)
    stream(rr, streamer, 0.0, 50, t0_s=500.0)
    restarted = int(1.5 * MAX_CLOCK_STEP_S / PERIOD_S)
    stream(rr, streamer, 2.0, restarted, t0_s=0.0)
    skipped = int(MAX_CLOCK_STEP_S / PERIOD_S)
    assert abs(streamer.skipped - skipped) <= 1, streamer.skipped
    assert streamer.count == 50 + restarted - streamer.skipped
    times = [t for t, _ in rr.plotted[50:]]
    assert times == sorted(times) and abs(times[0] - (2.0 + MAX_CLOCK_STEP_S)) < 0.05, times[:3]
