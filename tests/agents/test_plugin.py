"""The plug-in interface (agents/plugin.py): loading, the record of its code, what a step
may return, and a faulty plug-in reported and stopped, in process with the real engine
and log."""

import hashlib
import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.errors import AgentsError
from agents.plugin import (
    PluginController,
    PluginError,
    _result,
    _usual_result,
    builtin_ref,
    controller_spec,
    create_controller,
    load_plugin,
    plugin_of,
    split_ref,
)
from agents.runconfig import RunConfig, RunConfigError
from bus import keys
from bus.messages import Event, Sensor
from deploy.inproc import run_inproc
from recorder.logfile.log import read_log

PLUGINS = Path(__file__).resolve().parent / "plugins"


def reading(k=0):
    return Sensor(k=k, t=0.05 * k, rel=(1.0, 2.0), rel_prev=None, heading=0.0, phase0=0.25)


def config_of(ref, n=3, steps=20, **params):
    spec = controller_spec(load_plugin(ref), params)
    return RunConfig(run_id="p", n_agents=n, steps=steps, controller=spec, initial="random")


def test_references_name_a_file_or_a_module_and_a_factory():
    assert split_ref("a/b.py") == ("a/b.py", "make_controller")
    assert split_ref("a/b.py:fast") == ("a/b.py", "fast")
    assert split_ref("pkg.mod:method2") == ("pkg.mod", "method2")
    assert split_ref("C:/x/b.py") == ("C:/x/b.py", "make_controller")
    plugin = load_plugin(str(PLUGINS / "nan.py"))
    assert plugin.name == "nan.py" and plugin.file_name == "nan.py"
    assert plugin.sha256 == hashlib.sha256((PLUGINS / "nan.py").read_bytes()).hexdigest()
    assert load_plugin(builtin_ref(2)).name == "agents.controllers:method2"


@pytest.mark.parametrize(
    ("ref", "message"),
    [
        ("nowhere/none.py", "cannot read"),
        ("no_such_module_here", "cannot import"),
        ("agents.controllers:nothing", "defines no function nothing"),
        ("agents.controllers:1x", "not a factory name"),
        ("", "expected PATH.py"),
    ],
)
def test_a_plugin_that_cannot_be_loaded_is_named(ref, message):
    with pytest.raises(PluginError, match=message):
        load_plugin(ref)


def test_a_plugin_with_a_syntax_error_or_an_import_that_raises(tmp_path):
    (tmp_path / "broken.py").write_text("def make_controller(context)\n    pass\n")
    with pytest.raises(PluginError, match=r"broken.py:1"):
        load_plugin(str(tmp_path / "broken.py"))
    (tmp_path / "raising.py").write_text("raise ImportError('needs torch')\n")
    with pytest.raises(PluginError, match="ImportError: needs torch"):
        load_plugin(str(tmp_path / "raising.py"))


def test_the_run_refuses_a_plugin_whose_source_is_not_the_recorded_one(tmp_path):
    path = tmp_path / "law.py"
    path.write_text((PLUGINS / "raises.py").read_text())
    config = config_of(str(path))
    assert plugin_of(config).sha256 == config.controller["sha256"]
    path.write_text(path.read_text() + "# changed\n")
    with pytest.raises(PluginError, match="not the configured code"):
        plugin_of(config)
    with pytest.raises(PluginError, match="runs Method 1"):
        plugin_of(RunConfig(), str(path))


def test_the_record_is_checked():
    good = config_of("agents.examples.rotated_pursuit", gain=0.1).controller
    for bad, message in [
        ({**good, "sha256": "x" * 64}, "sha256"),
        ({**good, "params": {"gain": math.nan}}, "finite number or text"),
        ({k: v for k, v in good.items() if k != "file"}, "must be a map of"),
    ]:
        with pytest.raises(RunConfigError, match=message):
            RunConfig(controller=bad)
    wire = RunConfig(controller=good, max_step=0.5, initial="random").to_wire()
    assert RunConfig.from_wire(json.loads(json.dumps(wire))).controller == good


def test_a_step_may_return_the_displacement_alone_or_with_telemetry():
    config = config_of(str(PLUGINS / "nan.py"))
    command, telemetry = create_controller(config, 0)(reading(4))
    assert command.v == (0.1, 0.0) and telemetry.fields == {"note": "fine"}
    command, telemetry = create_controller(config_of(str(PLUGINS / "raises.py")), 0)(reading(1))
    assert command.v == (0.1, 0.0) and telemetry.fields == {}


