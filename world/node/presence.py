"""The world node's agents: who is there before step 0, who is lost (a token gone, a
step timeout, a real rover's poses stopped), who rejoins, and who was refused."""

from __future__ import annotations

import threading
import time

import zenoh

from bus.errors import MessageError
from bus.messages import Event
from bus.shell import log
from bus.stopflag import StopFlag
from world.engine import StepEngine
from world.node.config import NAME, RunStatus
from world.node.inbox import Inbox
from world.node.outbox import Outbox
from world.node.rovers import RealRovers

READY_POLL = 0.2  # seconds between looks for a stop while waiting for the nodes


class Presence:
    """The run's agents as the world sees them: ``lost`` now, every loss in ``losses``
    (agent, step, kind, the step it rejoined at), and the second processes ``refused``."""

    def __init__(
        self,
        engine: StepEngine,
        inbox: Inbox,
        outbox: Outbox,
        rovers: RealRovers,
        status: RunStatus,
        stop: StopFlag,
    ) -> None:
        self.engine = engine
        self.inbox = inbox
        self.outbox = outbox
        self.rovers = rovers
        self.status = status
        self.stop = stop
        self.n_agents = engine.n_agents
        self.lost: set[int] = set()
        self.losses: list[dict] = []  # every loss: agent, step, kind, the step it rejoined at
        self.refused: dict[int, int] = {}  # agent: second processes refused its index
        self._refused_lock = threading.Lock()

    def wait_until_ready(self, timeout: float, with_recorder: bool) -> bool:
        """Wait (at most ``timeout`` seconds) until every agent's token and every real
        rover's pose is in, and, ``with_recorder``, the recorder's first flush report (its
        log's header is on disk); False, saying what is missing, if they are not."""
        deadline = time.monotonic() + timeout
        inbox, poses, robots = self.inbox, self.rovers.poses, self.rovers.robots
        with inbox.changed:
            while not self.stop.is_set():
                agents_in = len(inbox.present) == self.n_agents
                robots_in = not poses.missing(robots)
                recorder_in = inbox.recorder and inbox.flush_reports
                if agents_in and robots_in and (recorder_in or not with_recorder):
                    inbox.back.clear()
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(set(range(self.n_agents)) - inbox.present)
                    no_pose = poses.missing(robots)
                    log(
                        NAME,
                        f"not ready after {timeout:g} s: agents {missing} "
                        f"missing, recorder {'in' if inbox.recorder else 'missing'}"
                        + (f", no pose from real rovers {no_pose}" if no_pose else ""),
                    )
                    return False
                inbox.changed.wait(min(left, READY_POLL))
        return False

    def lose(self, agent: int, k: int, kind: str, detail: str) -> None:
        """Agent ``agent`` is lost at step k (``kind``: agent-lost, agent-timeout or
        robot-lost): its rover stops, an event says why."""
        if agent in self.lost:
            return
        self.lost.add(agent)
        self.losses.append({"agent": agent, "k": k, "kind": kind, "rejoined": None})
        self.engine.lose(agent)
        self.outbox.event(kind, k, agent, detail)
        self.rovers.stop_rover(agent, k)  # a real rover: stop it now

    def look(self, k: int) -> set[int]:
        """Agents whose token went away since the last look are lost; lost ones whose
        token is back rejoin (from this step's reading, or, looked at after a step's wait,
        the next one's); the agents that rejoined."""
        inbox = self.inbox
        with inbox.changed:
            gone, inbox.gone = inbox.gone, set()
            back, inbox.back = inbox.back, set()
            back &= inbox.present
        for agent in sorted(gone):
            self.lose(agent, k, "agent-lost", "liveliness token gone")
        rejoined = {agent for agent in back if agent in self.lost}
        for agent in sorted(rejoined):
            self.lost.discard(agent)
            for loss in self.losses:
                if loss["agent"] == agent and loss["rejoined"] is None:
                    loss["rejoined"] = k
            self.engine.rejoin(agent)
            self.outbox.event("agent-rejoined", k, agent, "liveliness token back")
        return rejoined

    def on_claim(self, query: zenoh.Query) -> None:
        """A process that Zenoh refused agent i's node id (another holds it) says so: it is
        counted, named in an event and in the summary, and told."""
        tail = str(query.key_expr).split("/")
        agent = int(tail[-2]) if len(tail) > 2 and tail[-2].isdecimal() else -1
        if not 0 <= agent < self.n_agents:
            self.engine.rejected.add("claim", "unknown-agent")
            return
        with self._refused_lock:
            self.refused[agent] = self.refused.get(agent, 0) + 1
        k = max(self.status.steps_done, 0)
        self.outbox.event("agent-refused", k, agent, "a second process claimed this index: refused")
        query.reply(query.key_expr, b"refused")

    def on_event(self, sample: zenoh.Sample) -> None:
        """An agent's controller-error event: the summary names the agent and the fault
        (other events, the world's own among them, are the recorder's)."""
        try:
            event = Event.decode(sample.payload.to_bytes())
        except MessageError:
            return  # the recorder counts it
        if event.kind == "controller-error" and event.agent is not None:
            self.engine.controller_error(event.agent, event.detail[:300])

    def add_losses(self, out: dict) -> dict:
        """``losses`` where the world lost an agent, ``refused`` where it refused a second
        process claiming an agent's index (a clean run's summary has neither)."""
        if self.losses:
            out["losses"] = [dict(loss) for loss in self.losses]
        with self._refused_lock:
            if self.refused:
                out["refused"] = {str(i): n for i, n in sorted(self.refused.items())}
        return out
