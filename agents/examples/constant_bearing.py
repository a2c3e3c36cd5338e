"""Constant-bearing cyclic pursuit at constant speed (after Bruckstein, Cohen and Efrat's
"ants" and Justh and Krishnaprasad's constant-bearing pursuit).

Each agent steps a fixed distance s towards its predecessor with its line of sight turned
by a constant bearing b:

    x_i(k+1) = x_i(k) + s R(b) (x_{i+1} - x_i) / |x_{i+1} - x_i|

In a regular N-gon the line of sight to the predecessor is pi / N inside the tangent of
the circle; a step of length s along a chord of a circle of radius r is w / 2 inside it,
with s = 2 r sin(w / 2). So with b = pi / N - o the turning N-gon of radius
r = s / (2 sin o) is an equilibrium (``equilibrium_radius``), and a stable one: from a
random start the swarm settles on that circle, evenly spaced.

    python deploy/run_swarm.py --inproc --initial random \\
        --controller agents.examples.constant_bearing --controller-param speed=0.5

Parameters: ``speed`` (s, per step, default 0.5), ``bearing_offset`` (o in radians,
default 0.05). Telemetry: ``gap``, the distance to the predecessor.
"""

import math

DEFAULT_SPEED = 0.5
DEFAULT_OFFSET = 0.05


def equilibrium_radius(speed: float, offset: float) -> float:
    """The radius of the turning regular N-gon of bearing pi / N - offset."""
    return speed / (2.0 * math.sin(offset))


def make_controller(context):
    speed = float(context.params.get("speed", DEFAULT_SPEED))
    offset = float(context.params.get("bearing_offset", DEFAULT_OFFSET))
    if not speed > 0.0 or not 0.0 < offset < math.pi / context.n_agents:
        raise ValueError(
            f"need speed > 0 and 0 < bearing_offset < pi / N, got {speed} and {offset}"
        )
    bearing = math.pi / context.n_agents - offset
    c, s = math.cos(bearing), math.sin(bearing)

    def step(reading):
        x, y = reading.rel
        gap = math.hypot(x, y)
        if gap == 0.0:
            return (0.0, 0.0), {"gap": 0.0}
        x, y = x / gap, y / gap
        return (speed * (c * x - s * y), speed * (s * x + c * y)), {"gap": gap}

    return step
