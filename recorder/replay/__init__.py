"""Replaying a run: its log back onto the bus (``play``), or agent I's recorded readings
fed to a new agent node (``drive``), and waiting until what was sent has been read
(``drain``). One command: ``python -m recorder.replay``."""
