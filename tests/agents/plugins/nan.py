"""A test plug-in that returns NaN at step 3 (agent 1 only)."""


def make_controller(context):
    def step(reading):
        if reading.k >= 3 and context.index == 1:
            return (float("nan"), 0.0), {"note": "nan"}
        return (0.1, 0.0), {"note": "fine"}

    return step
