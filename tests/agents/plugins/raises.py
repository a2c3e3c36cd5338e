"""A test plug-in whose step raises at step 5."""


def make_controller(context):
    def step(reading):
        if reading.k >= 5:
            raise RuntimeError(f"agent {context.index} gave up\nsecond line")
        return (0.1, 0.0)

    return step
