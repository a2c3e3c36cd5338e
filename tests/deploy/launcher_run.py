"""The launcher's main in this process, for the tests of deploy/run_swarm.py."""

from deploy import run_swarm


def run(argv, capsys):
    """main(argv): (exit status, stdout, stderr)."""
    try:
        code = run_swarm.main(argv)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err
