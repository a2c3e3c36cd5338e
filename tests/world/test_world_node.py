"""The world node's pure parts (its bus behaviour is tested on real processes in tests/deploy)."""

from world.node import step_time_summary


def test_step_time_summary_by_nearest_rank():
    seconds = [0.001] * 98 + [0.010, 0.200]
    assert step_time_summary(seconds) == "p50 1.00 ms p99 10.00 ms max 200.00 ms"
    assert step_time_summary([0.002]) == "p50 2.00 ms p99 2.00 ms max 2.00 ms"
