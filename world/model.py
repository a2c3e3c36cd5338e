"""The rovers and their relative-position sensors (docs/methods.md and docs/protocol.md).

Rover i's odometry frame is rotated by psi_i against the world frame (fixed at the
start); its sensor reports odometry-frame vectors to its predecessor
n(i) = (i + 1) mod N, and its command is an odometry-frame displacement u_i.

- ``single-integrator`` (the paper's rovers, the default): x_i += R(psi_i) u_i.
- ``unicycle``: a differential-drive rover with pose (x_i, y_i, phi_i), phi_i(0) = psi_i
  (its odometry frame is its body frame at the start). The world displacement
  R(psi_i) u_i, turned into the rover's body frame R(-phi_i) and into metres (``scale``,
  metres per unit of the shape), goes through ``world.kinematics.track`` (speed and
  acceleration limits) and the rover drives the resulting (v, omega) for one step.

A real rover (``real``) is not integrated: ``set_pose`` sets it from its localisation,
and ``apply`` only computes its (v, omega) with the same tracker and limits
(``velocity_command``), whatever the emulated rovers' kinematics.
Sensors (``world.sensors.SensorModel``) may add seeded noise and a range limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agents.phase import initial_phase
from agents.runconfig import RunConfig
from bus.messages import Sensor
from world import kinematics
from world.errors import WorldError
from world.kinematics import Limits
from world.sensors import SensorModel

# The stream of the run seed that draws the body frames (agents use their own streams).
FRAME_STREAM = 0x5F5A
INITIAL_STREAM = 0x1A17  # the random initial layout's stream of the seed


def initial_positions(n_agents: int, radius: float = 15.0) -> np.ndarray:
    """x_i(0) = radius (cos(2 pi i / N), sin(2 pi i / N))."""
    a = 2.0 * np.pi * np.arange(n_agents) / n_agents
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def draw_frames(n_agents: int, seed: int, frame_spread: float = math.pi) -> np.ndarray:
    """psi_i uniform in [-frame_spread, frame_spread), drawn from the run seed."""
    rng = np.random.default_rng([seed, FRAME_STREAM])
    return rng.uniform(-frame_spread, frame_spread, n_agents)


def random_positions(n_agents: int, seed: int, radius: float) -> np.ndarray:
    """N positions uniform in the disc of ``radius``, drawn from the run seed (scalar
    math: numpy's vectorised sin and cos may differ in the last bit between CPUs)."""
    rng = np.random.default_rng([seed, INITIAL_STREAM])
    u, a = rng.uniform(0.0, 1.0, n_agents), rng.uniform(0.0, 2.0 * math.pi, n_agents)
    r = [radius * math.sqrt(x) for x in u.tolist()]
    return np.array([[ri * math.cos(ai), ri * math.sin(ai)] for ri, ai in zip(r, a.tolist())])


def start_poses(config: RunConfig) -> tuple[np.ndarray, np.ndarray]:
    """(x_i(0), psi_i) of ``config.initial``: the paper's circle, a random layout, or
    the configured poses (their headings, where given, replace the drawn frames)."""
    n = config.n_agents
    psi = draw_frames(n, config.seed, config.frame_spread)
    if config.initial == "circle":
        return initial_positions(n, config.radius), psi
    if config.initial == "random":
        return random_positions(n, config.seed, config.radius), psi
    poses = np.array(config.initial, dtype=float)
    return poses[:, :2], (poses[:, 2] if poses.shape[1] == 3 else psi)


def config_step_seconds(config: RunConfig) -> float:
    """Seconds of one step: ``dt`` in lockstep, one tick (1 / rate) in realtime."""
    return config.dt if config.clock == "lockstep" else 1.0 / config.rate


class WorldModel:
    """Positions, body frames and the sensor model of N rovers.

    The step (``observe``, ``apply``) is a loop over plain floats: at the N of a swarm
    (tens of rovers) it costs a fraction of numpy's per-call overhead, and it gives the
    same bits as the vectorised formulas, which the tests hold it to.

    ``step_seconds`` is the time the tracker has for one step (default ``dt``).
    """

    def __init__(
        self,
        positions: np.ndarray,
        psi: np.ndarray,
        *,
        with_heading: bool,
        dt: float = 0.05,
        kinematics: str = "single-integrator",
        scale: float = 0.005,
        limits: Limits | None = None,
        step_seconds: float | None = None,
        sensors: SensorModel | None = None,
        real: Sequence[int] = (),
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
        self._xy: list[tuple[float, float]] = [(x, y) for x, y in positions.tolist()]
        self._previous: list[tuple[float, float]] | None = None
        self.psi = psi
        self.with_heading = with_heading
        self.dt = dt
        # rotations as (cos, sin) of each frame, computed once, as numpy computes them
        self._rotation = list(zip(np.cos(psi).tolist(), np.sin(psi).tolist()))
        self._heading = psi.tolist()
        self._phase0 = [initial_phase(i, n) for i in range(n)]
        if kinematics not in kinematics_names():
            raise WorldError(f"kinematics must be one of {', '.join(kinematics_names())}")
        if not (math.isfinite(scale) and scale > 0.0):
            raise WorldError(f"scale must be finite and > 0, got {scale!r}")
        self.kinematics = kinematics
        self.scale = scale
        self.limits = limits if limits is not None else Limits()
        self.step_seconds = dt if step_seconds is None else step_seconds
        self.sensors = sensors if sensors is not None else SensorModel()
        bad = [i for i in real if not (type(i) is int and 0 <= i < n)]
        if bad or len(set(real)) != len(real):
            raise WorldError(f"real rovers must be distinct indices in [0, {n}), got {list(real)}")
        self.real = frozenset(real)
        self._phi = list(self._heading)  # the rovers' headings (unicycle and real rovers)
        self._vw: list[tuple[float, float] | None] = [None] * n  # last (v, omega), SI
        self._plain = kinematics == "single-integrator" and not self.real
        self.lost_readings = [0] * n  # readings lost: predecessor beyond max_range
        self.lost_prev = [0] * n  # rel_prev sent as nil: beyond max_range

    @classmethod
    def from_config(cls, config: RunConfig) -> WorldModel:
        return cls(
            *start_poses(config),
            with_heading=config.method == 1,
            dt=config.dt,
            kinematics=config.kinematics,
            scale=config.scale,
            limits=Limits(
                config.max_speed, config.max_turn_rate, config.max_accel, config.max_turn_accel
            ),
            step_seconds=config_step_seconds(config),
            sensors=SensorModel(
                config.seed,
                config.range_noise,
                config.bearing_noise,
                config.heading_noise,
                config.max_range,
            ),
            real=config.robots,
        )

    @property
    def n_agents(self) -> int:
        return len(self._xy)

    @property
    def positions(self) -> np.ndarray:
        """x_i, shape (N, 2), world frame (a copy)."""
        return np.array(self._xy)

    def position_pairs(self) -> tuple[tuple[float, float], ...]:
        """x_i as (x, y) pairs, what ``world/state`` carries."""
        return tuple(self._xy)

    @property
    def headings(self) -> tuple[float, ...]:
        """phi_i, the rovers' headings in the world frame (psi_i for single integrators)."""
        return tuple(self._phi)

    def set_pose(self, i: int, x: float, y: float, phi: float) -> None:
        """Real rover i is at (x, y) (world frame, shape units), heading phi (rad)."""
        if i not in self.real:
            raise WorldError(f"rover {i} is not real: its pose is the world's")
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(phi)):
            raise WorldError(f"rover {i}: pose ({x!r}, {y!r}, {phi!r}) is not finite")
        self._xy[i] = (float(x), float(y))
        self._phi[i] = kinematics.wrap(float(phi))

    def velocity_command(self, i: int) -> tuple[float, float]:
        """(v, omega) in m/s and rad/s that rover i drives this step (real or unicycle)."""
        if i not in self.real and self.kinematics != "unicycle":
            raise WorldError(f"rover {i} is an emulated single integrator: it has no (v, omega)")
        vw = self._vw[i]
        return (0.0, 0.0) if vw is None else vw

    def _to_body(self, i: int, dx: float, dy: float) -> tuple[float, float]:
        """R(-psi_i) (dx, dy)."""
        c, s = self._rotation[i]
        return (c * dx + s * dy, -s * dx + c * dy)

    def observe(self, k: int) -> list[Sensor | None]:
        """Every rover's reading at step k (docs/protocol.md, the ``sensor`` message).

        ``rel`` is x_n(k) - x_i(k) and ``rel_prev`` is x_n(k-1) - x_i(k), in i's body frame.
        None for a reading the sensor does not make (its predecessor beyond ``max_range``).
        """
        if not self.sensors.perfect:
            return self._observe_imperfect(k)
        xy, previous, n = self._xy, self._previous, len(self._xy)
        t = k * self.dt
        readings = []
        for i in range(n):
            x, y = xy[i]
            nx, ny = xy[(i + 1) % n]
            rel = self._to_body(i, nx - x, ny - y)
            rel_prev = None
            if previous is not None:
                px, py = previous[(i + 1) % n]
                rel_prev = self._to_body(i, px - x, py - y)
            heading = self._heading[i] if self.with_heading else None
            readings.append(Sensor(k, t, rel, rel_prev, heading, self._phase0[i]))
        return readings

    def _observe_imperfect(self, k: int) -> list[Sensor | None]:
        """``observe`` through the sensor model: noise and range."""
        xy, previous, n = self._xy, self._previous, len(self._xy)
        t = k * self.dt
        read = self.sensors.read
        readings: list[Sensor | None] = []
        for i in range(n):
            x, y = xy[i]
            nx, ny = xy[(i + 1) % n]
            rel = self._to_body(i, nx - x, ny - y)
            rel_prev = None
            if previous is not None:
                px, py = previous[(i + 1) % n]
                rel_prev = self._to_body(i, px - x, py - y)
            heading = self._heading[i] if self.with_heading else None
            seen, seen_prev, heading, prev_lost = read(i, k, rel, rel_prev, heading)
            if seen is None:
                self.lost_readings[i] += 1
                readings.append(None)
                continue
            self.lost_prev[i] += prev_lost
            readings.append(Sensor(k, t, seen, seen_prev, heading, self._phase0[i]))
        return readings

    def apply(self, body_displacements: Sequence[Sequence[float]]) -> list[int]:
        """Every rover makes its command u_i; a zero row stops it (section docstring).

        Single integrator: x_i += R(psi_i) u_i. A rover whose new position would not be
        finite (a non-finite command, or one that overflows) stays where it is; the
        indices of such rovers are returned.
        """
        if len(body_displacements) != len(self._xy):
            raise WorldError(f"{len(body_displacements)} displacements for {len(self._xy)} rovers")
        if not self._plain:
            return self._apply_tracked(body_displacements)
        moved = []
        refused = []
        for i, ((x, y), (c, s), (ux, uy)) in enumerate(
            zip(self._xy, self._rotation, body_displacements)
        ):
            nx, ny = x + (c * ux - s * uy), y + (s * ux + c * uy)
            if nx - nx == 0.0 and ny - ny == 0.0:  # finite: inf - inf and nan are nan
                moved.append((nx, ny))
            else:
                moved.append((x, y))
                refused.append(i)
        self._previous, self._xy = self._xy, moved
        return refused

    def _apply_tracked(self, body_displacements: Sequence[Sequence[float]]) -> list[int]:
        """``apply`` with unicycles or real rovers: each tracked rover gets (v, omega)."""
        unicycle = self.kinematics == "unicycle"
        scale, dt, limits = self.scale, self.step_seconds, self.limits
        moved = []
        refused = []
        for i, ((x, y), (c, s), (ux, uy)) in enumerate(
            zip(self._xy, self._rotation, body_displacements)
        ):
            wx, wy = c * ux - s * uy, s * ux + c * uy  # world frame, shape units
            real = i in self.real
            if not (unicycle or real):
                nx, ny = x + wx, y + wy
                if nx - nx == 0.0 and ny - ny == 0.0:
                    moved.append((nx, ny))
                else:
                    moved.append((x, y))
                    refused.append(i)
                continue
            phi = self._phi[i]
            cp, sp = math.cos(phi), math.sin(phi)
            bx, by = (cp * wx + sp * wy) * scale, (-sp * wx + cp * wy) * scale  # body, metres
            if not (math.isfinite(bx) and math.isfinite(by)):
                bx, by = 0.0, 0.0
                refused.append(i)
            v0, w0 = self._vw[i] or (0.0, 0.0)
            v, w = kinematics.track(bx, by, v0, w0, dt, limits)
            self._vw[i] = (v, w)
            if real:
                moved.append((x, y))  # where it is until its localisation says otherwise
                continue
            dx, dy, self._phi[i] = kinematics.step(0.0, 0.0, phi, v, w, dt)
            moved.append((x + dx / scale, y + dy / scale))
        self._previous, self._xy = self._xy, moved
        return refused


def kinematics_names() -> tuple[str, ...]:
    """The kinematics a rover may have."""
    return kinematics.KINEMATICS
