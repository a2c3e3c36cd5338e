"""Controllers as plug-ins: how a controller is named, loaded, built and called.

A plug-in is a Python file or an importable module that defines a factory (by default
``make_controller``)::

    def make_controller(context):       # a Context: who this agent is, the run's constants
        def step(reading):              # a bus.messages.Sensor, once a step
            return (vx, vy), {"name": 1.0}   # the body-frame displacement [, telemetry]
        return step

The paper's Method 1 and Method 2 are plug-ins too (``agents.controllers:method1`` and
``:method2``): a run configuration without a ``controller`` runs the one its ``method``
names, through this same path. ``PluginController`` turns a step function into what
the agent node and the in-process runner call (a Sensor in, a Command and a Telemetry
out) and stands between them and the plug-in's faults: a step that raises, returns
something that is not a finite pair (or a bad telemetry map), or takes longer than the
step timeout stops the rover for the rest of the run, and ``failure`` says why in one
line. docs/controllers.md is the user's guide.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import math
import numbers
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from agents.context import Context
from agents.controllers import agent_rng
from agents.errors import AgentsError, ObservationError
from agents.estimators_study import STUDY_ESTIMATORS
from agents.phase import phase
from agents.runconfig import RunConfig
from agents.shapes import Shape, shape_from_spec
from bus.errors import MessageError
from bus.messages import (
    MAX_TELEMETRY_FIELDS,
    MAX_TELEMETRY_NAME,
    Command,
    Sensor,
    Telemetry,
    check_telemetry,
)

DEFAULT_FACTORY = "make_controller"
BUILTIN_MODULE = "agents.controllers"
MAX_SOURCE_BYTES = 1 << 20  # a plug-in's file (it goes into every log as an attachment)

Step = Callable[[Sensor], Any]


class PluginError(AgentsError, ValueError):
    """A plug-in that cannot be found, loaded or built, or does not match its record."""


@dataclass(frozen=True)
class Plugin:
    """A loaded plug-in: its factory and what identifies its code."""

    ref: str  # as given: PATH.py or package.module, with :NAME if not make_controller
    factory: Callable[[Context], Step]
    file_name: str  # the source file's name (``controllers.py`` for the built-ins)
    source: bytes  # the source file's bytes
    sha256: str  # of ``source``

    @property
    def name(self) -> str:
        """The name a log and a summary give it: the module, or the file's name, with
        :NAME when the factory is not make_controller."""
        target, factory = split_ref(self.ref)
        base = Path(target).name if target.endswith(".py") else target
        return base if factory == DEFAULT_FACTORY else f"{base}:{factory}"


def builtin_ref(method: int, estimator: str = "matched") -> str:
    """The plug-in of the paper's Method ``method``; a Method 2 whose ``estimator`` is one
    of the estimator study's readings runs that reading."""
    if method == 2 and estimator in STUDY_ESTIMATORS:
        return "agents.estimators_study:method2_reading"
    return f"{BUILTIN_MODULE}:method{method}"


def split_ref(ref: str) -> tuple[str, str]:
    """(PATH.py or module, factory name) of ``PATH.py[:NAME]`` or ``module[:NAME]``."""
    if not isinstance(ref, str) or not ref.strip():
        raise PluginError(f"controller: expected PATH.py or package.module[:NAME], got {ref!r}")
    target, _, name = ref.rpartition(":") if _has_factory_name(ref) else (ref, "", "")
    name = name or DEFAULT_FACTORY
    if not name.isidentifier():
        raise PluginError(f"controller {ref!r}: {name!r} is not a factory name")
    return target, name


def _has_factory_name(ref: str) -> bool:
    """Whether ``ref`` ends in :NAME (a Windows drive letter or a path alone does not)."""
    head, sep, tail = ref.rpartition(":")
    return bool(sep) and bool(head) and "/" not in tail and not tail.endswith(".py")


def load_plugin(ref: str) -> Plugin:
    """The plug-in ``ref`` names; PluginError saying what is wrong (no such file or module,
    an import that raised, no such factory)."""
    target, name = split_ref(ref)
    if target.endswith(".py"):
        file = Path(target)
        module, source = _load_file(file, ref)
    else:
        try:
            module = importlib.import_module(target)
        except ImportError as exc:
            raise PluginError(f"controller {ref!r}: cannot import {target}: {exc}") from None
        except Exception as exc:  # noqa: BLE001 (a plug-in's import may raise anything)
            raise PluginError(f"controller {ref!r}: importing it raised {one_line(exc)}") from None
        if getattr(module, "__file__", None) is None:
            raise PluginError(f"controller {ref!r}: {target} is not a module of one file")
        file = Path(module.__file__)
        source = _read_source(file, ref)
    factory = getattr(module, name, None)
    if not callable(factory):
        raise PluginError(f"controller {ref!r}: {file.name} defines no function {name}")
    return Plugin(ref, factory, file.name, source, hashlib.sha256(source).hexdigest())


