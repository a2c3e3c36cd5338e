"""Every wait of the world node has a deadline (real processes on loopback)."""

import threading

import pytest
from worldproc import WorldProcs

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Flushed
from bus.session import guest_config
from bus.shell import open_when_ready
from world.stdout import READY

pytestmark = pytest.mark.processes


def report_until(session, cfg: RunConfig, done: threading.Event) -> None:
    """A stuck recorder's flushed report, every 0.25 s until ``done``."""
    while not done.wait(0.25):
        session.put(keys.recorder_flushed(cfg.run_id), Flushed(k=-1).encode())


def test_a_recorder_whose_flushed_step_stands_still_fails_the_run(tmp_path):
    """A recorder that is there (its token) but never flushes past step -1: the world waits
    at its recorder lead for --recorder-timeout, then fails the run as for a lost one."""
    cfg = RunConfig(run_id="stuck", n_agents=2, steps=10**6)
    p = WorldProcs(tmp_path, cfg, "--recorder-timeout", "2", "--recorder-lead", "10")
    try:
        with open_when_ready(guest_config(p.port, cfg.run_id), 10.0) as session:  # a node
            token = session.liveliness().declare_token(keys.recorder_token(cfg.run_id))
            p.start_agents()
            # the world starts at the recorder's first report; as a recorder does, repeat
            # it (the world's subscriber may not be there yet), never past step -1
            ready = threading.Event()
            reporter = threading.Thread(target=report_until, args=(session, cfg, ready))
            reporter.start()
            try:
                p.wait_line(lambda line: line == READY)
            finally:
                ready.set()
                reporter.join()
            summary = p.summary(timeout=30.0)
            token.undeclare()
        assert p.wait_world() == 3, p.world_err()
        # steps 0-9 run: the lead (10) counts from the step before the recorder came (-1)
        assert summary["outcome"] == "recorder-lost" and summary["steps"] == 10, summary
        assert "recorder stuck, no flush past step -1 in 2 s: run failed" in p.world_err()
    finally:
        p.close()
