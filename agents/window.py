"""Which readings an agent answers: the step window of the agent node.

One implementation, used by the node (``agents.node.AgentLoop``) and by whoever must
know what the node will do with a reading (``recorder.replay.drive`` feeding a node a recorded
stream).
"""

from __future__ import annotations

# Readings are accepted for steps in (last_k, last_k + STEP_WINDOW], last_k being the
# step last answered: a reading claiming a step far ahead (a forger's, or a corrupted
# one) would otherwise make every real reading after it look stale for the rest of the
# run. 100 steps is one lap of the shape at the paper's eta, 5 s at 20 Hz: more than
# any link delay or run of dropped readings of a working run. A real jump beyond it (an
# agent frozen for longer, a world restarted ahead) costs one reading: a second reading
# ahead of the first refused one, within the window of it, is followed. Until a reading
# has confirmed the first one answered (the next one in its window), a jump back is
# followed the same way, so that a forged first reading cannot make the agent deaf.
STEP_WINDOW = 100


class StepWindow:
    """The window's state: ``admit(k)`` for each reading in arrival order, then
    ``answered(k)`` once a reading it admitted was answered.

    A new window (last_k = -1, as in a restarted agent) admits its first reading at any
    step.
    """

    def __init__(self, window: int = STEP_WINDOW) -> None:
        self.window = window
        self.last_k = -1  # the step last answered
        self._candidate: int | None = None  # the step of the last reading out of window
        self._confirmed = False  # the last answered reading followed one in its window
        self._confirms = False  # what answering the reading admitted last would confirm

    def admit(self, k: int) -> str | None:
        """None if a reading of step ``k`` is to be answered, else why not: ``stale``
        (answered already, or behind) or ``future-step`` (beyond the window)."""
        last, window = self.last_k, self.window
        if k == last:
            return "stale"
        in_window = last < k <= last + window
        if last >= 0 and not in_window:
            behind = k <= last
            if behind and self._confirmed:  # reordered or repeated: the usual stale
                return "stale"
            candidate, self._candidate = self._candidate, k
            if candidate is None or not candidate < k <= candidate + window:
                return "stale" if behind else "future-step"
            in_window = True  # two readings agree on a new step count: follow them
        self._candidate = None
        self._confirms = last >= 0 and in_window
        return None

    def answered(self, k: int) -> None:
        """The reading of step ``k``, admitted last, was answered."""
        self.last_k = k
        self._confirmed = self._confirms
