"""run_swarm's plug-in options: --controller, --controller-param, --max-step, --initial;
bad values exit 2 before anything starts."""

import math
from pathlib import Path

import numpy as np
import pytest

from deploy.inproc import run_inproc
from deploy.options import controller_params
from deploy.run_swarm import build_parser
from deploy.run_swarm import main as run_swarm_main
from recorder.logfile.log import read_log

PLUGINS = Path(__file__).resolve().parents[1] / "agents" / "plugins"


def config_from(argv, tmp_path):
    from deploy.options import check_options, run_config

    parser = build_parser()
    args = parser.parse_args(["--inproc", "--out", str(tmp_path / "config.mcap"), *argv])
    check_options(parser, args)
    return run_config(parser, args, "t")


def test_params_are_floats_where_they_are_numbers_and_text_elsewhere():
    assert controller_params(["gain=0.1", "mode=fast", "n=3", "label="]) == {
        "gain": 0.1,
        "mode": "fast",
        "n": 3.0,
        "label": "",
    }


def test_the_options_make_the_run_configuration(tmp_path):
    config = config_from(
        ["--controller", "agents.examples.rotated_pursuit", "--controller-param", "gain=0.2",
         "--max-step", "0.5", "--initial", "random"],
        tmp_path,
    )  # fmt: skip
    assert config.controller["ref"] == "agents.examples.rotated_pursuit"
    assert config.controller["file"] == "rotated_pursuit.py"
    assert config.controller["params"] == {"gain": 0.2}
    assert config.max_step == 0.5 and config.initial == "random"
    assert config_from([], tmp_path).controller is None  # the paper's method


def test_initial_poses_from_a_file(tmp_path):
    (tmp_path / "start.csv").write_text("0,0\n10,0\n0,10\n")
    config = config_from(["--initial", str(tmp_path / "start.csv")], tmp_path)
    run_inproc(config.replace(steps=1), tmp_path / "a.mcap", viewing=False)
    ks, pos = read_log(tmp_path / "a.mcap").positions()
    assert pos[0].tolist() == [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]
    (tmp_path / "start.json").write_text("[[1, 2, 0.5], [3, 4, 1.5], [5, 6, -1]]")
    config = config_from(["--initial", str(tmp_path / "start.json"), "--method", "1"], tmp_path)
    assert config.initial == [[1.0, 2.0, 0.5], [3.0, 4.0, 1.5], [5.0, 6.0, -1.0]]


def test_random_starts_are_drawn_from_the_seed_in_the_disc(tmp_path):
    starts = []
    for seed in (1, 1, 2):
        config = config_from(
            ["--initial", "random", "--seed", str(seed), "--agents", "50"], tmp_path
        )
        run_inproc(config.replace(steps=1), tmp_path / "a.mcap", viewing=False)
        starts.append(read_log(tmp_path / "a.mcap").positions()[1][0])
    assert (starts[0] == starts[1]).all() and not (starts[0] == starts[2]).all()
    assert np.hypot(*starts[0].T).max() <= 15.0


def test_max_step_rejects_longer_commands(tmp_path):
    config = config_from(
        ["--controller", str(PLUGINS / "raises.py"), "--max-step", "0.05"], tmp_path
    )
    summary = run_inproc(config.replace(steps=4), tmp_path / "a.mcap", viewing=False)
    assert summary.summary["rejected"] == {"cmd": {"out-of-range": 12}}
    assert not summary.summary["moved"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--controller", "nowhere.py"], "--controller: controller 'nowhere.py': cannot read"),
        (["--controller", "agents.controllers:nothing"], "defines no function nothing"),
        (["--controller-param", "gain=1"], "--controller-param needs --controller"),
        (["--controller", "agents.examples.rotated_pursuit", "--controller-param", "gain"],
         "expected KEY=VALUE"),
        (["--controller", "agents.examples.rotated_pursuit", "--controller-param", "gain=nan"],
         "not a finite number"),
        (["--controller", "agents.examples.rotated_pursuit", "--controller-param", "gain=3"],
         "gain must lie in (0, 1)"),
        (["--controller", "agents.controllers:method2", "--controller-param", "x=1"],
         "takes no --controller-param"),
        (["--max-step", "0"], "--max-step: run configuration: max_step"),
        (["--initial", "square"], "--initial square: use circle or random"),
        (["--initial", "missing.csv"], "--initial missing.csv: cannot read it"),
    ],
)  # fmt: skip
def test_bad_plugin_options_exit_2_before_anything_starts(
    tmp_path, monkeypatch, capsys, args, message
):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        run_swarm_main(["--inproc", *args])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_bad_initial_file_names_the_problem(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "two.json").write_text("[[0, 0], [1, 1]]")
    (tmp_path / "far.csv").write_text(f"0,0\n1,1\n{math.inf},0\n")
    for name, message in (("two.json", "one [x, y] or [x, y, heading] per agent (3)"),
                          ("far.csv", "agent 2: a pose")):  # fmt: skip
        with pytest.raises(SystemExit):
            run_swarm_main(["--inproc", "--initial", name])
        assert message in capsys.readouterr().err
