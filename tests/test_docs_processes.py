"""What docs/ shows running real processes: the rover-driver sketch of protocol.md drives
a real agent over Zenoh, and configuration.md's run.json is what --write-config writes."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from agents.runconfig import RunConfig
from bus.session import free_tcp_port

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT = 60.0


def driver_sketch() -> str:
    text = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
    rest = text[text.index("## Writing a rover driver") :]
    return re.search(r"```python\n(.*?)```", rest, re.S).group(1)


def test_the_driver_sketch_moves_its_rover_by_the_agents_commands(tmp_path):
    port = free_tcp_port()
    code = driver_sketch()
    assert "tcp/127.0.0.1:7447" in code
    driver_file = tmp_path / "driver.py"
    driver_file.write_text(code.replace("7447", str(port)), encoding="utf-8")
    config = tmp_path / "run.json"
    RunConfig(run_id="demo", method=1, n_agents=3).to_file(config)
    agent_cmd = [
        sys.executable, "-m", "agents", "--id", "0", "--run", "demo",
        "--config", str(config), "--connect", f"tcp/127.0.0.1:{port}",
    ]  # fmt: skip
    driver = subprocess.Popen(
        [sys.executable, str(driver_file)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    agent = subprocess.Popen(agent_cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        out, _ = driver.communicate(timeout=TIMEOUT)
        _, agent_log = agent.communicate(timeout=TIMEOUT)
    finally:
        for process in (driver, agent):
            if process.poll() is None:
                process.kill()
                process.wait()
    assert driver.returncode == 0
    x, y = ast.literal_eval(out.strip().splitlines()[-1])
    assert abs(x) + abs(y) > 1.0  # it moved: the commands came and were applied
    assert agent.returncode == 0, agent_log
    assert "answered 100 readings" in agent_log


def test_write_config_writes_the_documented_run_json(tmp_path):
    text = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    command = re.search(r"python deploy/run_swarm.py --write-config run.json([^\n]*)", text)
    shown = re.search(r"<!-- config: run.json -->\n```json\n(.*?)```", text, re.S).group(1)
    out = tmp_path / "run.json"
    args = [sys.executable, "deploy/run_swarm.py", "--write-config", str(out)]
    done = subprocess.run(
        args + command.group(1).split(), cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(out.read_text(encoding="utf-8")) == json.loads(shown)
