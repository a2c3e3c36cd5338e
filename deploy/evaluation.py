"""d(s) for the end-of-run summary: the evaluator's scores of a few periods, or all of them.

The summary shows the first complete period and the last two (is it still falling?);
``--plot`` needs every period. Scoring a period costs about 0.05 s at N = 3 and 0.1-0.5 s
at N = 30 (3 s at N = 1000), so for the summary most of the cost used to be reading the
log: decoding its 3,000 states and 90,000 telemetry messages (N = 30, 3000 steps) takes
longer than scoring three periods. So only the messages of the three periods are decoded
(``summary_messages``: their step is read from the payload's first bytes, without decoding
it). An in-process run hands them over as it writes them (``SummaryTap``), and a swarm's
log is followed as the recorder writes it (``FollowedLog``, through the message indexes
after each chunk: ``recorder.logfile.follow``), each period scored as soon as it is
written (``LocalScoring`` on threads here, or ``deploy.scorer.ScorerProcess`` in a
process of its own). Otherwise a finished log's are found through its summary's indexes
(``indexed_summary_messages``: 0.19 s for the 26 MB log of a 3000-step swarm of 30, where
reading it whole and picking them took 0.58 s). All give exactly the scores that
``recorder.evaluate.metric.evaluate_log`` gives those periods of the whole log (the cases
where they could differ, such as a missing telemetry message, fall back to decoding
everything); ``tests/deploy/test_evaluation.py`` checks it and
``benchmarks/bench_summary.py`` measures what the summary adds to a run.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus import keys
from bus.stopflag import Background
from deploy.summary import Scores
from recorder.errors import RecorderError
from recorder.logfile.follow import LogFollower
from recorder.logfile.indexed import IndexedLog, NotIndexed
from recorder.logfile.log import LogMessage, LogReader, RunLog, read_log

MAX_EVAL_AGENTS = 1000  # above it, a period takes seconds: say how to score it instead
BIG_LOG_BYTES = 50_000_000  # above it, say that the log is being read
FOLLOW_SECONDS = 0.05  # how often a followed log is looked at for what has been written
_INT = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8}  # msgpack's unsigned integers: bytes that follow


class EvaluationSkipped(Exception):
    """d(s) cannot be computed for this log; the message says why."""


def peek_step(payload: bytes) -> int | None:
    """The step k of a state or telemetry payload (a msgpack map whose first key is "k",
    as ``bus.messages`` writes them) without decoding it; None for any other layout."""
    if len(payload) < 4 or not 0x80 <= payload[0] <= 0x8F or payload[1:3] != b"\xa1k":
        return None
    first = payload[3]
    if first < 0x80:
        return first
    size = _INT.get(first)
    if size is None or len(payload) < 4 + size:
        return None
    return int.from_bytes(payload[4 : 4 + size], "big")


def peek_steps(heads: np.ndarray, sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``peek_step`` of many payloads at once, from their first 12 bytes (``heads``, one row
    a payload, zeros past its end) and their sizes: (whether it reads, the step there)."""
    first = heads[:, 3]
    layout = (sizes >= 4) & (heads[:, 0] >= 0x80) & (heads[:, 0] <= 0x8F)
    layout &= (heads[:, 1] == 0xA1) & (heads[:, 2] == ord("k"))
    read = layout & (first < 0x80)
    step = np.where(read, first, 0).astype(np.uint64)
    for code, size in _INT.items():
        here = layout & (first == code) & (sizes >= 4 + size)
        if not here.any():
            continue
        value = np.zeros(len(heads), np.uint64)
        for byte in range(size):  # big-endian
            value = (value << np.uint64(8)) | heads[:, 4 + byte].astype(np.uint64)
        step = np.where(here, value, step)
        read |= here
    return read, step


