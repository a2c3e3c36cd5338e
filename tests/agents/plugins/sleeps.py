"""A test plug-in whose step sleeps past a step timeout of 0.2 s at step 2."""

import time


def make_controller(context):
    def step(reading):
        if reading.k == 2 and context.index == 0:
            time.sleep(float(context.params.get("sleep", 0.5)))
        return (0.1, 0.0)

    return step