@pytest.mark.parametrize(
    ("out", "message"),
    [
        ((math.nan, 0.0), "not finite"),
        ((1e400, 0.0), "not finite"),
        ("north", "not a displacement"),
        ((1.0, 2.0, 3.0), "not a displacement"),
        ((True, 0.0), "not a pair of numbers"),
        (((1.0, 0.0), {"k": 1}), "the message's own"),
        (((1.0, 0.0), {"x": math.inf}), "non-finite"),
        (((1.0, 0.0), {"x": [1]}), "must be a number"),
        (((1.0, 0.0), {"x": 10**400}), "non-finite"),
    ],
)
def test_a_bad_return_stops_the_rover_and_names_the_problem(out, message):
    controller = PluginController("test", lambda reading: out, 0.01)
    command, telemetry = controller(reading(7))
    assert command.v == (0.0, 0.0) and telemetry.fields == {}
    assert controller.failure.startswith("step 7: ") and message in controller.failure
    assert controller(reading(8))[0].v == (0.0, 0.0)  # not called again


def test_a_factory_that_raises_is_a_plugin_error():
    config = config_of(str(PLUGINS / "bad_output.py"), mode="loud")
    with pytest.raises(AgentsError, match="mode must be text or triple"):
        create_controller(config, 0)


def stopped_after(log, agent, k):
    ks, pos = log.positions()
    return (pos[ks > k + 1, agent] == pos[ks == k + 1, agent]).all()


@pytest.mark.parametrize(
    ("plugin", "params", "agents", "k", "detail"),
    [
        ("raises.py", {}, [0, 1, 2], 5, "step 5: RuntimeError: agent {i} gave up"),
        ("nan.py", {}, [1], 3, "step 3: returned a displacement of (nan, 0.0), not finite"),
        ("sleeps.py", {"sleep": 0.3}, [0], 2, "step 2: took"),
        ("bad_output.py", {}, [0, 1, 2], 0, "step 0: returned 'north', not a displacement"),
    ],
)
def test_a_faulty_plugin_is_reported_its_rover_stops_and_the_summary_names_it(
    tmp_path, plugin, params, agents, k, detail
):
    config = config_of(str(PLUGINS / plugin), steps=12, **params).replace(step_timeout=0.2)
    summary = run_inproc(config, tmp_path / "a.mcap")
    errors = summary.summary["controller_errors"]
    assert sorted(errors) == [str(i) for i in agents]
    log = read_log(tmp_path / "a.mcap")
    events = [Event.decode(m.data) for m in log.on(keys.event("p"))]
    reported = {e.agent: e for e in events if e.kind == "controller-error"}
    assert sorted(reported) == agents
    for i in agents:
        assert errors[str(i)].startswith(detail.format(i=i)), errors
        assert reported[i].detail == errors[str(i)] and reported[i].k == k
        assert "\n" not in errors[str(i)]
        assert stopped_after(log, i, k)
    run_summary = json.loads([e for e in events if e.kind == "run-summary"][0].detail)
    assert run_summary["controller_errors"] == errors


def test_what_a_plugin_reports_shows_in_the_metrics_channel(tmp_path):
    from recorder.logfile.log import LogReader
    from recorder.view.foxglove import METRICS_TOPIC

    config = config_of("agents.examples.rotated_pursuit", n=4, steps=30, gain=0.1)
    run_inproc(config, tmp_path / "a.mcap")
    metrics = [json.loads(m.data) for m in LogReader(tmp_path / "a.mcap").messages()
               if m.topic == METRICS_TOPIC]  # fmt: skip
    log = read_log(tmp_path / "a.mcap")
    gaps = [[t.get("gap") for t in log.telemetry(i)] for i in range(4)]
    assert len(metrics) == 31 and "achievement" not in metrics[0]
    for m in metrics[:30]:
        assert m["gap"] == pytest.approx(sum(g[m["k"]] for g in gaps) / 4)


values = st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=3)
names = st.sampled_from(["k", "tau", "", "gap", "x" * 65, "c"]) | st.text(max_size=4)
returns = st.one_of(
    st.tuples(st.floats(), st.floats()),
    st.tuples(st.tuples(st.floats(), st.floats()), st.dictionaries(names, values, max_size=4)),
    st.tuples(st.tuples(st.floats(), st.integers()), st.dictionaries(names, values, max_size=2)),
    st.lists(st.floats(), max_size=3),
    st.tuples(st.floats(), st.floats(), st.floats()),
    values,
)


@settings(max_examples=400, deadline=None)
@given(returns)
def test_the_fast_reading_of_a_return_is_the_reference_s(out):
    """_usual_result (the fast path) agrees with _result wherever it decides; it decides
    for the usual returns: finite float pairs with None, bool or finite float fields."""
    try:
        reference = _result(out)
    except ValueError:
        reference = None
    fast = _usual_result(out, [frozenset()])
    if fast is not None:
        assert fast == reference
    usual = (
        isinstance(out, tuple)
        and len(out) == 2
        and isinstance(out[0], tuple)
        and all(type(x) is float and math.isfinite(x) for x in out[0])
        and isinstance(out[1], dict)
        and all(
            v is None or type(v) is bool or (type(v) is float and math.isfinite(v))
            for v in out[1].values()
        )  # fmt: skip
    )
    if usual and reference is not None:
        assert fast is not None
