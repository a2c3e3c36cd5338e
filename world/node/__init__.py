"""The world node: the emulated rovers on the bus (docs/protocol.md and docs/configuration.md).

It is the hub of the star: it listens, holds the world's liveliness token,
answers ``world/run``, waits until every agent (and the recorder) is there,
then steps the world. In ``lockstep`` it publishes the readings of step k,
waits for the commands that answer them (at most ``step_timeout``),
integrates, and goes on. In ``realtime`` it ticks at ``rate`` Hz by the wall
clock and applies whatever commands have arrived. An agent whose token goes
away, or that misses the step timeout, is lost: an event is published and
its rover stops; the rest run on. A lost agent whose token comes back (a
restarted process) rejoins. When the recorder's token goes, the run pauses
(at most ``recorder_timeout``) until a recorder is back.

At the end it prints one ``summary <json>`` line and publishes the same JSON
as a ``run-summary`` event before ``run-end``. Exit status: 0 complete, 1 bus
error or not ready, 3 recorder lost or every agent lost, 130/143 stopped by
SIGINT/SIGTERM.

    python -m world --config run.json --listen tcp/127.0.0.1:7447

Its parts, one module each: ``inbox`` (what Zenoh's threads hand over), ``outbox``
(every put and progress line), ``presence`` (agents there, lost, rejoined, refused),
``rovers`` (real rovers' poses and ``cmd_vel``), ``recorder_gate`` (the pause and the
lead), ``clocks`` (lockstep and realtime), composed by ``shell.WorldNode``; the lines
to the launcher are ``world.stdout``'s.
"""

from world.node.config import WorldNodeConfig, pace_problem
from world.node.shell import WorldNode, main

__all__ = ["WorldNode", "WorldNodeConfig", "main", "pace_problem"]
