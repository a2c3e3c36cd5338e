"""Lockstep logs of a fixed set of in-process runs, byte for byte as the code made them
before controllers became plug-ins (the hashes were recorded then): Method 1 and Method 2
with link latency and dropout, unicycles, sensor noise, a beta strategy and the paper's
estimator. A change that moves a bit of any of them fails here."""

import hashlib

import pytest

from agents.runconfig import RunConfig
from bus.links import LinkTable
from deploy.inproc import run_inproc

LINKS = LinkTable.from_options(4, latency=(0.0, 0.1, 0.25, 0.05), dropout=(0.0, 0.2, 0.1, 0.3))

RUNS = {
    "method1-links": RunConfig(
        run_id="h1", n_agents=4, method=1, steps=120, seed=5, links=LINKS.to_wire()
    ),
    "method2-links": RunConfig(
        run_id="h2", n_agents=4, method=2, steps=120, seed=7, links=LINKS.to_wire()
    ),
    "method2-unicycle": RunConfig(
        run_id="h3",
        n_agents=3,
        method=2,
        steps=60,
        seed=11,
        kinematics="unicycle",
        beta="achievement-decrease",
        estimator="paper",
        bearing_noise=0.01,
        range_noise=0.02,
    ),
    "method1-unicycle": RunConfig(
        run_id="h4",
        n_agents=3,
        method=1,
        steps=60,
        seed=2,
        kinematics="unicycle",
        heading_noise=0.01,
    ),
}

# The two -links logs changed once, in /scene only (the fitted shape drawn there): the
# evaluator's Umeyama fit became CPU-independent (closed form, correctly rounded sums);
# every record channel stayed byte for byte what it was.
HASHES = {
    "method1-links": "6fa6177b664432ad59d958e15aca3e0aae409cb20138c3ca366de2d1750ce69f",
    "method1-unicycle": "645d77a0d266963c3ed428b28627149dc715ef6fe6501704b39249b3086e7acf",
    "method2-links": "a763b834218a1be6888de29b0f2593e9ff1a3925b5e4616cbb78e06d96dea448",
    "method2-unicycle": "5b5b65c9071698ed5d8596fba8c50132ee87699592431f7625300660cd295117",
}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_the_log_is_byte_identical_to_the_recorded_one(tmp_path, name):
    path = tmp_path / f"{name}.mcap"
    run_inproc(RUNS[name], path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == HASHES[name]
