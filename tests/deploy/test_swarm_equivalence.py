"""What makes a lockstep swarm equal to the in-process runner, checked without processes.

A lockstep swarm runs the world's step engine and the controllers of the in-process
runner; what it adds is the wire: the run configuration reaches each agent as JSON,
each reading reaches its agent as bytes, each command reaches the world as bytes. So
for every configuration, an agent that replays the in-process log's readings, from the
bytes, with a controller built as an agent process builds it, must answer with the
log's commands and telemetry to the byte, and each command must decode to what the
engine applied. test_swarm.py checks the transport itself on two configurations.
"""

import numpy as np
import pytest

from agents.plugin import create_controller
from agents.runconfig import BETA_STRATEGIES, ESTIMATORS, RunConfig
from bus import keys
from bus.links import LinkTable
from bus.messages import Command, Sensor
from deploy.inproc import run_inproc
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log

CASES = [
    (3, 1, "constant", "matched"),
    (10, 1, "constant", "matched"),
    (10, 2, "achievement-decrease", "matched"),
    *((3, 2, beta, estimator) for beta in BETA_STRATEGIES for estimator in ESTIMATORS[:2]),
    # the estimator study's readings (agents/estimators_study.py): one strategy each
    *((3, 2, "achievement-decrease", estimator) for estimator in ESTIMATORS[2:]),
]


def replay_agent(log, i):
    """Agent i's answers to the log's readings, as an agent process computes them."""
    config = RunConfig.from_wire(log.config.to_wire())  # what world/run and run.json carry
    controller = create_controller(config, i)
    answers = []
    for m in log.on(keys.sensor(config.run_id, i)):
        cmd, telemetry = controller(Sensor.decode(m.data))
        answers.append((cmd.encode(), telemetry.encode()))
    return answers


@pytest.mark.parametrize(("n", "method", "beta", "estimator"), CASES)
def test_an_agent_fed_the_bytes_answers_as_in_process(tmp_path, n, method, beta, estimator):
    config = RunConfig(
        run_id="t", n_agents=n, method=method, beta=beta, estimator=estimator, steps=150, seed=5
    )
    run_inproc(config, tmp_path / "inproc.mcap", viewing=False)  # the run's own messages
    log = read_log(tmp_path / "inproc.mcap")
    for i in range(n):
        cmds = [m.data for m in log.on(keys.cmd("t", i))]
        telemetry = [m.data for m in log.on(keys.telemetry("t", i))]
        assert len(cmds) == config.steps
        assert replay_agent(log, i) == list(zip(cmds, telemetry)), i
        for data in cmds:  # the world decodes each command to the engine's value
            assert Command.decode(data).encode() == data


def test_seeded_dropout_repeats_and_spoils_the_formation(tmp_path):
    """The lossy run of test_swarm.py's dropout case (its first 600 steps), in-process: it
    repeats bit for bit and forms worse than the clean run."""
    lossy = LinkTable.from_options(3, dropout=0.3).to_wire()
    base = RunConfig(run_id="t", n_agents=3, method=1, steps=600, seed=2)
    for name, cfg in (("a", base.replace(links=lossy)), ("b", base.replace(links=lossy)),
                      ("c", base)):  # fmt: skip
        run_inproc(cfg, tmp_path / f"{name}.mcap", viewing=False)
    a, b = ((tmp_path / f"{name}.mcap").read_bytes() for name in "ab")
    assert a == b
    lossy_log, clean_log = (read_log(tmp_path / f"{name}.mcap") for name in "ac")
    assert sum(1 for _ in lossy_log.on(keys.sensor("t", 0))) < 0.8 * 600
    # a light search: the gap (periods 4 to 6: about 74 against 15) needs no fine minimum
    lossy_d = [p.d for p in evaluate_log(lossy_log, effort=0.2).scores]
    clean_d = [p.d for p in evaluate_log(clean_log, effort=0.2).scores]
    assert np.mean(lossy_d[-3:]) > 1.5 * np.mean(clean_d[-3:])
