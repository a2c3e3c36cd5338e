"""The launcher's real-rover options: --robots and --pose-timeout reach the run's
configuration; bad values exit 2 naming the option."""

import pytest

from agents.runconfig import RunConfig
from deploy import run_swarm


def test_robots_and_pose_timeout_reach_the_configuration(tmp_path, capsys):
    out = tmp_path / "run.json"
    argv = ["--agents", "4", "--kinematics", "unicycle", "--robots", "3,0", "--pose-timeout",
            "2.5", "--write-config", str(out)]  # fmt: skip
    assert run_swarm.main(argv) == 0, capsys.readouterr()
    config = RunConfig.from_file(out)
    assert config.robots == (0, 3) and config.pose_timeout == 2.5


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robots", "0,x"], "--robots"),
        (["--robots", "5"], "--robots"),
        (["--robots", "1,1"], "--robots"),
        (["--robots", "1", "--pose-timeout", "0"], "--pose-timeout"),
        (["--robots", "1", "--inproc"], "no bus for real rovers"),
    ],
)
def test_bad_robot_options_exit_2_naming_the_option(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exited:
        run_swarm.main(["--agents", "3", "--out", str(tmp_path / "x.mcap"), *args])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "x.mcap").exists()
