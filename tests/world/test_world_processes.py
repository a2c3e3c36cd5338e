"""The world node as a real process: its summary, signatures, pauses, rejoins and signals."""

import json
import signal
import time

import pytest
from conftest import wait_for
from worldproc import Watcher, WorldProcs

from agents.runconfig import RunConfig
from bus import keys
from bus.links import LinkTable
from bus.messages import Command
from bus.signing import SECRET_ENV, Signer, new_secret
from deploy.inproc import run_inproc
from world.stdout import PAUSED, READY, RESUMED

pytestmark = pytest.mark.processes


@pytest.fixture
def procs(tmp_path):
    made = []

    def make(config, *args, env=None):
        p = WorldProcs(tmp_path, config, *args, env=env)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def test_lockstep_summary_links_and_signed_world_messages(tmp_path, procs):
    secret = new_secret()
    links = LinkTable.from_options(3, latency=0.05, dropout=0.2).to_wire()
    cfg = RunConfig(run_id="sig", n_agents=3, steps=60, seed=4, links=links)
    p = procs(cfg, "--no-recorder", env={SECRET_ENV: secret})
    watcher = Watcher(p.port, cfg.run_id)
    try:
        p.start_agents()
        summary = p.summary()
        assert p.wait_world() == 0, p.world_err()
        assert summary["outcome"] == "complete" and summary["steps"] == summary["planned"] == 60
        assert summary["moved"] is True and summary["lost"] == [] and summary["clock"] == "lockstep"
        assert set(summary["step_ms"]) == {"p50", "p99", "max"} and summary["run_seconds"] > 0
        down, up = summary["links"]["down"], summary["links"]["up"]
        assert down["sent"] == 180 and 0 < down["dropped"] < 90 and down["delayed"] > 0
        assert up["sent"] == down["delivered"] and up["dropped"] > 0
        per_agent = summary["links"]["per_agent"]
        assert sum(per_agent[str(i)]["down"]["dropped"] for i in range(3)) == down["dropped"]
        reference = run_inproc(cfg, tmp_path / "inproc.mcap").summary  # the same fates
        assert summary["links"] == reference["links"] and summary["rejected"] == {}
        watcher.wait_event("run-end")
        signer = Signer(bytes.fromhex(secret))
        assert len(watcher.state_log) == 61
        for _, payload, tag in watcher.state_log:
            assert signer.verify(keys.world_state("sig"), payload, tag)
        for event, payload, tag in watcher.event_log:
            assert signer.verify(keys.event("sig"), payload, tag), event
        run_summary = [e for e, _, _ in watcher.event_log if e.kind == "run-summary"]
        # the log keeps the summary without its wall-clock figures (two runs, same bytes)
        wall_clock = ("run_seconds", "step_ms", "paused_seconds")
        logged = {k: v for k, v in summary.items() if k not in wall_clock}
        assert [json.loads(e.detail) for e in run_summary] == [{**logged, "run_seconds": None}]
    finally:
        watcher.close()


def test_realtime_rejects_commands_for_steps_never_published(tmp_path, procs):
    cfg = RunConfig(run_id="rogue", n_agents=3, steps=50, clock="realtime", rate=20.0, dt=0.05)
    p = procs(cfg, "--no-recorder")
    watcher = Watcher(p.port, cfg.run_id)
    try:
        p.start_agents()
        p.wait_line(lambda s: s == READY)
        for _ in range(20):
            watcher.put(keys.cmd("rogue", 0), Command(k=2**40, v=(50.0, 0.0)).encode())
        for _ in range(2000):  # a flood: world-drops events stay at about one a second
            watcher.put(keys.cmd("rogue", 1), b"\xc1 not msgpack")
        summary = p.summary()
        assert p.wait_world() == 0, p.world_err()
        assert summary["rejected"]["cmd"]["future-step"] == 20
        assert summary["rejected"]["cmd"]["decode"] == 2000
        ticks = summary["ticks"]
        assert 10 < ticks["rate_hz"] < 30 and ticks["max_ms"] >= ticks["p99_ms"] >= ticks["p50_ms"]
        watcher.wait_event("run-end")
        states = [s for s, _, _ in watcher.state_log]
        assert states[-1].last_cmd[0] > 40  # rover 0 kept following its agent's commands
        drops = [e for e, _, _ in watcher.event_log if e.kind == "world-drops"]
        assert drops and json.loads(drops[-1].detail) == summary["rejected"]
        assert len(drops) <= summary["run_seconds"] + 2
    finally:
        watcher.close()


def test_a_lost_recorder_pauses_the_run_and_a_new_one_resumes_it(tmp_path, procs):
    cfg = RunConfig(run_id="rec", n_agents=3, steps=100_000)
    p = procs(cfg, "--recorder-timeout", "20")
    watcher = Watcher(p.port, cfg.run_id)
    try:
        p.start_agents()
        first = p.start_recorder(tmp_path / "a.mcap")
        p.wait_line(lambda s: s == READY)
        wait_for(lambda: watcher.last_k() >= 20, "step 20")
        first.kill()  # SIGKILL: its token goes at once
        p.wait_line(lambda s: s == PAUSED)
        watcher.wait_event("recorder-lost")  # published after the last state before the pause
        paused_at = watcher.last_k()
        time.sleep(0.8)
        assert watcher.last_k() == paused_at  # no step while no recorder
        p.start_recorder(tmp_path / "b.mcap")
        p.wait_line(lambda s: s == RESUMED, timeout=15)
        wait_for(lambda: watcher.last_k() >= paused_at + 20, "20 steps after the resume")
        assert watcher.wait_event("recorder-back").k in (paused_at, paused_at + 1)
        p.world.send_signal(signal.SIGTERM)
        summary = p.summary()
        assert p.wait_world() == 143
        assert summary["outcome"] == "stopped" and summary["paused_seconds"] > 0.8
    finally:
        watcher.close()