def _read_source(path: Path, ref: str) -> bytes:
    try:
        source = path.read_bytes()
    except OSError as exc:
        raise PluginError(f"controller {ref!r}: cannot read {path}: {exc.strerror}") from None
    if len(source) > MAX_SOURCE_BYTES:
        raise PluginError(f"controller {ref!r}: {path} has more than {MAX_SOURCE_BYTES} bytes")
    return source


def _load_file(path: Path, ref: str) -> tuple[ModuleType, bytes]:
    """The module of a plug-in file and its source: the very bytes hashed are the code
    run. It is imported under a name of its own (its digest), so that two files of one
    name do not clash and a file loaded twice runs once."""
    source = _read_source(path, ref)
    name = f"_controller_{hashlib.sha256(source).hexdigest()[:16]}"
    loaded = sys.modules.get(name)
    if loaded is not None:
        return loaded, source
    module = ModuleType(name)
    module.__file__ = str(path)
    try:
        code = compile(source, str(path), "exec")
        sys.modules[name] = module  # as an import does: the module may look itself up
        exec(code, module.__dict__)  # noqa: S102 (running the plug-in is the point)
    except SyntaxError as exc:
        sys.modules.pop(name, None)
        raise PluginError(f"controller {ref!r}: {path}:{exc.lineno}: {exc.msg}") from None
    except Exception as exc:  # noqa: BLE001 (a plug-in's import may raise anything)
        sys.modules.pop(name, None)
        raise PluginError(f"controller {ref!r}: importing it raised {one_line(exc)}") from None
    return module, source


def plugin_of(config: RunConfig, local: str | None = None) -> Plugin:
    """The plug-in ``config`` runs: its ``controller``'s, or the paper's method it names.

    ``local`` is where this process finds a recorded plug-in (a robot's copy of the file);
    default: the recorded reference. A plug-in whose source is not the recorded one (its
    sha256) is refused: the run would not be the one configured.
    """
    spec = config.controller
    if spec is None:
        if local is not None:
            raise PluginError(
                f"controller {local!r}: the run has no plug-in, it runs Method {config.method}"
            )
        return load_plugin(builtin_ref(config.method, config.estimator))
    if local is not None and not _has_factory_name(local):
        factory = split_ref(spec["ref"])[1]  # the recorded factory, in the local copy
        local = local if factory == DEFAULT_FACTORY else f"{local}:{factory}"
    plugin = load_plugin(local or spec["ref"])
    if plugin.sha256 != spec["sha256"]:
        raise PluginError(
            f"controller {plugin.ref!r}: its source has sha256 {plugin.sha256[:12]}..., the "
            f"run's {spec['ref']!r} has {spec['sha256'][:12]}...: not the configured code"
        )
    return plugin


def recorded_source(config: RunConfig) -> bytes | None:
    """The source of ``config``'s plug-in, found from its ``ref`` without running it (a
    module is located, not imported); None for a run of the paper's methods. PluginError
    when it cannot be read or is not the recorded code (its sha256)."""
    spec = config.controller
    if spec is None:
        return None
    target, _ = split_ref(spec["ref"])
    if target.endswith(".py"):
        path = Path(target)
    else:
        try:
            found = importlib.util.find_spec(target)
        except (ImportError, ValueError) as exc:
            raise PluginError(f"controller {spec['ref']!r}: cannot find {target}: {exc}") from None
        if found is None or found.origin is None:
            raise PluginError(f"controller {spec['ref']!r}: no module {target}")
        path = Path(found.origin)
    source = _read_source(path, spec["ref"])
    if hashlib.sha256(source).hexdigest() != spec["sha256"]:
        raise PluginError(f"controller {spec['ref']!r}: {path} is not the recorded code")
    return source


def controller_spec(plugin: Plugin, params: Mapping[str, float | str]) -> dict[str, Any]:
    """The run configuration's ``controller`` field for ``plugin`` with ``params``."""
    return {
        "ref": plugin.ref,
        "file": plugin.file_name,
        "sha256": plugin.sha256,
        "params": dict(params),
    }


def context_of(config: RunConfig, index: int, shape: Shape | None = None) -> Context:
    """Agent ``index``'s Context in a run of ``config`` (``shape``: the run's, if made
    already: the agents of one process share it)."""
    params = {} if config.controller is None else dict(config.controller["params"])
    return Context(
        index=index,
        n_agents=config.n_agents,
        eta=config.eta,
        alpha=config.alpha,
        seed=config.seed,
        rng=agent_rng(config.seed, index),
        shape=shape if shape is not None else shape_from_spec(config.shape),
        params=params,
        config=config,
    )


def create_controller(
    config: RunConfig,
    index: int,
    *,
    plugin: Plugin | None = None,
    step_timeout: float | None = None,
    shape: Shape | None = None,
) -> PluginController:
    """Agent ``index``'s controller in a run of ``config``: ``plugin`` (default: the one
    ``config`` runs, ``plugin_of(config)``) built with the agent's Context."""
    plugin = plugin or plugin_of(config)
    context = context_of(config, index, shape)
    return PluginController.build(plugin, context, step_timeout=step_timeout)


def one_line(exc: BaseException) -> str:
    """``Type: message`` of an exception, its first line, at most 200 characters."""
    try:
        text = str(exc).strip().splitlines()
    except Exception:  # noqa: BLE001 (an exception whose message itself raises)
        text = []
    line = f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
    return line if len(line) <= 200 else line[:197] + "..."


