"""How far one host goes: lockstep steps/s and start-up time at N = 30, 60, 100, 200.

    python benchmarks/bench_scale.py [--agents 30,60,100,200] [--steps 300] [--hosts 30]

For each N, one swarm of agent processes with the world and the recorder
(``deploy.swarm.run_swarm``, as ``deploy/run_swarm.py`` starts it): start-up (launch
until the world saw every process), steps/s over the run, the world's step p50/p99,
and the CPU seconds all the run's processes spent per agent-step while stepping
(sampled from /proc, start-up excluded), split into the world's, the
recorder's and the agents' shares. If that CPU figure stays flat as N grows
while steps/s falls as 1/N, the machine (its cores), not the design, sets the limit:
the world's work per step is O(N) and so is every agent's share, so k hosts of the
same kind carry about k times the agents at the same rate. The load average of the
machine (shared with other runs) is printed beside the figures.

``--hosts N``: then the same N-agent run spread over four network namespaces (world
and recorder, two agent hosts, a router: deploy/multihost/*.json5), by configuration
alone, with its speed and whether its world states equal the one-host run's bit for
bit. Needs root and ``ip``; skipped with the reason otherwise. One machine's cores
still carry every namespace, so this shows the mechanism, not a speed-up.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

from results import record

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.runconfig import RunConfig  # noqa: E402
from bus import keys  # noqa: E402
from deploy.multihost.lan import Lan, LanError, Placement, run_across, unavailable  # noqa: E402
from deploy.swarm import SwarmOptions, run_swarm  # noqa: E402
from recorder.logfile.log import read_log  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")
MULTIHOST = ROOT / "deploy" / "multihost"


class RunFailed(RuntimeError):
    """One measured run did not complete (its logs are kept and named)."""


def proc_cpu(pid: int) -> float | None:
    """utime + stime of ``pid`` in seconds, or None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


ROLES = ("world", "recorder", "agents")


def role_of(name: str) -> str:
    return "agents" if name.startswith(("agent-", "agents-parent")) else name


class CpuSampler:
    """The CPU seconds of the processes in ``pids.json``, summed per role (world, recorder,
    agents), every 0.1 s, in a thread. A process that exits keeps its last sample."""

    def __init__(self, pids_file: Path) -> None:
        self.pids_file = pids_file
        self.last: dict[int, tuple[str, float]] = {}
        self.series: list[tuple[float, dict[str, float]]] = []  # (monotonic, CPU per role)
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.done.wait(0.1):
            try:
                pids = json.loads(self.pids_file.read_text())
            except (OSError, ValueError):
                continue
            for name, pid in pids.items():
                cpu = proc_cpu(int(pid))
                if cpu is not None:
                    self.last[int(pid)] = (role_of(name), cpu)
            totals = dict.fromkeys(ROLES, 0.0)
            for role, cpu in self.last.values():
                totals[role] += cpu
            self.series.append((time.monotonic(), totals))

    def at(self, t: float, role: str) -> float:
        """CPU of ``role`` at time ``t``, linearly between the samples around it."""
        before = [(ts, c[role]) for ts, c in self.series if ts <= t]
        after = [(ts, c[role]) for ts, c in self.series if ts >= t]
        if not before or not after:
            return (before or after)[-1 if before else 0][1]
        (t0, c0), (t1, c1) = before[-1], after[0]
        return c0 if t1 == t0 else c0 + (c1 - c0) * (t - t0) / (t1 - t0)


def config(n: int, steps: int) -> RunConfig:
    return RunConfig(run_id="scale", n_agents=n, method=1, steps=steps, seed=1)


def one_host(n: int, steps: int, folder: Path) -> dict:
    """One N-agent lockstep swarm on this host, measured."""
    out = folder / f"n{n}.mcap"
    sampler = CpuSampler(folder / f"n{n}.logs" / "pids.json")
    sampler.thread.start()
    launched = time.monotonic()
    result = run_swarm(config(n, steps), out, SwarmOptions(progress=False, ready_timeout=300.0))
    sampler.done.set()
    sampler.thread.join()
    summary = result.summary or {}
    if result.world_status != 0 or summary.get("outcome") != "complete":
        kept = Path(tempfile.mkdtemp(prefix=f"bench_scale_failed_n{n}_"))
        shutil.copytree(result.logs, kept / result.logs.name)
        raise RunFailed(
            f"N = {n}: the run failed ({result.failure or summary.get('outcome')}); "
            f"its logs: {kept}"
        )
    ready = result.ready_seconds or float("nan")
    run_seconds = result.run_seconds or float("nan")
    start = launched + ready
    cpu = {r: sampler.at(start + run_seconds, r) - sampler.at(start, r) for r in ROLES}
    return {
        "n": n,
        "ready_s": ready,
        "steps_per_s": steps / run_seconds,
        "agent_steps_per_s": n * steps / run_seconds,
        "p50_ms": summary.get("step_ms", {}).get("p50"),
        "p99_ms": summary.get("step_ms", {}).get("p99"),
        "cpu_ms_per_agent_step": 1000.0 * sum(cpu.values()) / (n * steps),
        # the agents' own share, and the world's and the recorder's per agent-step
        "split_ms": {r: 1000.0 * cpu[r] / (n * steps) for r in ROLES},
        "states": [m.data for m in read_log(out).on(keys.world_state("scale"))],
    }


