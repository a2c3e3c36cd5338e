"""Single-integrator rovers and their relative-position sensors (SPEC sections 1, 4-6).

The model is vectorised over the N rovers. Rover i's body frame is rotated by
psi_i against the world frame; its sensor reports body-frame vectors to its
predecessor n(i) = (i + 1) mod N, and its command is a body-frame
displacement that the world applies as x_i += R(psi_i) u_i.
"""

from __future__ import annotations

import math

import numpy as np

from agents.phase import initial_phase
from bus.messages import Sensor
from bus.runconfig import RunConfig
from world.errors import WorldError

# The stream of the run seed that draws the body frames (agents use their own streams).
FRAME_STREAM = 0x5F5A


def initial_positions(n_agents: int, radius: float = 15.0) -> np.ndarray:
    """x_i(0) = radius (cos(2 pi i / N), sin(2 pi i / N))."""
    a = 2.0 * np.pi * np.arange(n_agents) / n_agents
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def draw_frames(n_agents: int, seed: int, frame_spread: float = math.pi) -> np.ndarray:
    """psi_i uniform in [-frame_spread, frame_spread), drawn from the run seed."""
    rng = np.random.default_rng([seed, FRAME_STREAM])
    return rng.uniform(-frame_spread, frame_spread, n_agents)


class WorldModel:
    """Positions, body frames and the sensor model of N rovers."""

    def __init__(
        self, positions: np.ndarray, psi: np.ndarray, *, with_heading: bool, dt: float = 0.05
    ) -> None:
        positions = np.array(positions, dtype=float)
        psi = np.array(psi, dtype=float)
        n = len(positions)
        if positions.shape != (n, 2) or psi.shape != (n,) or n < 2:
            raise WorldError(
                f"world needs N >= 2 positions of shape (N, 2) and N frames; "
                f"got positions {positions.shape}, psi {psi.shape}"
            )
        if not (np.isfinite(positions).all() and np.isfinite(psi).all()):
            raise WorldError("world positions and frames must be finite")
        self.positions = positions
        self.previous: np.ndarray | None = None
        self.psi = psi
        self.with_heading = with_heading
        self.dt = dt
        self._cos, self._sin = np.cos(psi), np.sin(psi)
        self._heading = psi.tolist()
        self._phase0 = [initial_phase(i, n) for i in range(n)]

    @classmethod
    def from_config(cls, config: RunConfig) -> WorldModel:
        return cls(
            initial_positions(config.n_agents, config.radius),
            draw_frames(config.n_agents, config.seed, config.frame_spread),
            with_heading=config.method == 1,
            dt=config.dt,
        )

    @property
    def n_agents(self) -> int:
        return len(self.positions)

    def _to_body(self, v: np.ndarray) -> np.ndarray:
        """R(-psi_i) v_i for every row."""
        c, s = self._cos, self._sin
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)

    def observe(self, k: int) -> list[Sensor]:
        """Every rover's reading at step k (SPEC section 8, the ``sensor`` message)."""
        x = self.positions
        rel = self._to_body(np.roll(x, -1, axis=0) - x).tolist()
        if self.previous is None:
            rel_prev = [None] * len(x)
        else:
            rel_prev = self._to_body(np.roll(self.previous, -1, axis=0) - x).tolist()
        t = k * self.dt
        heading = self._heading if self.with_heading else [None] * len(x)
        return [
            Sensor(
                k=k,
                t=t,
                rel=tuple(r),
                rel_prev=None if p is None else tuple(p),
                heading=h,
                phase0=p0,
            )
            for r, p, h, p0 in zip(rel, rel_prev, heading, self._phase0)
        ]

    def apply(self, body_displacements: np.ndarray) -> None:
        """x_i += R(psi_i) u_i for every rover; a zero row leaves a rover where it is."""
        u = np.asarray(body_displacements, dtype=float)
        c, s = self._cos, self._sin
        world = np.stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]], axis=1)
        self.previous = self.positions
        self.positions = self.positions + world