@dataclass
class PluginController:
    """A plug-in's step as the agent calls it: a Sensor in, a Command and Telemetry out.

    The first fault of the step (it raised, returned no finite pair or a bad telemetry
    map, or took longer than ``step_timeout`` seconds) sets ``failure`` (one line, with
    the step) and the rover gets a zero displacement from then on; the plug-in is not
    called again. An ObservationError (a reading the controller cannot use, e.g. Method
    1 without a heading) passes through: the agent drops that reading.
    """

    name: str
    step: Step
    eta: float
    step_timeout: float | None = None
    clock: Callable[[], float] = time.monotonic
    failure: str | None = field(default=None, init=False)
    _names: list = field(default_factory=lambda: [frozenset()], init=False, repr=False)

    def __post_init__(self) -> None:
        self._timeout = math.inf if self.step_timeout is None else self.step_timeout

    @classmethod
    def build(
        cls, plugin: Plugin, context: Context, *, step_timeout: float | None = None
    ) -> PluginController:
        """The factory called once; PluginError if it raises or returns no callable."""
        try:
            step = plugin.factory(context)
        except AgentsError:
            raise
        except Exception as exc:  # noqa: BLE001 (a plug-in's factory may raise anything)
            raise PluginError(
                f"controller {plugin.name}: make_controller raised {one_line(exc)}"
            ) from None
        if not callable(step):
            raise PluginError(
                f"controller {plugin.name}: the factory returned {type(step).__name__}, "
                "not a step function"
            )
        return cls(plugin.name, step, context.eta, step_timeout)

    def __call__(self, reading: Sensor) -> tuple[Command, Telemetry]:
        k = reading.k
        tau = phase(reading.phase0, k, self.eta)
        if self.failure is None:
            clock = self.clock
            start = clock()
            try:
                out = self.step(reading)
            except ObservationError:
                raise
            except Exception as exc:  # noqa: BLE001 (a plug-in's step may raise anything)
                self.failure = f"step {k}: {one_line(exc)}"
            else:
                took = clock() - start
                if took > self._timeout:
                    self.failure = (
                        f"step {k}: took {took:.3g} s, beyond the step timeout "
                        f"of {self.step_timeout:g} s"
                    )
                else:
                    result = _usual_result(out, self._names)
                    try:
                        v, fields = result if result is not None else _result(out)
                    except ValueError as exc:
                        self.failure = f"step {k}: {exc}"
                    except Exception as exc:  # noqa: BLE001 (e.g. a mapping that raises)
                        self.failure = f"step {k}: its return cannot be read: {one_line(exc)}"
                    else:
                        return Command(k, v), Telemetry(k, tau, fields)
        return Command(k, (0.0, 0.0)), Telemetry(k, tau)


_RESERVED = frozenset({"k", "tau"})


def _usual_result(out: Any, known: list) -> tuple[tuple[float, float], dict] | None:
    """``_result`` of the usual return, fast: ((vx, vy), {name: None, bool or float}) of
    finite floats, or (vx, vy) alone; None for anything else (``_result`` decides).
    ``known`` holds the last names found valid (a step reports the same names each time)."""
    if type(out) is not tuple or len(out) != 2:
        return None
    v, fields = out
    if type(v) is float:  # the displacement alone
        v, fields = out, {}
    elif type(v) is not tuple or len(v) != 2 or type(fields) is not dict:
        return None
    x, y = v
    if not (type(x) is float and type(y) is float and x - x == 0.0 and y - y == 0.0):
        return None
    for value in fields.values():
        if value is not None and type(value) is not bool:
            if type(value) is not float or value - value != 0.0:
                return None
    names = fields.keys()
    if names != known[0]:
        if len(fields) > MAX_TELEMETRY_FIELDS or not all(
            type(n) is str and 0 < len(n) <= MAX_TELEMETRY_NAME and n not in _RESERVED
            for n in names
        ):
            return None
        known[0] = set(names)
    return v, fields  # not copied: the runners encode it before the step is called again


def _result(out: Any) -> tuple[tuple[float, float], dict]:
    """(v, telemetry) of what a step returned; ValueError saying what is wrong."""
    fields: Any = {}
    if isinstance(out, tuple | list) and len(out) == 2 and isinstance(out[1], Mapping):
        out, fields = out
        fields = dict(fields)
    if not isinstance(out, tuple | list) or len(out) != 2:
        raise ValueError(f"returned {_show(out)}, not a displacement (vx, vy)")
    v = []
    for value in out:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"returned {_show(out)}, not a pair of numbers")
        try:
            value = float(value)
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            raise ValueError(f"returned a displacement of {_show(out)}, not finite")
        v.append(value)
    try:
        fields = check_telemetry(fields)
    except MessageError as exc:
        raise ValueError(str(exc)) from None
    return (v[0], v[1]), fields


def _show(value: Any) -> str:
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 (a plug-in's object whose repr raises)
        text = f"a {type(value).__name__}"
    return text if len(text) <= 60 else text[:57] + "..."