def test_a_recorder_gone_longer_than_the_timeout_fails_the_run(tmp_path, procs):
    cfg = RunConfig(run_id="gone", n_agents=2, steps=100_000)
    p = procs(cfg, "--recorder-timeout", "0.5")
    p.start_agents()
    recorder = p.start_recorder(tmp_path / "a.mcap")
    p.wait_line(lambda s: s == READY)
    recorder.kill()
    summary = p.summary()
    assert p.wait_world() == 3
    assert summary["outcome"] == "recorder-lost" and summary["steps"] < 100_000


def test_a_restarted_agent_rejoins_and_all_agents_lost_fails(tmp_path, procs):
    cfg = RunConfig(run_id="back", n_agents=3, steps=100_000)
    p = procs(cfg, "--no-recorder")
    watcher = Watcher(p.port, cfg.run_id)
    try:
        p.start_agents()
        p.wait_line(lambda s: s == READY)
        p.agents[1].kill()
        p.agents[1].wait()
        lost = watcher.wait_event("agent-lost")
        assert lost.agent == 1
        p.start_agent(1)
        back = watcher.wait_event("agent-rejoined")
        assert back.agent == 1 and back.k >= lost.k

        def moving():
            watcher.poll()
            state = watcher.state_log[-1][0]
            return state if state.alive[1] and state.last_cmd[1] > back.k else None

        state = wait_for(moving, "rover 1 moving again")
        assert state.alive == (True, True, True)
        for agent in p.agents.values():
            agent.kill()
        summary = p.summary()
        assert p.wait_world() == 3
        assert summary["outcome"] == "all-agents-lost" and summary["lost"] == [0, 1, 2]
    finally:
        watcher.close()


def test_a_closed_stdout_does_not_kill_the_world_and_sigint_stops_it(tmp_path, procs):
    cfg = RunConfig(run_id="pipe", n_agents=2, steps=100_000)
    p = procs(cfg, "--no-recorder")
    watcher = Watcher(p.port, cfg.run_id)
    try:
        p.start_agents()
        p.wait_line(lambda s: s == READY)
        p.world.stdout.close()  # the launcher is gone
        k = watcher.last_k()
        world_ended = lambda: None if p.world.poll() is None else "the world exited"  # noqa: E731
        wait_for(lambda: watcher.last_k() > k + 10, "steps after the close", unless=world_ended)
        p.world.send_signal(signal.SIGINT)
        assert p.wait_world() == 130
        assert watcher.wait_event("run-end").detail.endswith("(stopped)")
        assert "Traceback" not in p.world_err() and "BrokenPipe" not in p.world_err()
    finally:
        watcher.close()


def test_realtime_pauses_without_a_recorder_and_resumes_at_its_rate(tmp_path, procs):
    cfg = RunConfig(run_id="rtp", n_agents=2, steps=100_000, clock="realtime", rate=20.0, dt=0.05)
    p = procs(cfg)
    watcher = Watcher(p.port, cfg.run_id)
    try:
        p.start_agents()
        first = p.start_recorder(tmp_path / "a.mcap")
        p.wait_line(lambda s: s == READY)
        wait_for(lambda: watcher.last_k() >= 10, "tick 10")
        first.kill()
        p.wait_line(lambda s: s == PAUSED)
        watcher.wait_event("recorder-lost")  # published after the last state before the pause
        paused_at = watcher.last_k()
        time.sleep(1.0)
        assert watcher.last_k() == paused_at  # no tick while paused
        p.start_recorder(tmp_path / "b.mcap")
        p.wait_line(lambda s: s == RESUMED, timeout=15)
        resumed = time.monotonic()
        ticks = wait_for(lambda: max(0, watcher.last_k() - paused_at - 4), "5 ticks") + 4
        elapsed = time.monotonic() - resumed
        # the clock was shifted: no burst of the ticks missed while paused (20 a second)
        assert ticks <= 20 * elapsed + 5, (ticks, elapsed)
        p.world.send_signal(signal.SIGTERM)
        summary = p.summary()
        assert p.wait_world() == 143
        assert summary["ticks"]["overruns"] <= 3 and summary["paused_seconds"] > 1.0
    finally:
        watcher.close()


def test_rovers_that_never_move_are_reported(tmp_path, procs):
    links = LinkTable.from_options(2, dropout=1.0).to_wire()
    cfg = RunConfig(run_id="still", n_agents=2, steps=30, links=links)
    p = procs(cfg, "--no-recorder")
    p.start_agents()
    summary = p.summary()
    assert p.wait_world() == 0
    assert summary["outcome"] == "complete" and summary["moved"] is False
    assert summary["links"]["down"] == {
        "sent": 60, "dropped": 60, "delayed": 0, "merged": 0, "delivered": 0
    }  # fmt: skip


def test_sigterm_before_the_run_starts_is_a_clean_stop(tmp_path, procs):
    cfg = RunConfig(run_id="early", n_agents=2, steps=30)
    p = procs(cfg)
    watcher = Watcher(p.port, cfg.run_id)  # the world's token: its handlers are in place
    try:
        p.world.send_signal(signal.SIGTERM)
        summary = p.summary()
        assert p.wait_world() == 143
        assert summary["outcome"] == "stopped" and summary["steps"] == 0
        assert "Traceback" not in p.world_err()
    finally:
        watcher.close()
