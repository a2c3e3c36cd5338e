"""--help of the robot stand-in, the ROS 2 bridge and the multi-host helper (issue 23
item 12): plain text (no reStructuredText markup), every option with its help, exit 0."""

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from bus.cli import plain_doc
from deploy.robot import ros2_bridge, standin

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("module", [standin, ros2_bridge], ids=["standin", "ros2_bridge"])
def test_every_option_has_help_and_the_text_no_markup(module):
    parser = module.build_parser()
    assert isinstance(parser.formatter_class, type)
    assert issubclass(parser.formatter_class, argparse.RawDescriptionHelpFormatter)
    for action in parser._actions:
        assert action.help, action.option_strings
    text = parser.format_help()
    assert "``" not in text and "::\n" not in text, text
    assert "usage:" in text


def test_plain_doc_takes_out_the_markup():
    doc = """Lead.\n\nUses ``x`` and ``y z``, e.g. (``load_config``)::\n\n    code\n"""
    assert plain_doc(doc) == "Lead.\n\nUses x and y z, e.g. (load_config):\n\n    code"


@pytest.mark.processes
@pytest.mark.parametrize(
    "command",
    [
        ["deploy/multihost/lan.py", "--help"],
        ["deploy/multihost/lan.py"],
        ["-m", "deploy.robot.standin", "--help"],
        ["-m", "deploy.robot.ros2_bridge", "--help"],
    ],
)
def test_help_prints_and_exits_0(command):
    done = subprocess.run(
        [sys.executable, *command], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage:") and done.stderr == ""
