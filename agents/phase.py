"""The phase clock of docs/methods.md#the-phase-clock."""

from __future__ import annotations

import math


def initial_heading(index: int, n_agents: int) -> float:
    """phi_i(0) = 2 pi i / N + pi / 2: agent i's heading on the initial circle."""
    return 2.0 * math.pi * index / n_agents + math.pi / 2.0


def initial_phase(index: int, n_agents: int) -> float:
    """tau_i(0) = phi_i(0) / (2 pi) mod 1."""
    return (initial_heading(index, n_agents) / (2.0 * math.pi)) % 1.0


def phase(phase0: float, k: int, eta: float) -> float:
    """tau_i(k) = (tau_i(0) + k eta) mod 1.

    The closed form of tau(k+1) = (tau(k) + eta) mod 1: an agent that missed
    readings still knows its phase from the step number of the next one.
    """
    tau = (phase0 + k * eta) % 1.0
    return 0.0 if tau >= 1.0 else tau
