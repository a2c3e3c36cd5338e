"""The --config FILE option of the nodes (world, recorder, agents)."""

from __future__ import annotations

import argparse

from agents.runconfig import RunConfig, RunConfigError


def config_option(parser: argparse.ArgumentParser, path: str) -> RunConfig:
    """The run configuration of a --config FILE option, or exit 2 naming the problem."""
    try:
        return RunConfig.from_file(path)
    except RunConfigError as exc:
        parser.error(str(exc))
