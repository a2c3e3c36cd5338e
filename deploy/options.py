"""Command-line options of the launcher: parsed and checked before anything starts.

Every default comes from ``RunConfig()``; every help text gives the default and the unit
(the paper's units, steps, seconds). A bad value exits 2 with one line naming the option,
and nothing is written.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from agents.errors import AgentsError
from agents.plugin import (
    PluginError,
    builtin_ref,
    controller_spec,
    create_controller,
    load_plugin,
)
from agents.runconfig import (
    BETA_STRATEGIES,
    CLOCKS,
    ESTIMATORS,
    INITIAL_LAYOUTS,
    KINEMATICS,
    MAX_RATE,
    MAX_SECONDS,
    MAX_STEPS,
    MIN_ETA,
    WIRE_OPTIONAL,
    RunConfig,
    RunConfigError,
)
from agents.shapes import load_shape
from bus.jsonfile import JsonFileError, read_json
from bus.messages import MAX_AGENTS
from deploy.runid import MAX_RUN_ID, RunIdError, check_run_id, logs_dir
from recorder.record.checks import ALWAYS_RECORDED, RECORDABLE, VIEWING

RUNS_DIR = Path("runs")
MAX_SWARM_AGENTS = 200  # OS processes: about 30 MB and 0.1 ms of CPU a step each
MAX_INPROC_AGENTS = MAX_AGENTS  # what one message may carry (bus.messages.MAX_AGENTS)
MAX_ALPHA = 2.0  # v = alpha (x~ - x): at alpha >= 2 every step overshoots further
MIN_RATE = 0.01  # a tick every 100 s
READY_FLOOR = 30.0  # seconds: the default --ready-timeout
READY_PER_AGENT = 0.25  # seconds an agent, where that is more
RESTARTABLE = ("recorder", "agents")
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def _default(value: object, unit: str = "") -> str:
    return f"(default {value}{' ' + unit if unit else ''})"


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """The options that define a run (docs/shapes.md and docs/methods.md)."""
    d = RunConfig()
    run = parser.add_argument_group("run")
    run.add_argument(
        "--agents",
        type=int,
        default=d.n_agents,
        metavar="N",
        help=f"rovers, one agent process each; at most {MAX_SWARM_AGENTS} in a swarm, "
        f"{MAX_INPROC_AGENTS:,} with --inproc {_default(d.n_agents)}",
    )
    shape = d.shape["name"]
    run.add_argument(
        "--shape",
        default=shape,
        help="a built-in shape (fourier1..fourier5, square, star, heart, circle) or a "
        f".csv/.json file, in the paper's units {_default(shape)}",
    )
    run.add_argument(
        "--method",
        type=int,
        choices=(1, 2),
        default=d.method,
        help="1: each agent knows its heading (a shared frame); 2: no shared frame, each "
        f"agent estimates its predecessor's frame and adopts it at random {_default(d.method)}",
    )
    run.add_argument(
        "--beta",
        choices=BETA_STRATEGIES,
        default=d.beta,
        help=f"Method 2's rotation probability strategy {_default(d.beta)}",
    )
    run.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        metavar="NAME",
        default=d.estimator,
        help="Method 2: its reading of the paper's frame estimate (Fujioka et al., Section "
        "3.2; docs/methods.md, 'Readings of the paper's estimate'): matched (the phase "
        "that made the last move), paper (the phase as printed), or a study reading "
        "named phase[-displacement-achievement][-body], one of "
        f"{', '.join(ESTIMATORS[2:])}; matched-body with --frame-spread 0 comes nearest "
        "the paper's Section 4.2 (report/estimators) "
        f"{_default(d.estimator)}",
    )
    run.add_argument(
        "--controller",
        default=None,
        metavar="PATH.py|module[:NAME]",
        help="the agents' control law: a plug-in file or module and its factory (default "
        "make_controller); default: the paper's --method (docs/controllers.md)",
    )
    run.add_argument(
        "--controller-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a parameter of the plug-in (repeatable; numbers become floats, the rest stays text)",
    )
    run.add_argument(
        "--max-step",
        type=float,
        default=None,
        metavar="X",
        help="the longest displacement of one step the world takes, in the shape's units; "
        "a longer command is rejected (default: no bound but the message format's)",
    )
    run.add_argument(
        "--initial",
        default="circle",
        metavar="circle|random|FILE",
        help="where the rovers start: circle (the paper's, of --radius), random (uniform in "
        "the disc of --radius, from --seed), or a .json list / .csv rows of x,y[,heading] "
        "per agent (default circle)",
    )
    run.add_argument(
        "--steps",
        type=int,
        default=d.steps,
        metavar="K",
        help=f"steps to run, at most {MAX_STEPS:,} {_default(d.steps, 'steps')}",
    )
    run.add_argument(
        "--eta",
        type=float,
        default=d.eta,
        help=f"phase advance per step, in laps; a period is 1/eta steps, at least {MIN_ETA:g} "
        f"{_default(d.eta, 'laps per step')}",
    )
    run.add_argument(
        "--alpha",
        type=float,
        default=d.alpha,
        help="gain towards the ideal position behind the predecessor, per step, below "
        f"{MAX_ALPHA:g}; "
        f"0.1 forms N = 30 much faster than the paper's 0.01 {_default(d.alpha, 'per step')}",
    )
    run.add_argument(
        "--seed",
        type=int,
        default=d.seed,
        help=f"seeds body frames, Method 2's draws and the links {_default(d.seed)}",
    )
    run.add_argument(
        "--frame-spread",
        type=float,
        default=d.frame_spread,
        metavar="RAD",
        help="body frames psi_i are drawn in [-spread, spread), at most pi "
        f"{_default('pi' if d.frame_spread == math.pi else d.frame_spread, 'rad')}",
    )
    run.add_argument(
        "--dt",
        type=float,
        default=None,
        metavar="S",
        help=f"emulated time per step; realtime: 1/--rate {_default(d.dt, 's')}; "
        f"{RunConfig(kinematics='unicycle').dt:g} s with --kinematics unicycle",
    )
    run.add_argument(
        "--cmd-timeout",
        type=float,
        default=d.cmd_timeout,
        metavar="S",
        help="a rover stops after this long without a command, in emulated time "
        f"{_default(d.cmd_timeout, 's')}",
    )
    run.add_argument(
        "--run-id",
        default=None,
        help=f"the run's id in every key and file name, at most {MAX_RUN_ID} of "
        "[A-Za-z0-9_.-] (default: time to the ms, method, N, shape, seed, random suffix)",
    )
    run.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the log file; must not exist (default runs/<run-id>.mcap)",
    )
    run.add_argument(
        "--force",
        action="store_true",
        help="write over an existing --out log, its <out>.logs/ folder and --write-config",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_rover_options(parser)


def add_rover_options(parser: argparse.ArgumentParser) -> None:
    """The emulated rovers' kinematics and sensors (docs/kinematics.md)."""
    d = RunConfig()
    rover = parser.add_argument_group("rovers (docs/kinematics.md)")
    rover.add_argument(
        "--kinematics",
        choices=KINEMATICS,
        default=d.kinematics,
        help="single-integrator: a rover makes its command exactly (the paper's); unicycle: "
        f"a differential-drive rover within the limits below {_default(d.kinematics)}",
    )
    for name, unit, what in (
        ("scale", "m per unit", "metres per unit of the shape (fourier1's formation: 2 m)"),
        ("max_speed", "m/s", "unicycle: top forward speed (TurtleBot3 Burger)"),
        ("max_turn_rate", "rad/s", "unicycle: top turn rate"),
        ("max_accel", "m/s^2", "unicycle: linear acceleration limit"),
        ("max_turn_accel", "rad/s^2", "unicycle: angular acceleration limit"),
        ("range_noise", "units", "std. dev. of the sensor's range error (rel, rel_prev)"),
        ("bearing_noise", "rad", "std. dev. of the sensor's bearing error (rel, rel_prev)"),
        ("heading_noise", "rad", "std. dev. of the heading's error (Method 1)"),
    ):
        rover.add_argument(
            f"--{name.replace('_', '-')}",
            type=float,
            default=getattr(d, name),
            metavar="X",
            help=f"{what} {_default(getattr(d, name), unit)}",
        )
    rover.add_argument(
        "--max-range",
        type=float,
        default=None,
        metavar="UNITS",
        help="a predecessor farther than this is not seen: the reading is lost, in units of "
        "the shape (default: unlimited)",
    )
    rover.add_argument(
        "--robots",
        type=agent_list,
        default=(),
        metavar="I,J",
        help="real rovers: the world takes their poses from swarm/<run>/agent/<i>/pose and "
        "sends them cmd_vel (deploy/robot/README.md; default: none)",
    )
    rover.add_argument(
        "--pose-timeout",
        type=float,
        default=d.pose_timeout,
        metavar="SECONDS",
        help="a real rover without a new pose for this long is stopped and lost "
        f"{_default(d.pose_timeout, 's')}",
    )


