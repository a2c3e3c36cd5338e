"""One 5-agent lockstep swarm beside an outside client (tests/deploy/intruder.py):
wall time, slowest step, exit status, and whether the states equal the in-process run.

    python benchmarks/intruder_run.py MODE [--steps 3000] [--seconds 12] [--rate 100000]

MODE is one of intruder.py's modes, or ``none`` for the run alone.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agents.runconfig import RunConfig
from bus.session import free_tcp_port
from deploy.inproc import run_inproc
from deploy.summary import RunReport, outcome
from deploy.swarm import SwarmOptions, run_swarm
from recorder.logfile.log import read_log

INTRUDER = Path(__file__).resolve().parents[1] / "tests" / "deploy" / "intruder.py"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("mode")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seconds", type=float, default=12.0)
    parser.add_argument("--rate", type=float, default=100_000.0)
    parser.add_argument("--keep", type=Path, default=None, help="keep the run's files here")
    args = parser.parse_args()
    config = RunConfig(run_id="iso", n_agents=5, method=2, steps=args.steps, seed=3)
    port = free_tcp_port()
    with tempfile.TemporaryDirectory() as scratch:
        tmp = args.keep or scratch
        out = Path(tmp) / "run.mcap"
        intruder = None
        if args.mode != "none":
            intruder = subprocess.Popen(
                [sys.executable, str(INTRUDER), args.mode, str(port), "iso",
                 str(args.seconds), str(args.rate)],
                stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
        start = time.monotonic()
        result = run_swarm(
            config, out, SwarmOptions(endpoint=f"tcp/127.0.0.1:{port}", progress=False)
        )
        wall = time.monotonic() - start
        said = ""
        if intruder is not None:
            intruder.kill()
            said = " ".join(intruder.communicate()[0].split())
        run_inproc(config, Path(tmp) / "inproc.mcap")
        same = [s.encode() for s in read_log(out).states()] == [
            s.encode() for s in read_log(Path(tmp) / "inproc.mcap").states()
        ]
        summary = result.summary or {}
        report = RunReport(
            n_agents=5, planned=args.steps, log=str(out), world=summary,
            world_status=result.world_status, log_complete=result.log_complete,
        )  # fmt: skip
        print(
            f"{args.mode}: status {outcome(report).status} ({outcome(report).headline}), "
            f"wall {wall:.1f} s, run {summary.get('run_seconds', 0):.2f} s, "
            f"step max {summary.get('step_ms', {}).get('max')} ms, "
            f"p99 {summary.get('step_ms', {}).get('p99')} ms, states equal in-process: {same}, "
            f"lost {summary.get('lost')}, rejected {summary.get('rejected')}; intruder: {said}"
        )


if __name__ == "__main__":
    main()
