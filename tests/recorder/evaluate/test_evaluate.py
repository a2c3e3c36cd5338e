"""The command line: python -m recorder.evaluate on real logs, its outputs and its errors."""

import csv
import json

import pytest
from conftest import assert_inside_and_apart
from matplotlib.backends.backend_agg import FigureCanvasAgg

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event
from deploy.inproc import run_inproc
from recorder.evaluate.cli import main
from recorder.evaluate.metric import evaluate_log
from recorder.evaluate.plots import COLOURBAR, PANEL, ROW_TITLE, trajectory_figure
from recorder.logfile.log import LogWriter, read_log

PNG = b"\x89PNG\r\n\x1a\n"
KEYS = ["period", "d", "e", "theta", "x_t", "y_t"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two real 300-step runs (three periods each) and one of 1000 steps (the run's own
    messages: test_metric.py scores a log with the viewing channels)."""
    root = tmp_path_factory.mktemp("logs")
    out = {}
    for name, cfg in {
        "m1": dict(method=1, steps=300, seed=1),
        "m2": dict(method=2, steps=300, seed=2, beta="achievement-decrease"),
        "long": dict(method=1, steps=1000, seed=1),
    }.items():
        out[name] = root / f"{name}.mcap"
        run_inproc(RunConfig(run_id=name, n_agents=3, **cfg), out[name], viewing=False)
    return out


def test_prints_a_table_of_every_period(logs, capsys):
    assert main([str(logs["long"]), "--effort", "0.3", "--no-progress"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split() == KEYS)
    rows = [line.split() for line in lines[header + 1 : header + 11]]
    assert [int(r[0]) for r in rows] == list(range(1, 11))
    d = [float(r[1]) for r in rows]
    assert d[0] > d[1] > d[2] > d[3] and max(d[4:]) - min(d[4:]) < 0.02 * d[-1]
    assert "method 1, N=3, fourier1" in out


def test_json_and_csv_hold_the_periods(logs, tmp_path, capsys):
    js, cs = tmp_path / "d.json", tmp_path / "d.csv"
    argv = ["--json", str(js), "--csv", str(cs), "--per-agent", "--effort", "0.2"]
    assert main([str(logs["m1"]), *argv, "--no-progress"]) == 0
    records = json.loads(js.read_text())
    assert [r["period"] for r in records] == [1, 2, 3]
    assert all(list(r)[:6] == KEYS for r in records)
    expected = evaluate_log(read_log(logs["m1"]), effort=0.2).scores
    assert [r["d"] for r in records] == [s.d for s in expected]
    assert [r["e"] for r in records] == [s.transform.e for s in expected]
    rows = list(csv.DictReader(cs.open()))
    assert [float(r["d"]) for r in rows] == [s.d for s in expected]
    assert {"d_0", "d_1", "d_2"} <= set(rows[0])
    assert "per agent" in capsys.readouterr().out


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG, path
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_figures_of_several_logs_make_one_comparison(logs, tmp_path):
    plot, traj = tmp_path / "d.png", tmp_path / "traj.png"
    argv = [str(logs["m1"]), str(logs["m2"]), "--plot", str(plot), "--trajectories", str(traj)]
    assert main([*argv, "--effort", "0.2", "--no-progress"]) == 0
    assert png_size(plot)[0] > 500
    width, height = png_size(traj)
    # 300-step runs: snapshots at k = 0, 100, 250 and 300, one row per log
    assert (width, height) == (
        round((4 * PANEL + COLOURBAR) * 110),
        round(((PANEL + ROW_TITLE) * 2 + 0.5) * 110),
    )


def test_the_snapshot_panels_and_their_labels_stay_apart_and_inside_the_figure(logs):
    """The panels sit on a fixed grid, not a layout engine: every panel's ticks, labels and
    title, each colour bar and each row's title are inside the figure, none over another."""
    evaluations = [evaluate_log(read_log(logs[name]), effort=0.1) for name in ("long", "m2")]
    figure = trajectory_figure(evaluations)
    FigureCanvasAgg(figure)
    renderer = figure.canvas.get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in figure.axes]  # 6 + 4 panels, 2 bars
    boxes += [text.get_window_extent(renderer) for text in figure.texts]  # its and the rows' titles
    assert len(boxes) == 6 + 4 + 2 + 1 + 2
    assert_inside_and_apart(boxes, figure.bbox)


def test_several_logs_are_labelled_by_their_configuration(logs, tmp_path, capsys):
    js = tmp_path / "both.json"
    argv = [str(logs["m1"]), str(logs["m2"]), "--json", str(js), "--effort", "0.2"]
    assert main([*argv, "--no-progress"]) == 0
    labels = {r["label"] for r in json.loads(js.read_text())}
    assert labels == {
        "method 1, N=3, fourier1, alpha=0.01, seed=1",
        "method 2, N=3, fourier1, achievement-decrease, alpha=0.01, seed=2",
    }
    out = capsys.readouterr().out
    assert out.count("log: ") == 2


def test_resample_and_per_agent(logs, capsys):
    argv = ["--resample", "3", "--per-agent", "--effort", "0.2", "--no-progress"]
    assert main([str(logs["m1"]), *argv]) == 0
    out = capsys.readouterr().out
    assert "resample 3" in out and "per agent" in out


# --- logs that cannot be scored: a clear error, exit status 2 -------------------------------


def run_log_with(path, steps, *, states=True, telemetry=True):
    config = RunConfig(run_id="x", n_agents=3, steps=steps)
    with LogWriter(path, config) as log:
        log.write(keys.event("x"), 0, Event(kind="run-start", k=0).encode())
        from bus.messages import Telemetry, WorldState

        for k in range(steps + 1):
            if states:
                state = WorldState(
                    k=k,
                    t=0.0,
                    pos=((k, 0.0), (0.0, k), (k, k)),
                    psi=(0.0,) * 3,
                    alive=(True,) * 3,
                    last_cmd=(k - 1,) * 3,
                )
                log.write(keys.world_state("x"), k, state.encode())
            for i in range(3):
                if telemetry and k < steps:
                    log.write(keys.telemetry("x", i), k, Telemetry(k=k, tau=0.01 * k).encode())
    return path


def check_error(argv, capsys, *words):
    assert main([*map(str, argv), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("evaluate: error:"), err
    for word in words:
        assert word in err, err


def test_not_mcap(tmp_path, capsys):
    path = tmp_path / "notes.mcap"
    path.write_text("not a log\n")
    check_error([path], capsys, "notes.mcap", "not an MCAP log")


def test_missing_file(tmp_path, capsys):
    check_error([tmp_path / "nowhere.mcap"], capsys, "no such file")


def test_truncated_log_is_refused_unless_partial(logs, tmp_path, capsys):
    data = logs["long"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    assert read_log(cut).truncated
    check_error([cut], capsys, "truncated", "--partial", "python -m recorder.recover")
    assert main([str(cut), "--partial", "--effort", "0.2", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "note: truncated log" in out
    assert 0 < out.count("\n     ") < 10  # fewer periods than the whole run's ten


def test_log_without_the_channels(tmp_path, capsys):
    check_error([run_log_with(tmp_path / "s.mcap", 300, states=False)], capsys, "world/state")
    check_error([run_log_with(tmp_path / "t.mcap", 300, telemetry=False)], capsys, "telemetry")


def test_log_shorter_than_a_period(tmp_path, capsys):
    check_error(
        [run_log_with(tmp_path / "short.mcap", 40)], capsys, "fewer than one complete period"
    )


def test_bad_options_exit_2(logs, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([str(logs["m1"]), "--resample", "0"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--resample" in err, err
