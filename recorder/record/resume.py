"""The recorder's log file: a fresh one, or a restart's continuation (``--resume``).

A resuming recorder renames the old log to OUT.prev (atomic), copies its complete
messages into a new OUT with a ``recorder-segment`` event, flushes the copy to disk, and
only then removes OUT.prev: a kill at any moment leaves every message either in
OUT.prev (the next --resume starts from it again) or in OUT.
"""

from __future__ import annotations

import errno
import json
import os
import time
from pathlib import Path

from agents.runconfig import RunConfig, config_difference
from bus import keys
from bus.errors import MessageError
from bus.messages import Event, WorldState
from bus.shell import log
from recorder.errors import RecorderError
from recorder.logfile.log import LogWriter, Views, json_topic
from recorder.record.recover import RecoverError, Scan, complete_records
from recorder.record.steps import step_ns
from recorder.view.foxglove import TOPICS as VIEW_TOPICS

NAME = "recorder"


class ResumeError(RecorderError, ValueError):
    """An --out that cannot be resumed (not a log, or another run's)."""


def cannot_write(out: Path, exc: OSError) -> str:
    """The recorder's last line when its log cannot be written any more."""
    full = " (disk full)" if exc.errno == errno.ENOSPC else ""
    return (
        f"cannot write {exc.filename or out}: {exc.strerror or exc}{full}; what reached the "
        f"disk is kept: python -m recorder.recover {out}"
    )


def previous_path(out: Path) -> Path:
    """Where a resuming recorder keeps the old log until its copy is safely written."""
    return out.with_name(out.name + ".prev")


def open_log(
    out: Path, config: RunConfig, resume: bool = False, views: Views = None
) -> tuple[LogWriter, int]:
    """The log to record into, and the last step of what it already holds (-1: none).

    Without ``resume`` a fresh file (an existing ``out`` is refused: FileExistsError);
    with it, the old log's complete messages are copied first (see the module's text).
    ``views`` makes the viewing channels (``LogWriter``); a resumed log's are made anew.
    """
    previous = previous_path(out)
    if not resume:
        return LogWriter(out, config, exclusive=True, views=views), -1
    if not previous.exists():
        if not out.exists():
            log(NAME, f"--resume: no {out} yet, starting a new log")
            return LogWriter(out, config, exclusive=True, views=views), -1
        _check_same_run(out, config)
        os.replace(out, previous)
    else:
        log(NAME, f"--resume: {previous} is there (a resume was cut short): resuming from it")
        _check_same_run(previous, config)
    writer = LogWriter(out, config, views=views)
    try:
        scan, last_k, last_time = _copy_log(previous, writer, config)
        if config.clock == "lockstep":
            t = step_ns(max(last_k, 0), config.dt)
        else:
            t = max(time.time_ns(), last_time)
        detail = json.dumps(
            {"copied": scan.messages, "complete": scan.complete, "cut": scan.cut}, sort_keys=True
        )
        event = Event(kind="recorder-segment", k=max(last_k, 0), detail=detail)
        writer.write(keys.event(config.run_id), t, event.encode())
        writer.sync()
    except BaseException:
        writer.close()
        raise
    previous.unlink()
    log(
        NAME,
        f"--resume: {scan.messages} messages of the old log copied; recording from step {last_k}",
    )
    return writer, last_k


def _check_same_run(path: Path, config: RunConfig) -> None:
    with open(path, "rb") as f:
        try:
            for record in complete_records(f, Scan(), str(path)):
                metadata = getattr(record, "metadata", None)
                if getattr(record, "name", None) == "run" and isinstance(metadata, dict):
                    try:
                        logged = RunConfig.from_wire(json.loads(metadata["config"]))
                    except (KeyError, TypeError, ValueError):  # RunConfigError is one
                        raise ResumeError(
                            f"{path}: its 'run' metadata is not a run configuration"
                        ) from None
                    if logged.run_id != config.run_id:
                        raise ResumeError(
                            f"{path} is a log of run {logged.run_id!r}, not {config.run_id!r}"
                        )
                    differs = config_difference(config, logged, "the log's")
                    if differs:  # a changed run.json: the log is of another run
                        raise ResumeError(
                            f"refused: --config is not the configuration of the log it "
                            f"continues ({path}): {differs}"
                        )
                    return
        except RecoverError as exc:
            raise ResumeError(str(exc)) from None
    raise ResumeError(f"{path}: no 'run' metadata record: not a run log of this project")


def _copy_log(path: Path, writer: LogWriter, config: RunConfig) -> tuple[Scan, int, int]:
    """Copy the complete messages of ``path`` (the viewing channels are made anew)."""
    scan = Scan()
    channels: dict[int, str] = {}
    skip = {json_topic(keys.world_state(config.run_id)), *VIEW_TOPICS}
    state_key = keys.world_state(config.run_id)
    last_k, last_time = -1, 0
    with open(path, "rb") as f:
        for record in complete_records(f, scan, str(path)):
            topic = getattr(record, "topic", None)
            if topic is not None:  # a channel
                channels[record.id] = topic
            elif hasattr(record, "channel_id"):  # a message
                topic = channels.get(record.channel_id)
                if topic is None or topic in skip:
                    continue
                writer.write(topic, record.log_time, record.data, record.publish_time)
                last_time = max(last_time, record.log_time)
                if topic == state_key:
                    try:
                        last_k = max(last_k, WorldState.decode(record.data).k)
                    except MessageError:
                        pass
    return scan, last_k, last_time
