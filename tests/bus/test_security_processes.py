"""The secure profile with real processes: who can connect, what the world refuses, and a
whole run under the profile equal, state for state, to the same run without it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import agent_command

from agents.runconfig import RunConfig
from bus import keys
from bus.security import ca_file, encode
from bus.session import free_tcp_port
from deploy.secure import init, write_config
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log
from world.stdout import LineKind, parse_line

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[2]
PROBE = str(ROOT / "tests" / "bus" / "secure_probe.py")
LAUNCHER = str(ROOT / "deploy" / "run_swarm.py")


def probe(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, PROBE, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


@pytest.fixture(scope="module")
def keys_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("keys") / "secure"
    init(folder, 3)
    return folder


def test_only_a_certificate_of_the_ca_connects(tmp_path, keys_dir):
    other = tmp_path / "other-ca"
    init(other, 3)
    config = RunConfig(run_id="conn", n_agents=3)
    config.to_file(tmp_path / "run.json")
    configs = {
        "world": write_config(keys_dir, "world", config, tmp_path / "world.json5"),
        "ours": write_config(keys_dir, "agent-0", config, tmp_path / "agent-0.json5"),
        "other CA": write_config(other, "agent-0", config, tmp_path / "other.json5"),
    }
    # trusts our CA, shows no certificate of its own
    no_cert = tmp_path / "no-cert.json5"
    no_cert.write_text(
        encode({"transport": {"link": {"tls": {"root_ca_certificate": str(ca_file(keys_dir))}}}})
    )
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    world = subprocess.Popen(
        [sys.executable, "-m", "world", "--config", str(tmp_path / "run.json"), "--listen",
         endpoint, "--zenoh-config", str(configs["world"]), "--ready-timeout", "60"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        ours = probe("connect", "--connect", endpoint, "--zenoh-config", str(configs["ours"]),
                     "--run", "conn", "--wait", "20")  # fmt: skip
        assert ours.returncode == 0, ours.stdout + ours.stderr  # the control: it can connect
        refused = {
            "no certificate": ("--zenoh-config", str(no_cert)),
            "no TLS configuration": (),
            "another CA": ("--zenoh-config", str(configs["other CA"])),
        }
        for what, extra in refused.items():
            result = probe("connect", "--connect", endpoint, *extra, "--run", "conn")
            assert result.returncode == 1, (what, result.stdout, result.stderr)
            assert "cannot open" in result.stdout, (what, result.stdout)
        plain = probe("connect", "--connect", f"tcp/127.0.0.1:{port}", "--run", "conn")
        assert plain.returncode == 1, plain.stdout
    finally:
        world.terminate()
        world.wait(10)


def summary_of(logs: Path) -> dict:
    for line in map(parse_line, (logs / "world.log").read_text().splitlines()):
        if line.kind is LineKind.SUMMARY:
            return line.summary
    raise AssertionError(f"no summary line in {logs / 'world.log'}")


def launch(out: Path, *extra: str) -> subprocess.Popen:
    argv = [sys.executable, LAUNCHER, "--agents", "3", "--alpha", "0.1", "--steps", "1000",
            "--seed", "4", "--run-id", "same", "--out", str(out), "--no-progress",
            "--no-eval", *extra]  # fmt: skip
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip


def attacked_run(
    tmp_path: Path, name: str, probe_config: str | None, *profile: str, proto: str = ""
):
    """A run with an attacker holding agent 1's credentials (or none) that answers agent
    1's readings with commands for agents 0 and 2 and forges a run-end at step 300."""
    port = free_tcp_port()
    proto = proto or ("tls" if profile else "tcp")
    out = tmp_path / f"{name}.mcap"
    attacker = subprocess.Popen(
        [sys.executable, PROBE, "attack", "--connect", f"{proto}/127.0.0.1:{port}",
         *(("--zenoh-config", probe_config) if probe_config else ()), "--run", "same",
         "--wait", "60", "--as-agent", "1", "--victims", "0,2", "--forge-at", "300"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    launcher = launch(out, "--endpoint", f"tcp/127.0.0.1:{port}", *profile)
    try:
        output, _ = launcher.communicate(timeout=120)
        counts, err = attacker.communicate(timeout=30)
    finally:
        for process in (launcher, attacker):
            if process.poll() is None:
                process.kill()
                process.wait()
    assert attacker.returncode == 0, err[-2000:]
    return launcher.returncode, output, json.loads(counts.strip().splitlines()[-1]), out


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The plain run the secure runs must equal."""
    out = tmp_path_factory.mktemp("plain") / "plain.mcap"
    launcher = launch(out)
    output, _ = launcher.communicate(timeout=120)
    assert launcher.returncode == 0, output
    return out


def test_a_secure_run_refuses_forgeries_and_equals_the_plain_run(tmp_path, keys_dir, reference):

    config = RunConfig(run_id="same", n_agents=3)
    agent1 = write_config(keys_dir, "agent-1", config, tmp_path / "attacker.json5")
    code, output, counts, out = attacked_run(
        tmp_path, "secure", str(agent1), "--profile", "secure", "--secure-dir", str(keys_dir)
    )
    assert code == 0, output
    assert counts["readings"] >= 500 and counts["forged_cmds"] >= 1000, counts
    assert counts["forged_events"] == 1, counts
    summary = summary_of(Path(str(out.with_suffix("")) + ".logs"))
    assert "cmd" not in summary["rejected"], summary["rejected"]  # the world never saw one

    plain, secure = read_log(reference), read_log(out)
    ks, p_pos = plain.positions()
    assert p_pos.shape == (1001, 3, 2) and np.array_equal(ks, secure.positions()[0])
    assert np.array_equal(p_pos, secure.positions()[1])
    # every state bit for bit: positions, headings, liveness, which command moved each rover
    state = keys.world_state("same")
    assert [m.data for m in plain.on(state)] == [m.data for m in secure.on(state)]
    ends = [e for e in secure.events() if e.kind == "run-end"]
    assert len(ends) == 1 and ends[0].k == 1000 and ends[0].detail != "forged", ends
    drops = [json.loads(e.detail) for e in secure.events() if e.kind == "recorder-drops"]
    assert drops and drops[0]["event"]["unsigned"] >= 1, drops
    d_plain = [p.d for p in evaluate_log(plain, effort=0.2).scores]
    d_secure = [p.d for p in evaluate_log(secure, effort=0.2).scores]
    assert len(d_secure) >= 10 and d_secure[9] == d_plain[9]
    assert d_secure[9] < 0.3 * d_secure[0]  # it forms


def test_without_the_profile_the_same_attack_is_kept_out_by_the_guard(tmp_path):
    """The control of the test above: on the plain profile a client without a node's id
    may not put on the run's keys (the hub's Guard, docs/architecture.md): its commands
    for agent 0 never reach the world (before the Guard they were applied when first,
    else counted as duplicates)."""
    code, output, counts, out = attacked_run(tmp_path, "open", None)
    assert counts["forged_cmds"] >= 100, counts
    summary = summary_of(Path(str(out.with_suffix("")) + ".logs"))
    assert summary["rejected"].get("cmd", {}).get("duplicate", 0) == 0, summary
    assert code == 0 and summary["lost"] == [], (code, output)


def test_usrpwd_needs_the_right_password(tmp_path, keys_dir):
    config = RunConfig(run_id="pwd", n_agents=3)
    config.to_file(tmp_path / "run.json")
    world_cfg = write_config(keys_dir, "world", config, tmp_path / "world.json5", "usrpwd")
    ours = write_config(keys_dir, "agent-0", config, tmp_path / "agent-0.json5", "usrpwd")
    wrong = json.loads(ours.read_text())
    wrong["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    (tmp_path / "wrong.json5").write_text(encode(wrong))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    world = subprocess.Popen(
        [sys.executable, "-m", "world", "--config", str(tmp_path / "run.json"), "--listen",
         endpoint, "--zenoh-config", str(world_cfg), "--ready-timeout", "60"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        result = probe("connect", "--connect", endpoint, "--zenoh-config", str(ours),
                       "--run", "pwd", "--wait", "20")  # fmt: skip
        assert result.returncode == 0, result.stdout + result.stderr
        for what, extra in {"wrong password": ("--zenoh-config", str(tmp_path / "wrong.json5")),
                            "no user": ()}.items():  # fmt: skip
            result = probe("connect", "--connect", endpoint, *extra, "--run", "pwd")
            assert result.returncode == 1 and "cannot open" in result.stdout, (what, result.stdout)
    finally:
        world.terminate()
        world.wait(10)


def test_usrpwd_access_control_refuses_another_agents_command(tmp_path, keys_dir, reference):
    """The same forgeries under --auth usrpwd (access control by user name)."""
    config = RunConfig(run_id="same", n_agents=3)
    agent1 = write_config(keys_dir, "agent-1", config, tmp_path / "attacker.json5", "usrpwd")
    code, output, counts, out = attacked_run(
        tmp_path, "usrpwd", str(agent1), "--profile", "secure", "--auth", "usrpwd",
        "--secure-dir", str(keys_dir), proto="tcp",
    )  # fmt: skip
    assert code == 0, output
    assert counts["forged_cmds"] >= 1000, counts
    summary = summary_of(Path(str(out.with_suffix("")) + ".logs"))
    assert "cmd" not in summary["rejected"], summary["rejected"]
    state = keys.world_state("same")
    plain, secured = read_log(reference), read_log(out)
    assert [m.data for m in plain.on(state)] == [m.data for m in secured.on(state)]


def test_an_agent_without_config_asks_the_world_through_the_access_control(tmp_path, keys_dir):
    """The world's world/run queryable answers the agents' queries under the profile; the
    run (no recorder) completes: readings, commands and tokens all pass the rules."""
    config = RunConfig(run_id="ask", n_agents=2, steps=50)
    config.to_file(tmp_path / "run.json")
    world_cfg = write_config(keys_dir, "world", config, tmp_path / "world.json5")
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    world = subprocess.Popen(
        [sys.executable, "-m", "world", "--config", str(tmp_path / "run.json"), "--listen",
         endpoint, "--zenoh-config", str(world_cfg), "--no-recorder", "--ready-timeout", "60"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    agents = [
        subprocess.Popen(
            agent_command(
                i,
                "ask",
                endpoint,
                "--zenoh-config",
                str(write_config(keys_dir, f"agent-{i}", config, tmp_path / f"agent-{i}.json5")),
            ),
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for i in range(2)
    ]
    try:
        out, err = world.communicate(timeout=90)
        for agent in agents:
            agent.communicate(timeout=30)
    finally:
        for process in (world, *agents):
            if process.poll() is None:
                process.kill()
                process.wait()
    assert world.returncode == 0, err[-2000:]
    summary = parse_line(out.splitlines()[-1]).summary
    assert summary["outcome"] == "complete" and summary["steps"] == 50 and summary["moved"]
    assert [agent.returncode for agent in agents] == [0, 0]