def over_hosts(n: int, steps: int, folder: Path) -> dict | str:
    """The same run over four namespaces through the router; a reason if it cannot run."""
    reason = unavailable()
    if reason is not None:
        return reason
    zc = "--zenoh-config"
    placement = Placement(
        world=("world", [zc, str(MULTIHOST / "world-host.json5")]),
        recorder=("world", [zc, str(MULTIHOST / "recorder.json5")]),
        agents={
            i: ("agents-a" if i < n // 2 else "agents-b", [zc, str(MULTIHOST / "agent-host.json5")])
            for i in range(n)
        },
        extra={
            "router": (
                "router",
                ["-m", "deploy.multihost.router", zc, str(MULTIHOST / "router.json5")],
            )
        },
    )
    hosts = {
        "world": "10.77.0.1",
        "agents-a": "10.77.0.2",
        "agents-b": "10.77.0.3",
        "router": "10.77.0.10",
    }
    out = folder / "hosts.mcap"
    try:
        with Lan(hosts) as lan:
            launched = time.monotonic()
            outcome = run_across(lan, config(n, steps), out, placement)
            wall = time.monotonic() - launched
    except LanError as exc:
        return f"network namespaces cannot be made here: {exc}"
    summary = outcome.summary or {}
    if outcome.world_status != 0 or summary.get("outcome") != "complete":
        kept = Path(tempfile.mkdtemp(prefix="bench_scale_failed_hosts_"))
        shutil.copytree(outcome.logs, kept / outcome.logs.name)
        raise RunFailed(f"the run over hosts failed: {summary.get('outcome')}; its logs: {kept}")
    run_seconds = summary["run_seconds"]
    return {
        "steps_per_s": steps / run_seconds,
        "ready_s": wall - run_seconds,  # launch to the end less the stepping: an upper bound
        "states": [m.data for m in read_log(out).on(keys.world_state("scale"))],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", default="30,60,100,200", help="comma list of N")
    parser.add_argument("--steps", type=int, default=300, help="lockstep steps per run")
    parser.add_argument("--hosts", type=int, default=30, help="N of the run over hosts (0: none)")
    parser.add_argument("--quick", action="store_true", help="N = 10, 30; 100 steps")
    args = parser.parse_args(argv)
    sizes = [10, 30] if args.quick else [int(x) for x in args.agents.split(",")]
    steps = 100 if args.quick else args.steps
    if steps < 10 or any(n < 2 for n in sizes):
        parser.error("--steps must be >= 10 and every N >= 2")
    print(
        f"load average before: {Path('/proc/loadavg').read_text().split()[:3]} "
        f"on {os.cpu_count()} CPUs",
        flush=True,
    )
    rows = {}
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        folder = Path(tmp)
        print(
            f"{'N':>5} {'ready s':>8} {'steps/s':>8} {'agent-steps/s':>14} "
            f"{'p50 ms':>7} {'p99 ms':>7} {'CPU ms/agent-step':>18} "
            f"{'(world':>7} {'rec.':>6} {'agents)':>7}  load",
            flush=True,
        )
        failed = []
        for n in sizes:
            try:
                row = one_host(n, steps, folder)
            except RunFailed as exc:
                print(exc, flush=True)
                failed.append(n)
                continue
            rows[n] = row
            load = Path("/proc/loadavg").read_text().split()[0]
            print(
                f"{n:>5} {row['ready_s']:>8.2f} {row['steps_per_s']:>8.1f} "
                f"{row['agent_steps_per_s']:>14.0f} {row['p50_ms'] or 0:>7.2f} "
                f"{row['p99_ms'] or 0:>7.2f} {row['cpu_ms_per_agent_step']:>18.3f} "
                f"{row['split_ms']['world']:>7.3f} {row['split_ms']['recorder']:>6.3f} "
                f"{row['split_ms']['agents']:>7.3f}  {load}",
                flush=True,
            )
            record(
                f"lockstep steps/s, N = {n}", row["steps_per_s"], "steps/s", lower_is_better=False
            )
            record(f"start-up, N = {n}", row["ready_s"], "s")
            record(f"CPU per agent-step, N = {n}", row["cpu_ms_per_agent_step"], "ms")
        if not rows:
            return 1
        sizes = [n for n in sizes if n in rows]
        cpu = [rows[n]["cpu_ms_per_agent_step"] for n in sizes]
        print(
            f"CPU per agent-step from N = {sizes[0]} to {sizes[-1]}: "
            f"{min(cpu):.3f}..{max(cpu):.3f} ms (max/min {max(cpu) / min(cpu):.2f}); "
            f"agent-steps/s: {min(r['agent_steps_per_s'] for r in rows.values()):.0f}.."
            f"{max(r['agent_steps_per_s'] for r in rows.values()):.0f}"
        )
        if args.hosts:
            n = args.hosts
            try:
                reference = rows[n] if n in rows else one_host(n, steps, folder)
                spread = over_hosts(n, steps, folder)
            except RunFailed as exc:
                print(exc, flush=True)
                return 1
            if isinstance(spread, str):
                print(f"over hosts: skipped: {spread}")
            else:
                same = spread["states"] == reference["states"]
                print(
                    f"over hosts (4 namespaces, router), N = {n}: "
                    f"{spread['steps_per_s']:.1f} steps/s vs {reference['steps_per_s']:.1f} "
                    f"on one host; start-up at most {spread['ready_s']:.1f} s; world states "
                    f"{'bit-identical to' if same else 'DIFFER from'} the one-host run"
                )
                if not same:
                    return 1
    print(f"load average after: {Path('/proc/loadavg').read_text().split()[:3]}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