def agent_list(text: str) -> tuple[int, ...]:
    """``0,3`` -> (0, 3): the --robots option's agent indices."""
    try:
        return tuple(int(part) for part in text.split(",")) if text.strip() else ()
    except ValueError:
        raise argparse.ArgumentTypeError(f"a comma list of agent indices, got {text!r}") from None


def add_swarm_options(parser: argparse.ArgumentParser) -> None:
    d = RunConfig()
    swarm = parser.add_argument_group("swarm")
    swarm.add_argument(
        "--clock",
        choices=CLOCKS,
        default=d.clock,
        help="lockstep: every step waits for every agent; realtime: ticks at --rate "
        f"{_default(d.clock)}",
    )
    swarm.add_argument(
        "--rate",
        type=float,
        default=d.rate,
        metavar="HZ",
        help=f"realtime ticks per second, in [{MIN_RATE:g}, {MAX_RATE:g}) {_default(d.rate, 'Hz')}",
    )
    for name, what in (
        ("latency", "link delay, in s"),
        ("jitter", "delay spread (latency +- jitter, uniform), in s"),
        ("dropout", "probability in [0, 1] that a message is lost"),
    ):
        swarm.add_argument(
            f"--{name}",
            default="0",
            metavar="X|X0,X1,...",
            help=f"{what}: one value for every agent's links or one per agent (default 0)",
        )
    swarm.add_argument(
        "--link-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="per-link latency/jitter/dropout (JSON); overrides the three above (default none)",
    )
    swarm.add_argument(
        "--step-timeout",
        type=float,
        default=d.step_timeout,
        metavar="S",
        help="lockstep: wall time to wait for an agent's command before it is lost "
        f"{_default(d.step_timeout, 's')}",
    )
    swarm.add_argument(
        "--pace",
        type=float,
        default=None,
        metavar="STEPS_PER_S",
        help="lockstep: at most this many steps a second, to watch a run as it goes (--view) "
        "or to keep it from taking every core; the states are the same (default: as fast as "
        "the agents answer)",
    )
    swarm.add_argument(
        "--endpoint",
        default=None,
        help="where the world listens (default tcp/127.0.0.1:<free port>)",
    )
    swarm.add_argument(
        "--recorder-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds the world waits for a lost recorder, or for one whose log stopped "
        "reaching the disk, before the run fails (default 10)",
    )
    swarm.add_argument(
        "--ready-timeout",
        type=float,
        default=None,
        metavar="S",
        help="wall time to wait for every process before step 0 (default 30 s, or "
        f"{READY_PER_AGENT:g} s an agent above {int(READY_FLOOR / READY_PER_AGENT)} agents: "
        "200 agents took 21 s to start on 2 cores)",
    )
    swarm.add_argument(
        "--restart",
        action="append",
        default=[],
        metavar="recorder|agents",
        help="restart a process of this kind that dies mid-run (comma list or repeated; "
        "default: none, a dead recorder fails the run)",
    )
    swarm.add_argument(
        "--record",
        default=None,
        metavar="KINDS",
        help=f"record only these key kinds, a comma list of {','.join(RECORDABLE)} "
        f"({VIEWING}: the Foxglove viewing channels); {', '.join(sorted(ALWAYS_RECORDED))} are "
        "always kept, d(s) needs telemetry too (default: everything)",
    )


