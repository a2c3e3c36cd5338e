"""The speed cost of the secure profile: a lockstep swarm on plain TCP against the same
swarm on mutual TLS with the world's access control (and on usrpwd), in one run.

    python benchmarks/bench_tls.py [--agents 30] [--steps 1000] [--pairs 2] [--usrpwd]

The cases alternate (plain, mtls, [usrpwd], plain, mtls, ...) so that the machine's
drift (up to a factor of two within minutes here) falls on each alike; each line is one
swarm: steps per second (the world's run_seconds), ready seconds, and the world's step
time p50/p99. The last lines: the median steps/s of each case and mtls's share of plain.
Every run must complete with bit-identical states, which is checked too.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

from results import record

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import WorldState
from deploy.secure import init
from deploy.swarm import SwarmOptions, run_swarm
from recorder.logfile.log import read_log


def one(config: RunConfig, out: Path, profile: str, auth: str, keys_dir: Path) -> dict:
    options = SwarmOptions(
        progress=False,
        profile=profile,
        auth=auth,
        secure_dir=keys_dir if profile == "secure" else None,
        ready_timeout=60.0,
    )
    result = run_swarm(config, out, options)
    summary = result.summary or {}
    if summary.get("outcome") != "complete" or not result.log_complete:
        raise SystemExit(f"{profile}/{auth}: the run failed: {result.failure or summary}")
    steps_ms = summary.get("step_ms", {})
    state = keys.world_state(config.run_id)
    return {
        "rate": summary["steps"] / result.run_seconds,
        "ready": result.ready_seconds,
        "p50": steps_ms.get("p50"),
        "p99": steps_ms.get("p99"),
        "states": [m.data for m in read_log(out).on(state)],
    }


def differ(a: list[bytes], b: list[bytes]) -> str:
    """How two runs' state lists differ: counts, and the first differing step."""
    da = {WorldState.decode(x).k: x for x in a}
    db = {WorldState.decode(x).k: x for x in b}
    common = sorted(set(da) & set(db))
    unequal = [k for k in common if da[k] != db[k]]
    first = unequal[0] if unequal else None
    return (
        f"{len(a)} and {len(b)} states, {len(unequal)} of {len(common)} common ones "
        f"unequal (first k={first})"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=30)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--pairs", type=int, default=2)
    parser.add_argument("--usrpwd", action="store_true", help="a usrpwd case too")
    args = parser.parse_args()
    cases = [("plain", "mtls"), ("secure", "mtls")] + (
        [("secure", "usrpwd")] if args.usrpwd else []
    )
    rates: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        keys_dir = Path(tmp) / "keys"
        init(keys_dir, args.agents)
        reference = None
        for r in range(args.pairs):
            for profile, auth in cases:
                name = "plain" if profile == "plain" else auth
                config = RunConfig(
                    run_id="bench-tls", n_agents=args.agents, steps=args.steps, alpha=0.1, seed=1
                )
                got = one(config, Path(tmp) / f"{name}-{r}.mcap", profile, auth, keys_dir)
                if reference is None:
                    reference = got["states"]
                elif got["states"] != reference:
                    how = differ(reference, got["states"])
                    print(f"{name}: states differ from the first run's: {how}")
                rates.setdefault(name, []).append(got["rate"])
                print(
                    f"{name:7s} N={args.agents} {got['rate']:7.1f} steps/s  ready "
                    f"{got['ready']:.2f} s  step p50 {got['p50']} ms p99 {got['p99']} ms",
                    flush=True,
                )
    medians = {name: statistics.median(v) for name, v in rates.items()}
    for name, value in medians.items():
        share = value / medians["plain"]
        print(f"median {name:7s} {value:7.1f} steps/s  ({share:.0%} of plain TCP)")
    record(
        f"swarm N = {args.agents}, mutual TLS + access control",
        medians["mtls"],
        "steps/s",
        baseline="plain TCP",
        baseline_value=medians["plain"],
        lower_is_better=False,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
