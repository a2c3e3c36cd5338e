"""Speed of the multi-process swarm, lockstep, recorder on, beside the in-process runner.

    python benchmarks/bench_swarm.py [--steps 1000] [--agents 3,10,30,60]
        [--cases lockstep,realtime,ctrl-c,callbacks]

For each N: steps per second end to end (world, recorder and N agent
processes), the start-up time until step 0, the per-step latency p50 and p99
(as the world measured them), the maximum
RSS of one agent process, and the in-process runner's steps per second on the
same configuration, and the transport floor (``zenoh_floor.py``: the same star and
message sizes with echo agents), run right after, with the swarm's share of it.
The machine's speed drifts by up to a factor of two within minutes here; the share drifts less.
The project's speed bars: at N = 30, at least 200 steps/s and ready in under 3 s.

``realtime``: a swarm of N = 30 at 20 Hz for ``--realtime-seconds``: the world's tick
intervals (p50, p99, max), its overruns (ticks that started more than a period late) and
the jitter, p99 interval - 50 ms, against the bar of 2 ms (on a fixed schedule a late
tick is followed by an early one, so the early side mirrors it).
``ctrl-c``: the launcher (deploy/run_swarm.py) of a running N = 3 swarm, SIGINT: the
seconds until it has exited, every process stopped and the log finished.
``callbacks`` (not run by default: it takes a few minutes): N = 30 lockstep in
back-to-back pairs, the agents' sensor and the world's command callbacks run on the Zenoh
thread that received the sample (``bus.callbacks.direct``, the default) against the
same swarm with ``SWARM_DIRECT_CALLBACKS=0`` (Zenoh's own handler hand-over): the
median steps/s of each and their ratio.
A missed bar is reported as a figure (a loaded machine misses it now and then); the
exit status is 1 only if a swarm fails, or with --strict for a missed bar.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import record
from zenoh_floor import floor_steps_per_second

from agents.runconfig import RunConfig
from bus.callbacks import ENV_SWITCH
from deploy.inproc import run_inproc
from deploy.swarm import SwarmOptions, run_swarm

BAR_STEPS_PER_SECOND = 200
BAR_READY_SECONDS = 3.0
BAR_JITTER_MS = 2.0  # realtime, N = 30, 20 Hz: p99 of |tick interval - 50 ms|
RUN_SWARM = Path(__file__).resolve().parents[1] / "deploy" / "run_swarm.py"


def agent_rss_mb(logs: Path) -> float:
    match = re.search(r"max rss ([0-9.]+) MB", (logs / "agent-0.log").read_text())
    return float(match.group(1)) if match else float("nan")


def step_times_ms(logs: Path) -> tuple[float, float]:
    """p50 and p99 of the step times the world measured (its log's last lines). The
    recorder's arrival times would not do: it stamps messages as it drains them, so a
    chunk it spends 50 ms compressing shows as one long step and many short ones."""
    match = re.search(
        r"step times: p50 ([0-9.]+) ms p99 ([0-9.]+) ms", (logs / "world.log").read_text()
    )
    return (float(match.group(1)), float(match.group(2))) if match else (math.nan, math.nan)


def realtime_case(tmp: Path, n: int, rate: float, seconds: float) -> bool:
    """A realtime swarm's tick figures; False if it failed."""
    steps = max(2, round(seconds * rate))
    config = RunConfig(
        run_id=f"rt{n}", n_agents=n, steps=steps, clock="realtime", rate=rate, dt=1.0 / rate
    )
    result = run_swarm(config, tmp / f"rt{n}.mcap", SwarmOptions(progress=False))
    ticks = (result.summary or {}).get("ticks")
    if result.world_status != 0 or not ticks:
        print(f"realtime N = {n}: failed: see {result.logs}")
        return False
    period_ms = 1e3 / rate
    jitter = ticks["p99_ms"] - period_ms
    print(
        f"realtime N = {n}, {rate:g} Hz, {steps} ticks: {ticks['rate_hz']:.2f} Hz achieved; "
        f"interval p50 {ticks['p50_ms']:.2f} ms, p99 {ticks['p99_ms']:.2f} ms, "
        f"max {ticks['max_ms']:.2f} ms; overruns {ticks['overruns']}"
    )
    verdict = "within" if jitter < BAR_JITTER_MS else "OVER"
    print(f"     jitter (p99 interval - {period_ms:g} ms): {jitter:.2f} ms, {verdict} "
          f"the bar of {BAR_JITTER_MS:g} ms")  # fmt: skip
    return True


def ctrl_c_case(tmp: Path, n: int = 3) -> bool:
    """Seconds from SIGINT to the launcher's exit, mid-run; False if it failed."""
    out = tmp / "ctrlc.mcap"
    logs = tmp / "ctrlc.logs"
    launcher = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--agents", str(n), "--steps", "100000000",
         "--no-progress", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and launcher.poll() is None:
        try:  # every process up and a flushed chunk of states in the log
            up = len(json.loads((logs / "pids.json").read_text())) >= n + 2  # + agents-parent
        except (OSError, ValueError):
            up = False
        if up and out.exists() and out.stat().st_size > 64_000:
            break
        time.sleep(0.05)
    else:
        launcher.kill()
        launcher.communicate()
        print(f"ctrl-c: the swarm never ran (see {logs})")
        return False
    launcher.send_signal(signal.SIGINT)
    sent = time.monotonic()
    try:
        stdout, _ = launcher.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        launcher.kill()
        launcher.communicate()
        print("ctrl-c: the launcher had not exited 60 s after SIGINT")
        return False
    took = time.monotonic() - sent
    complete = "log (complete)" in stdout
    state = "complete" if complete else "NOT complete"
    print(f"ctrl-c: N = {n}, the launcher exited {took:.2f} s after SIGINT "
          f"(status {launcher.returncode}, log {state})")  # fmt: skip
    return launcher.returncode == 130 and complete


def callbacks_case(tmp: Path, n: int, steps: int, pairs: int = 3) -> bool:
    """steps/s with direct callbacks against SWARM_DIRECT_CALLBACKS=0, in pairs."""
    rates: dict[str, list[float]] = {"1": [], "0": []}
    before = os.environ.get(ENV_SWITCH)
    try:
        for pair in range(pairs):
            for switch, got in rates.items():
                os.environ[ENV_SWITCH] = switch
                config = RunConfig(run_id=f"cb{switch}-{pair}", n_agents=n, steps=steps)
                result = run_swarm(config, tmp / f"{config.run_id}.mcap",
                                   SwarmOptions(progress=False))  # fmt: skip
                if result.world_status != 0 or not result.run_seconds:
                    print(f"callbacks: {ENV_SWITCH}={switch}: failed: see {result.logs}")
                    return False
                got.append(steps / result.run_seconds)
    finally:
        if before is None:
            os.environ.pop(ENV_SWITCH, None)
        else:
            os.environ[ENV_SWITCH] = before
    direct, handed = (statistics.median(rates[s]) for s in ("1", "0"))
    record(f"swarm N = {n}, direct callbacks", direct, "steps/s",
           baseline=f"{ENV_SWITCH}=0", baseline_value=handed, lower_is_better=False)  # fmt: skip
    print(f"callbacks, N = {n}, {steps} steps, {pairs} pairs: direct "
          f"{', '.join(f'{r:.0f}' for r in rates['1'])} steps/s; {ENV_SWITCH}=0 "
          f"{', '.join(f'{r:.0f}' for r in rates['0'])}; medians {direct:.0f} against "
          f"{handed:.0f} ({direct / handed:.2f}x)")  # fmt: skip
    return True


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", type=int, default=1000, help="lockstep steps of each run (default 1000)"
    )
    parser.add_argument(
        "--agents", default="3,10,30,60", help="swarm sizes N, comma-separated (default 3,10,30,60)"
    )
    parser.add_argument("--strict", action="store_true", help="exit 1 when a bar is missed")
    parser.add_argument(
        "--cases",
        default="lockstep,realtime,ctrl-c",
        help="which to run, comma-separated, of lockstep, realtime, ctrl-c and callbacks "
        "(default lockstep,realtime,ctrl-c)",
    )
    parser.add_argument(
        "--realtime-seconds", type=float, default=15.0, help="realtime run length (default 15)"
    )
    args = parser.parse_args()
    cases = {c.strip() for c in args.cases.split(",") if c.strip()}
    unknown = cases - {"lockstep", "realtime", "ctrl-c", "callbacks"}
    if unknown:
        parser.error(f"--cases: unknown {', '.join(sorted(unknown))}")
    sizes = [int(n) for n in args.agents.split(",")] if "lockstep" in cases else []
    ok = True  # every swarm ran
    met = True  # and met the bars
    if sizes:
        print(f"lockstep, recorder on, {args.steps} steps, Method 1, fourier1")
        print(
            f"{'N':>4} {'steps/s':>8} {'ready s':>8} {'p50 ms':>7} {'p99 ms':>7} "
            f"{'agent RSS MB':>13} {'inproc steps/s':>15} {'ratio':>6} {'floor':>6} {'share':>6}"
        )
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            config = RunConfig(run_id=f"bench{n}", n_agents=n, steps=args.steps)
            out = Path(tmp) / f"swarm{n}.mcap"
            result = run_swarm(config, out, SwarmOptions(progress=False))
            if result.world_status != 0 or not result.run_seconds:
                print(f"{n:>4} failed: see {result.logs}")
                ok = False
                continue
            rate = args.steps / result.run_seconds
            p50, p99 = step_times_ms(result.logs)
            inproc = run_inproc(config, Path(tmp) / f"inproc{n}.mcap")
            inproc_rate = args.steps / inproc.times.total
            floor = floor_steps_per_second(n, args.steps)
            record(f"swarm N = {n}", rate, "steps/s", baseline="transport floor",
                   baseline_value=floor, lower_is_better=False)  # fmt: skip
            print(
                f"{n:>4} {rate:>8.0f} {result.ready_seconds:>8.2f} "
                f"{p50:>7.2f} {p99:>7.2f} "
                f"{agent_rss_mb(result.logs):>13.1f} {inproc_rate:>15.0f} "
                f"{inproc_rate / rate:>5.1f}x {floor:>6.0f} {rate / floor:>5.0%}"
            )
            if n == 30:
                if rate < BAR_STEPS_PER_SECOND:
                    print(
                        f"     SLOW  N = 30: {rate:.0f} steps/s, under the bar of "
                        f"{BAR_STEPS_PER_SECOND}"
                    )
                    met = False
                if result.ready_seconds > BAR_READY_SECONDS:
                    print(
                        f"     SLOW  N = 30: ready in {result.ready_seconds:.2f} s, beyond "
                        f"the bar of {BAR_READY_SECONDS:g} s"
                    )
                    met = False
        if "realtime" in cases:
            ok = realtime_case(Path(tmp), 30, 20.0, args.realtime_seconds) and ok
        if "ctrl-c" in cases:
            ok = ctrl_c_case(Path(tmp)) and ok
        if "callbacks" in cases:
            ok = callbacks_case(Path(tmp), 30, args.steps) and ok
    if not met and not args.strict:
        print("(a bar missed on a loaded machine is a figure: run again, or --strict)")
    return 0 if ok and (met or not args.strict) else 1


if __name__ == "__main__":
    sys.exit(main())