def add_output_options(parser: argparse.ArgumentParser) -> None:
    out = parser.add_argument_group("output")
    out.add_argument(
        "--write-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the run configuration (the nodes' --config file) and exit",
    )
    out.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="FILE.png",
        help="write the d(s) figure of the run here, over an older one (every period is scored)",
    )
    out.add_argument(
        "--no-eval",
        action="store_true",
        help="no d(s) summary at the end (it reads the whole log)",
    )


def fail(parser: argparse.ArgumentParser, text: str) -> None:
    """Exit 2 with one line (argparse's usage line, then ``text``)."""
    parser.error(text)


def _check_number(parser, name: str, value: float, low: float, high: float, *, open_low=True):
    if not math.isfinite(value):
        fail(parser, f"--{name} must be finite, got {value}")
    if (value <= low if open_low else value < low) or value > high:
        bracket = "(" if open_low else "["
        fail(parser, f"--{name} must lie in {bracket}{low:g}, {high:g}], got {value:g}")


def _check_writable_file(parser, option: str, path: Path, *, force: bool, folder_made=True):
    """``path`` can be created as a file: not a folder, not existing (unless ``force``), in
    a folder where a file can be made (tried: root may write anywhere but on a read-only
    disk). ``folder_made``: a missing folder is created (else it must exist)."""
    if path.is_dir():
        fail(parser, f"{option} {path} is a folder, not a file")
    if path.exists() and not force:
        fail(parser, f"{option} {path} exists (--force writes over it)")
    parent = path.parent
    if not folder_made and not parent.is_dir():
        fail(parser, f"{option} {path}: no such folder {parent}")
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        fail(parser, f"{option} {path}: {parent} is not a writable folder")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        fail(parser, f"{option} {path}: cannot write in {parent} ({exc.strerror})")


