"""The command-line helpers of every node."""

import argparse

import pytest

from bus import cli


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="node")
    cli.add_bus_options(p, mode="client")
    return p


def test_bus_options_make_a_bus_config():
    p = parser()
    cfg = cli.bus_config(p, p.parse_args(["--connect", "tcp/127.0.0.1:7447"]))
    assert (cfg.mode, cfg.connect, cfg.listen) == ("client", ("tcp/127.0.0.1:7447",), ())


def test_bad_bus_options_exit_2_naming_the_problem(capsys):
    p = parser()
    with pytest.raises(SystemExit) as exit_:
        cli.bus_config(p, p.parse_args(["--connect", "nowhere"]))
    assert exit_.value.code == 2 and "endpoint" in capsys.readouterr().err
