"""The run logs that the readers of recorder/logfile are tested on, for test_mcap_reader.py,
test_indexed.py and test_follow.py."""

from __future__ import annotations

from pathlib import Path

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.logfile.log import LogWriter, read_log

NAMES = ("run", "chunked")


def write_run_logs(folder: Path, run_id: str) -> Path:
    """``folder`` holding ``run.mcap``, a 120-step run of 3 agents with its viewing
    channels, and ``chunked.mcap``, its messages again in a log flushed into many chunks."""
    run_inproc(RunConfig(run_id=run_id, n_agents=3, steps=120), folder / "run.mcap")
    log = read_log(folder / "run.mcap")
    with LogWriter(folder / "chunked.mcap", log.config) as writer:
        for i, m in enumerate(log.messages):
            writer.write(m.topic, m.log_time, m.data)
            if i % 150 == 149:
                writer.flush()
    return folder
