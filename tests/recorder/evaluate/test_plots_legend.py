"""evaluate A B --plot (issue 23 item 11): the legend names what differs between the runs
(a dropout, a beta, a seed), its title what they share."""

import dataclasses

import pytest

from agents.runconfig import RunConfig
from bus.links import LinkTable
from deploy.inproc import run_inproc
from recorder.evaluate.cli import main
from recorder.evaluate.metric import evaluate_log
from recorder.evaluate.plots import config_fields, legend_labels
from recorder.logfile.log import read_log

BASE = RunConfig(run_id="legend", n_agents=3, steps=200, seed=4)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three real runs: the base, the same with a dropout of 0.2, and with another seed."""
    folder = tmp_path_factory.mktemp("legend")
    lossy = LinkTable.from_options(3, dropout=0.2).to_wire()
    configs = {
        "plain": BASE,
        "dropout": dataclasses.replace(BASE, links=lossy),
        "seed": dataclasses.replace(BASE, seed=5),
    }
    out = {}
    for name, config in configs.items():
        out[name] = folder / f"{name}.mcap"
        run_inproc(config, out[name], viewing=False)
    return out


def evaluations(*paths):
    return [evaluate_log(read_log(p), effort=0.1) for p in paths]


def test_runs_that_differ_in_dropout_only_are_labelled_by_it(runs):
    labels, title = legend_labels(evaluations(runs["plain"], runs["dropout"]))
    assert labels == ["dropout=0", "dropout=0.2"]  # both were "method 1, N=3, ..." before
    assert "method=1" in title and "n_agents=3" in title and "dropout" not in title
    assert "beta" not in title  # Method 1 has none


def test_method_2_fields_are_named_only_where_the_method_has_them():
    two = dataclasses.replace(BASE, method=2, beta="achievement-decrease")
    assert "beta" not in config_fields(BASE)
    assert config_fields(two)["beta"] == "achievement-decrease"


def test_two_fields_that_differ_are_both_named(runs):
    labels, _ = legend_labels(evaluations(runs["dropout"], runs["seed"]))
    assert labels == ["dropout=0.2, seed=4", "dropout=0, seed=5"]


def test_runs_that_differ_in_nothing_are_told_apart_by_their_files(runs):
    labels, _ = legend_labels(evaluations(runs["plain"], runs["plain"]))
    assert labels == ["plain.mcap", "plain.mcap"]
    [only], title = legend_labels(evaluations(runs["plain"]))
    assert only.startswith("method 1, N=3") and title == ""


def test_a_link_table_that_is_not_uniform_is_named_by_direction():
    table = LinkTable.from_options(3, dropout=[0.0, 0.1, 0.2]).to_wire()
    fields = config_fields(dataclasses.replace(BASE, links=table))
    assert fields["dropout down"] == "per agent" and "dropout" not in fields


def test_the_plot_is_written(runs, tmp_path):
    out = tmp_path / "d.png"
    args = [str(runs["plain"]), str(runs["dropout"]), "--plot", str(out), "--effort", "0.1"]
    assert main([*args, "--no-progress"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
