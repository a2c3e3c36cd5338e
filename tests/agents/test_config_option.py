"""The --config FILE option of the nodes."""

import argparse

import pytest

from agents import cli
from agents.runconfig import RunConfig


def test_a_bad_config_file_exits_2_naming_the_file_and_the_field(tmp_path, capsys):
    bad = tmp_path / "run.json"
    bad.write_text('{"n_agents": 100001}')
    with pytest.raises(SystemExit) as exit_:
        cli.config_option(argparse.ArgumentParser(prog="node"), str(bad))
    err = capsys.readouterr().err
    assert exit_.value.code == 2
    assert str(bad) in err and "n_agents" in err and "10000" in err


def test_config_files_round_trip(tmp_path):
    config = RunConfig(run_id="cli", n_agents=5)
    config.to_file(tmp_path / "run.json")
    assert cli.config_option(argparse.ArgumentParser(), str(tmp_path / "run.json")) == config