def check_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Every check that needs no file written; exits 2 naming the option."""
    limit = MAX_INPROC_AGENTS if args.inproc else MAX_SWARM_AGENTS
    where = "with --inproc" if args.inproc else "in a swarm (processes)"
    if args.agents > limit:
        fail(parser, f"--agents {args.agents}: at most {limit:,} {where}")
    for name in ("eta", "alpha", "frame_spread", "dt", "cmd_timeout", "step_timeout"):
        if getattr(args, name) is not None and not math.isfinite(getattr(args, name)):
            fail(parser, f"--{name.replace('_', '-')} must be finite")
    if args.alpha >= MAX_ALPHA:
        fail(parser, f"--alpha {args.alpha:g}: must be below {MAX_ALPHA:g} (each step overshoots)")
    # the other bounds of the run's values are RunConfig's (run_config names the option)
    if args.ready_timeout is None:
        args.ready_timeout = max(READY_FLOOR, READY_PER_AGENT * args.agents)
    _check_number(parser, "ready-timeout", args.ready_timeout, 0.0, MAX_SECONDS)
    _check_number(parser, "recorder-timeout", args.recorder_timeout, 0.0, MAX_SECONDS)
    if not (MIN_RATE <= args.rate < MAX_RATE):
        fail(parser, f"--rate must lie in [{MIN_RATE:g}, {MAX_RATE:g}) Hz, got {args.rate}")
    if args.inproc:
        if args.clock == "realtime":
            fail(parser, "--inproc runs lockstep only; drop --clock realtime")
        for name in ("endpoint", "record"):
            if getattr(args, name) is not None:
                fail(parser, f"--{name} is for the swarm; --inproc has no bus and logs everything")
        if args.restart:
            fail(parser, "--restart is for the swarm; --inproc has no processes to restart")
        if args.pace is not None:
            fail(parser, "--pace is for the swarm; --inproc runs as fast as it can")
    if args.run_id is not None:
        try:
            check_run_id(args.run_id)
        except RunIdError as exc:
            fail(parser, str(exc))
    args.restart = restart_kinds(parser, args.restart)
    args.record = record_kinds(parser, args.record)
    if args.write_config is not None:
        _check_writable_file(parser, "--write-config", args.write_config, force=args.force)
        return
    if args.out is not None:
        if args.out.suffix == ".logs":
            fail(parser, f"--out {args.out}: a .logs name is the process-output folder's")
        _check_writable_file(parser, "--out", args.out, force=args.force)
        folder = logs_dir(args.out)
        if folder.exists() and not args.force:
            fail(
                parser, f"--out {args.out}: its log folder {folder} exists (--force writes over it)"
            )
    if args.plot is not None:
        if args.no_eval:
            fail(parser, "--plot needs the evaluation; drop --no-eval")
        if args.plot.suffix.lower() not in PLOT_SUFFIXES:
            fail(parser, f"--plot {args.plot}: use one of {', '.join(PLOT_SUFFIXES)}")
        _check_writable_file(parser, "--plot", args.plot, force=True, folder_made=False)
        if args.out is not None and args.plot.resolve() == args.out.resolve():
            fail(parser, "--plot and --out name the same file")


def restart_kinds(parser: argparse.ArgumentParser, values: list[str]) -> frozenset[str]:
    kinds = {v.strip() for value in values for v in value.split(",") if v.strip()}
    unknown = sorted(kinds - set(RESTARTABLE))
    if unknown:
        fail(parser, f"--restart {','.join(unknown)}: choose from {', '.join(RESTARTABLE)}")
    return frozenset(kinds)


def record_kinds(parser: argparse.ArgumentParser, text: str | None) -> tuple[str, ...] | None:
    """The recorder's --record kinds (recorder.record.checks.RECORDABLE), checked here so that a bad
    one stops the run before anything starts."""
    if text is None:
        return None
    kinds = tuple(dict.fromkeys(k.strip() for k in text.split(",") if k.strip()))
    unknown = [k for k in kinds if k not in RECORDABLE]
    if not kinds or unknown:
        fail(parser, f"--record {text!r}: a comma list of {', '.join(RECORDABLE)}")
    return kinds


def run_config(
    parser: argparse.ArgumentParser, args: argparse.Namespace, run_id: str, **extra
) -> RunConfig:
    """The validated RunConfig, or exit 2 with the problem named.

    ``extra`` sets further fields, or overrides those of the common options.
    """
    try:
        shape = load_shape(args.shape)  # RunConfig checks its scale, gamma / eta
        fields = {
            "run_id": run_id,
            "n_agents": args.agents,
            "shape": shape.spec(),
            "method": args.method,
            "beta": args.beta,
            "estimator": args.estimator,
            "eta": args.eta,
            "alpha": args.alpha,
            "steps": args.steps,
            "seed": args.seed,
            "frame_spread": args.frame_spread,
            "dt": args.dt,
            "cmd_timeout": args.cmd_timeout,
            **{name: getattr(args, name) for name in ROVER_FIELDS},
        }
    except AgentsError as exc:
        fail(parser, f"--shape {args.shape}: {exc}")
    plugin = None
    try:
        params = controller_params(args.controller_param)
        if args.controller is not None:
            plugin = load_plugin(args.controller)
            fields["controller"] = controller_spec(plugin, params)
        elif params:
            raise PluginError("--controller-param needs --controller")
    except PluginError as exc:
        text = str(exc)
        fail(parser, text if text.startswith("--") else f"--controller: {text}")
    fields["initial"] = initial_option(parser, args.initial)
    try:
        config = RunConfig(**{**fields, "max_step": args.max_step, **extra})
    except RunConfigError as exc:
        fail(parser, f"{_option_of(exc.field)}{exc}")
    try:  # its factory checks its parameters: a bad one stops the run before it starts
        create_controller(config, 0, plugin=plugin)
    except AgentsError as exc:
        ref = args.controller or builtin_ref(config.method, config.estimator)
        fail(parser, f"--controller {ref}: {exc}")
    return config


def initial_option(parser: argparse.ArgumentParser, text: str) -> str | list:
    """--initial: a layout's name, or the poses of a .json or .csv file (exit 2 naming a
    file that cannot be read; RunConfig checks the poses)."""
    if text in INITIAL_LAYOUTS:
        return text
    path = Path(text)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".csv"):
        layouts = " or ".join(INITIAL_LAYOUTS)
        fail(parser, f"--initial {text}: use {layouts}, or a .json or .csv file")
    if suffix == ".json":
        try:
            return read_json(path, "positions file")
        except JsonFileError as exc:
            fail(parser, f"--initial {text}: {exc}")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
        return [[float(v) for v in line.split(",")] for line in lines if line.strip()]
    except (OSError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
        fail(parser, f"--initial {text}: cannot read it: {exc}")


def controller_params(items: list[str]) -> dict[str, float | str]:
    """The --controller-param KEY=VALUE items as a map: finite numbers become floats,
    the rest stays text; PluginError naming a bad item."""
    params: dict[str, float | str] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise PluginError(f"--controller-param {item!r}: expected KEY=VALUE, KEY a name")
        try:
            value: float | str = float(text)
        except ValueError:
            value = text
        if isinstance(value, float) and not math.isfinite(value):
            raise PluginError(f"--controller-param {item!r}: not a finite number")
        params[key] = value
    return params


# the rovers' and sensors' options: the RunConfig fields added after the paper's settings
PLUGIN_FIELDS = ("controller", "max_step", "initial")  # --controller, --max-step, --initial
ROVER_FIELDS = tuple(name for name in WIRE_OPTIONAL if name not in PLUGIN_FIELDS)
OPTION_OF_FIELD = {"n_agents": "--agents", "run_id": "--run-id"}


def _option_of(field: str | None) -> str:
    """``--frame-spread: `` for the RunConfig field ``frame_spread``, ``""`` for None."""
    if field is None:
        return ""
    return f"{OPTION_OF_FIELD.get(field, '--' + field.replace('_', '-'))}: "
