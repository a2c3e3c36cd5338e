"""The agent's step window (agents.window), the one the node and the drive share."""

from agents.window import STEP_WINDOW, StepWindow


def feed(window, steps):
    """What the window says of each step in turn, answering every admitted one."""
    verdicts = []
    for k in steps:
        verdict = window.admit(k)
        if verdict is None:
            window.answered(k)
        verdicts.append(verdict)
    return verdicts


def test_the_first_reading_at_any_step_then_only_within_the_window_ahead():
    w = StepWindow()
    assert feed(w, [500, 501, 501, 499, 501 + STEP_WINDOW]) == [None, None, "stale", "stale", None]
    assert w.last_k == 501 + STEP_WINDOW
    assert feed(StepWindow(), [3, 3 + STEP_WINDOW + 1]) == [None, "future-step"]


def test_a_jump_ahead_is_followed_on_the_second_reading_that_agrees():
    w = StepWindow()
    assert feed(w, [3, 4, 10**6, 10**6 + 1, 5]) == [None, None, "future-step", None, "stale"]
    assert w.last_k == 10**6 + 1


def test_a_jump_back_is_followed_until_a_reading_confirmed_the_first():
    w = StepWindow()  # a forged first reading far ahead cannot make the agent deaf
    assert feed(w, [10**6, 5, 6, 7]) == [None, "stale", None, None]
    confirmed = StepWindow()
    assert feed(confirmed, [5, 6, 1, 2]) == [None, None, "stale", "stale"]


def test_a_reading_admitted_but_not_answered_leaves_the_window_where_it_was():
    w = StepWindow()
    assert w.admit(7) is None  # the controller could not use it: not answered
    assert w.last_k == -1 and w.admit(7) is None
