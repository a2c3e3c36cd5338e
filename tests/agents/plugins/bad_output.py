"""A test plug-in that returns no pair, its factory checks a parameter."""


def make_controller(context):
    if context.params.get("mode", "text") not in ("text", "triple"):
        raise ValueError(f"mode must be text or triple, got {context.params['mode']!r}")

    def step(reading):
        return "north" if context.params.get("mode", "text") == "text" else (1.0, 2.0, 3.0)

    return step
