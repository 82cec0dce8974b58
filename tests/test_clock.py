"""The virtual clock: items come out by time, then priority, then the order scheduled; never back."""

import pytest

from orchestrator.clock import Clock, ClockError, to_ns


def test_items_due_together_come_out_by_priority_then_order_scheduled():
    seen = []
    c = Clock(100, on_advance=seen.append)
    c.schedule(5, "b", priority=1)
    c.schedule(5, "a", priority=0)
    c.schedule(5, "c", priority=1)
    c.schedule(2, "first")
    assert c.pop_due() == (2, ["first"])
    assert c.pop_due() == (5, ["a", "b", "c"])
    assert seen == [2, 5] and c.now == 5
    assert not c.pending()


def test_the_clock_never_goes_back_and_stops_at_the_horizon():
    c = Clock(10)
    c.schedule(4, "x")
    c.pop_due()
    with pytest.raises(ClockError, match="before the current instant 4 ns"):
        c.schedule(3, "late")
    with pytest.raises(ClockError, match="go back from 4 ns to 1 ns"):
        c.advance(1)
    c.schedule(10, "at the horizon")
    assert not c.pending()        # due at the horizon: not run
    c.advance(50)
    assert c.now == 10
    with pytest.raises(ClockError, match="nothing is scheduled"):
        Clock(1).pop_due()


def test_seconds_round_to_the_nearest_nanosecond():
    assert to_ns(1.5) == 1_500_000_000 and to_ns(2.9999999996e-9) == 3 and to_ns(0.1 + 0.2) == 300_000_000
