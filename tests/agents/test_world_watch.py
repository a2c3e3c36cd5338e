"""The agent's view of the world (agents.node.WorldWatch): a token gone before run-end is
a lost link to wait out, one gone after it is the run's end."""

from agents.node import EXIT_DONE, EXIT_NO_WORLD, WorldWatch


def test_a_token_gone_before_run_end_is_waited_for_then_given_up():
    watch = WorldWatch()
    assert watch.verdict(5.0, start=0.0, wait=30.0) is None  # no world yet
    assert watch.token(True, 1.0) is None
    assert watch.token(False, 10.0) == "gone"
    assert watch.verdict(39.0, start=0.0, wait=30.0) is None  # still waiting
    assert watch.token(True, 20.0) == "back"
    assert watch.verdict(100.0, start=0.0, wait=30.0) is None
    assert watch.token(False, 200.0) == "gone"
    status, text = watch.verdict(231.0, start=0.0, wait=30.0)
    assert status == EXIT_NO_WORLD and "giving up" in text


def test_a_token_gone_after_run_end_is_the_end_and_no_world_at_all_is_a_failure():
    watch = WorldWatch()
    assert watch.verdict(31.0, start=0.0, wait=30.0)[0] == EXIT_NO_WORLD
    watch.token(True, 32.0)
    watch.ended = True  # what on_event does with a run-end
    assert watch.token(False, 40.0) == "end"
    assert watch.verdict(40.1, start=0.0, wait=30.0)[0] == EXIT_DONE
    late = WorldWatch()
    late.token(True, 0.0)
    assert late.token(False, 1.0) == "gone"  # the DELETE overtook run-end on the wire
    late.ended = True
    assert late.verdict(1.5, start=0.0, wait=30.0) == (EXIT_DONE, "the run has ended: stopping")