def shown_periods(ks: Iterable[int], period: int, steps: int) -> list[int]:
    """The indexes s of the first and the last two complete periods, given the steps of
    the states present (steps beyond the run's last are not counted), as
    ``recorder.evaluate.metric.complete_periods`` counts them."""
    present = {k for k in ks if 0 <= k <= steps}
    if not present:
        return []
    complete = [
        s
        for s in range(1, max(present) // period + 2)
        if all(k in present for k in range((s - 1) * period, s * period))
    ]
    return sorted({*complete[:1], *complete[-2:]})


def _steps_of(periods: list[int], period: int) -> set[int]:
    return {k for s in periods for k in range((s - 1) * period, s * period)}


def _data_topics(config: RunConfig) -> tuple[str, set[str]]:
    run = config.run_id
    return keys.world_state(run), {keys.telemetry(run, i) for i in range(config.n_agents)}


def _summary_topics(config: RunConfig) -> set[str]:
    state, telemetry = _data_topics(config)
    return {state, *telemetry}


def summary_messages(
    messages: list[LogMessage], config: RunConfig
) -> tuple[list[LogMessage], list[int]] | None:
    """(the state and telemetry messages of the periods the summary shows, in file order;
    those periods); None if a state's step cannot be read without decoding it."""
    state, telemetry = _data_topics(config)
    steps = [peek_step(m.data) for m in messages if m.topic == state]
    if any(k is None for k in steps):
        return None
    shown = shown_periods(steps, config.period, config.steps)
    wanted = _steps_of(shown, config.period)
    kept = []
    for m in messages:
        if m.topic == state or m.topic in telemetry:
            k = peek_step(m.data)
            if k is None or k in wanted:
                kept.append(m)
    return kept, shown


def indexed_summary_messages(path: Path) -> tuple[RunLog, list[int]] | None:
    """``summary_messages`` of the whole log at ``path``, found through its indexes
    (``recorder.logfile.indexed``): (a log of those messages, the periods); None where the
    indexes cannot give them (a log cut short, say) or a state's step cannot be read
    without decoding it. LogError if it is not a run log."""
    try:
        found = IndexedLog(path, _summary_topics, head=12)
    except NotIndexed:
        return None
    config = found.config
    state = _data_topics(config)[0]
    read, step = peek_steps(found.heads, found.size)
    states = np.array([t == state for t in found.topics], bool)[found.topic]
    if not read[states].all():
        return None
    shown = shown_periods(step[states].tolist(), config.period, config.steps)
    wanted = np.fromiter(_steps_of(shown, config.period), np.uint64)
    kept = found.messages(~read | np.isin(step, wanted))
    return RunLog(found.path, config, kept), shown


@dataclass(frozen=True)
class Kept:
    """What a ``SummaryTap`` kept of a run that went as planned: the messages of the
    periods the summary shows, in file order, and those periods."""

    config: RunConfig
    messages: list[LogMessage]
    periods: list[int]


class Scoring(Protocol):
    """What scores the summary's periods: ``LocalScoring`` here, or
    ``deploy.scorer.ScorerProcess``."""

    used_early: tuple[int, ...]  # after ``scores``: the periods whose early score it used

    def period(self, config: RunConfig, messages: list[LogMessage], index: int) -> None:
        """Score period ``index`` from ``messages``, every message of its steps."""

    def scores(self, path: Path, kept: Kept | None, stopped: Callable[[], bool]) -> Scores:
        """d(s) of the periods the summary shows."""


class LocalScoring:
    """Scores the summary's periods in this process: each period handed over early
    (``period``) on a daemon thread as soon as it comes (the kernels release the GIL, so
    it runs beside the run on a second core), the rest when ``scores`` is asked for.
    ``deploy.scorer.ScorerProcess`` does the same in a process of its own."""

    def __init__(self) -> None:
        self._early: dict[int, Background] = {}
        self.used_early: tuple[int, ...] = ()  # the periods whose early score was used

    def period(self, config: RunConfig, messages: list[LogMessage], index: int) -> None:
        """Score period ``index`` from ``messages``, every message of its steps."""
        self._early[index] = Background(score_early, config, messages, index, name="d(s)")

    def scores(
        self, path: Path, kept: Kept | None, stopped: Callable[[], bool] = lambda: False
    ) -> Scores:
        """d(s) of the periods the summary shows: from ``kept`` where it gives them
        exactly as the whole log would, else from the log at ``path``; EvaluationSkipped
        naming why there are none."""
        early = {s: job.result() for s, job in self._early.items()}
        scores, self.used_early = summary_scores(path, kept, early, stopped)
        return scores


class SummaryTap:
    """Keeps, as an in-process run writes its log (``LogWriter``'s ``watch``: states, then
    each step's telemetry), the messages of the periods the summary will show if the run
    completes, and hands each of those periods to ``scoring`` as soon as its steps are
    all written."""

    def __init__(self, config: RunConfig, scoring: Scoring | None = None) -> None:
        self.config = config
        self.scoring = scoring if scoring is not None else LocalScoring()
        self._state = _data_topics(config)[0]
        self.topics = frozenset(_summary_topics(config))  # the topics it takes
        # states 0 .. steps, none missing (checked as they come); none kept if not scored
        total = 0 if config.n_agents > MAX_EVAL_AGENTS else (config.steps + 1) // config.period
        self.periods = sorted({1, total - 1, total} - {0, -1}) if total else []
        self._wanted = _steps_of(self.periods, config.period)
        self._wanted_steps = np.fromiter(self._wanted, np.uint64, len(self._wanted))
        self._starts = {(s - 1) * config.period: s for s in self.periods}
        self._ends = {s * config.period: s for s in self.periods}
        self._marks: dict[int, int] = {}  # period -> index of its first message
        self.messages: list[LogMessage] = []
        self._next = 0  # the step of the next state, while they come in order
        self._regular = True  # every state in step order, each payload's step read

    def __call__(self, topic: str, log_time: int, payload: bytes) -> None:
        if topic not in self.topics:
            return
        k = peek_step(payload)
        if k is None:
            self._regular = False
            return
        if topic == self._state:
            self._regular &= k == self._next
            self._next = k + 1
            ended = self._ends.get(k)
            if ended is not None and self._regular and ended in self._marks:
                # every message of the period's steps is written: score it now
                batch = self.messages[self._marks[ended] :]
                self.scoring.period(self.config, batch, ended)
            if k in self._starts:
                self._marks[self._starts[k]] = len(self.messages)
        if k in self._wanted:
            self.messages.append(LogMessage(topic, log_time, payload))

    def select(
        self, topics: list[str], numbers: np.ndarray, heads: np.ndarray, sizes: np.ndarray
    ) -> np.ndarray:
        """Which messages of a batch (``recorder.logfile.follow``: their topics' numbers in
        ``topics``, their payloads' first 12 bytes and sizes) the tap must be given: its
        states, and its telemetry whose step it keeps or cannot be read (the others it
        would pass over)."""
        read, step = peek_steps(heads, sizes)
        mine = np.array([t in self.topics for t in topics], bool)[numbers]
        state = np.array([t == self._state for t in topics], bool)[numbers]
        return mine & (state | ~read | np.isin(step, self._wanted_steps))

    def kept(self) -> Kept | None:
        """The messages kept, if the run wrote what the tap assumed: the states of steps
        0 .. the last, in order, and every payload's step could be read; else None."""
        usable = bool(self.periods) and self._regular and self._next == self.config.steps + 1
        return Kept(self.config, self.messages, self.periods) if usable else None


class FollowedLog:
    """A swarm's log fed to a ``SummaryTap`` as the recorder writes it, on a thread
    (``recorder.logfile.follow``, every ``poll`` seconds): the tap hands each of the
    summary's periods to ``scoring`` as its steps come, as an in-process run's tap does,
    so that only the last is left to score when the run ends."""

    def __init__(
        self, config: RunConfig, path: Path, scoring: Scoring, poll: float = FOLLOW_SECONDS
    ) -> None:
        self.tap = SummaryTap(config, scoring)
        self.path = Path(path)
        self._poll = poll
        self._done = threading.Event()
        self._job = Background(self._follow, name="follow")

    def kept(self) -> Kept | None:
        """Once the recorder has finished the log: what the tap kept, if the log was read
        to its end and is this run's (else None: it is to be read again)."""
        self._done.set()
        return self.tap.kept() if self._job.result() else None

    def _follow(self) -> bool:
        """Feed the tap until the log's end is read (True) or the end of the run has been
        asked for without it (False)."""
        follower = None
        try:
            while True:
                ending = self._done.is_set()
                if follower is None and self.path.exists():
                    follower = LogFollower(self.path, self.tap.topics)
                if follower is not None:
                    for m in follower.read(functools.partial(self.tap.select, follower.topics)):
                        self.tap(m.topic, m.log_time, m.data)
                    if follower.finished:  # is it still the log at ``path``, at the end?
                        self._done.wait()
                        same = follower.is_at(self.path)
                        return same and LogReader(self.path).config == self.tap.config
                if ending:
                    return False
                self._done.wait(self._poll)
        except (RecorderError, OSError):  # NotIndexed, say: the log is read again
            return False
        finally:
            if follower is not None:
                follower.close()


def score_early(config: RunConfig, messages: list[LogMessage], index: int):
    """Period ``index``'s score from the messages of its steps, or None where the messages
    of other steps could still change it (a step of a live agent without its report)."""
    from recorder.evaluate.metric import complete_periods, run_data, score_period

    log = RunLog(Path("(in-process)"), config, messages)
    try:
        run = run_data(log)
    except RecorderError:  # no state, or no agent's telemetry, among them: not this way
        return None
    periods = complete_periods(run.ks, run.positions, run.tau, config.period)
    if [p.index for p in periods] != [index] or not _exact_phases(log, periods[0]):
        return None
    return score_period(shape_from_spec(config.shape), periods[0])


def _exact_phases(log: RunLog, period) -> bool:
    """Whether every agent reported its phase at each step of ``period`` at which its rover
    is alive, so that no report outside the messages kept can be the nearest one
    (``RunLog.phases``): the period's phases, and so its agents, are the whole log's."""
    alive = {s.k: s.alive for s in log.states() if period.k0 <= s.k <= period.k1}
    reported = [{t.k for t in log.telemetry(i)} for i in range(log.config.n_agents)]
    for k in range(period.k0, period.k1 + 1):
        flags = alive.get(k)
        if any((flags is None or flags[i]) and k not in ks for i, ks in enumerate(reported)):
            return False
    return True


def _chosen(periods: list) -> list:
    return [periods[j] for j in sorted({0, len(periods) - 2, len(periods) - 1} - {-1})]


def summary_scores(
    path: Path,
    kept: Kept | None,
    early: dict[int, object],
    stopped: Callable[[], bool] = lambda: False,
) -> tuple[Scores, tuple[int, ...]]:
    """(d(s) of the periods the summary shows, the periods of ``early`` used). ``kept``:
    the messages of those periods (None: the log at ``path`` is read, and only its
    messages of those periods decoded); if they do not give the periods exactly as the
    whole log would, the whole log is scored. ``early``: scores already computed (None
    where they could not be), by period. EvaluationSkipped naming why there are none."""
    from recorder.evaluate.metric import metric_topics, score_period

    if kept is not None and all(early.get(s) is not None for s in kept.periods):
        # each scored from every message of its steps, and exact: the whole log's periods
        _check_size(kept.config, path)
        return _scores_of(kept.config, [early[s] for s in kept.periods]), tuple(kept.periods)
    try:
        if kept is not None:
            _check_size(kept.config, path)
            log, expected = RunLog(Path(path), kept.config, kept.messages), kept.periods
        else:
            _check_size(LogReader(path).config, path)
            log, expected = _summary_log(path)
        chosen = _shown_periods(log, expected)
        if chosen is None:  # the periods depend on messages of other steps
            log = read_log(path, topics=metric_topics)
            chosen = _shown_periods(log, None)
    except RecorderError as exc:
        raise EvaluationSkipped(f"d(s) not computed: {exc}") from exc
    config = log.config
    used = tuple(p.index for p in chosen if early.get(p.index) is not None)
    shape = shape_from_spec(config.shape)

    def one(period):
        if stopped():
            raise EvaluationSkipped("d(s): evaluation stopped")
        return score_period(shape, period)

    # the kernels free the GIL: the periods are scored side by side
    jobs = {p.index: Background(one, p, name="d(s)") for p in chosen if p.index not in used}
    scores = [early[p.index] if p.index in used else jobs[p.index].result() for p in chosen]
    return _scores_of(config, scores), used


def _summary_log(path: Path) -> tuple[RunLog, list[int] | None]:
    """(the messages of the periods the summary shows, those periods), through the log's
    indexes or else from the whole log read; (the whole log, None) where the messages of
    those periods cannot be picked out without decoding them."""
    from recorder.evaluate.metric import metric_topics

    subset = indexed_summary_messages(path)
    if subset is not None:
        return subset
    whole = read_log(path, topics=metric_topics)
    picked = summary_messages(whole.messages, whole.config)
    if picked is None:
        return whole, None
    return RunLog(whole.path, whole.config, picked[0], whole.truncated), picked[1]


def _shown_periods(log: RunLog, expected: list[int] | None) -> list | None:
    """The periods of ``log`` that the summary shows; None if ``log`` holds the messages of
    the periods ``expected`` only and they do not give those periods as the whole log
    would. EvaluationSkipped if there is no complete period."""
    from recorder.evaluate.metric import complete_periods, run_data

    config = log.config
    run = run_data(log)
    periods = complete_periods(run.ks, run.positions, run.tau, config.period)
    if expected is not None:
        found = [p for p in periods if p.index in expected]
        if [p.index for p in found] != expected or not all(_exact_phases(log, p) for p in found):
            return None
        return found
    if not periods:
        raise EvaluationSkipped(
            f"d(s): no complete period (a period is {config.period} steps, 1/eta)"
        )
    return _chosen(periods)


def _all_periods(log: RunLog, progress: bool):
    """Every period scored, with a progress bar on stderr."""
    import sys

    from tqdm import tqdm

    from recorder.evaluate.metric import evaluate_log

    bar = tqdm(total=0, unit="period", desc="d(s)", file=sys.stderr, disable=not progress)
    try:
        return evaluate_log(
            log, on_periods=lambda n: bar.reset(total=n), on_score=lambda _s: bar.update()
        )
    finally:
        bar.close()


def quick_scores(
    path: Path,
    *,
    plot: Path | None = None,
    note: Callable[[str], None] = print,
    stopped: Callable[[], bool] = lambda: False,
    tap: SummaryTap | None = None,
    scoring: Scoring | None = None,
    progress: bool = True,
) -> Scores:
    """d(s) of the first and the last two complete periods (every period with ``plot``,
    which is written); EvaluationSkipped naming why there are none. ``tap``: the messages
    that an in-process run handed over as it wrote them (used if the run went as
    planned), scored by its ``scoring``; else by ``scoring`` (default: in this process).
    ``note`` says what is being done; ``progress``: a bar while every period is scored."""
    kept = tap.kept() if tap is not None and plot is None else None
    shown = "the first and the last two complete periods"
    if plot is not None:
        shown = "every period for the figure"
    note(f"d(s): scoring {shown} (--no-eval skips this)")
    size = path.stat().st_size if path.exists() else 0
    if kept is None and size > BIG_LOG_BYTES:
        note(f"reading the {size / 1e6:,.0f} MB log for d(s) (--no-eval skips this)")
    if plot is not None:
        return _plotted(path, plot, progress)
    if scoring is None:
        scoring = tap.scoring if tap is not None else LocalScoring()
    return scoring.scores(path, kept, stopped)


def _plotted(path: Path, plot: Path, progress: bool) -> Scores:
    """Every period scored, drawn into ``plot`` and returned."""
    from recorder.evaluate.plots import plot_metric  # matplotlib: only for the figure

    try:
        log = read_log(path)
        _check_size(log.config, path)
        evaluation = _all_periods(log, progress)
    except RecorderError as exc:
        raise EvaluationSkipped(f"d(s) not computed: {exc}") from exc
    plot_metric([evaluation], plot)
    return _scores_of(log.config, list(evaluation.scores))


def _scores_of(config: RunConfig, scores: list) -> Scores:
    """The summary's record of ``scores`` (the periods with a score); EvaluationSkipped if
    none has one."""
    scored = [s for s in scores if s.d is not None and s.transform is not None]
    if not scored:
        raise EvaluationSkipped("d(s): no period has an agent with telemetry throughout")
    return Scores(
        periods=tuple((s.period, float(s.d)) for s in scored),
        extent=shape_from_spec(config.shape).size / config.eta,  # gamma enlarged 1/eta times
        alpha=config.alpha,
        steps=config.steps,
        period_steps=config.period,
    )


def _check_size(config: RunConfig, path: Path) -> None:
    if config.n_agents > MAX_EVAL_AGENTS:
        raise EvaluationSkipped(
            f"d(s) not computed above {MAX_EVAL_AGENTS} agents (seconds a period): "
            f"python -m recorder.evaluate {path}"
        )
