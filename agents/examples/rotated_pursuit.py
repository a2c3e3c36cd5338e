"""Linear cyclic pursuit with a rotation: Marshall, Broucke and Francis (2004).

Each agent moves towards its predecessor with the line of sight rotated by an angle a:

    x_i(k+1) = x_i(k) + g R(a) (x_{i+1}(k) - x_i(k))

With a = 0 (Bruckstein's linear pursuit) the agents meet at their centroid. With
a = pi / N in continuous time the swarm converges to a regular N-gon that turns about
the centroid at a constant radius; in discrete time with gain g the angle that keeps the
radius constant is a = pi / N - asin(g sin(pi / N)) (``critical_angle``), the default.
Larger angles make the polygon grow, smaller ones shrink it. The polygon that survives
has agent i + 1 clockwise of agent i: from the paper's circle (counter-clockwise order)
the swarm meets at its centroid, from a random start it forms the polygon.

    python deploy/run_swarm.py --inproc --initial random \\
        --controller agents.examples.rotated_pursuit --controller-param gain=0.05

Parameters: ``gain`` (g, default 0.05), ``angle`` (a in radians, default the critical
angle). The reading's ``rel`` and the command are both in the body frame, so the law
needs no shared heading. Telemetry: ``gap``, the distance to the predecessor.
"""

import math

DEFAULT_GAIN = 0.05


def critical_angle(n_agents: int, gain: float) -> float:
    """The rotation at which the regular N-gon of the discrete law keeps its radius."""
    return math.pi / n_agents - math.asin(gain * math.sin(math.pi / n_agents))


def make_controller(context):
    gain = float(context.params.get("gain", DEFAULT_GAIN))
    if not 0.0 < gain < 1.0:
        raise ValueError(f"gain must lie in (0, 1), got {gain}")
    angle = float(context.params.get("angle", critical_angle(context.n_agents, gain)))
    c, s = gain * math.cos(angle), gain * math.sin(angle)

    def step(reading):
        x, y = reading.rel
        return (c * x - s * y, s * x + c * y), {"gap": math.hypot(x, y)}

    return step
