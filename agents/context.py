"""What a controller plug-in is built from (agents/plugin.py, docs/controllers.md)."""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass

from agents.runconfig import RunConfig
from agents.shapes import Shape


@dataclass(frozen=True)
class Context:
    """What a controller is built from: who this agent is and the run's constants."""

    index: int  # i, this agent's index
    n_agents: int
    eta: float  # the phase step: one lap of the shape in 1 / eta steps
    alpha: float  # the pursuit gain of the paper's methods
    seed: int
    rng: random.Random  # this agent's own generator (agent_rng(seed, i)): same in every process
    shape: Shape  # the desired shape: point(t), tangent(t) for t in [0, 1)
    params: Mapping[str, float | str]  # --controller-param KEY=VALUE
    config: RunConfig  # the whole run configuration
