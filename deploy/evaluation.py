"""d(s) for the end-of-run summary: the evaluator's scores of a few periods, or all of them.

The summary shows the first complete period and the last two (is it still falling?);
``--plot`` needs every period. Scoring a period costs about 0.05 s at N = 3 and 0.1-0.5 s
at N = 30 (3 s at N = 1000), so for the summary most of the cost used to be reading the
log: decoding its 3,000 states and 90,000 telemetry messages (N = 30, 3000 steps) takes
longer than scoring three periods. So only the messages of the three periods are decoded
(``summary_messages``: their step is read from the payload's first bytes, without decoding
it), and an in-process run hands them over as it writes them (``SummaryTap``), the first
period scored in a thread while the run goes on. Both give exactly the scores that
``recorder.evaluate.metric.evaluate_log`` gives those periods of the whole log (the cases where they
could differ, such as a missing telemetry message, fall back to decoding everything);
``tests/deploy/test_evaluation.py`` checks it and ``benchmarks/bench_summary.py`` measures
what the summary adds to a run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus import keys
from bus.stopflag import Background
from deploy.summary import Scores
from recorder.errors import RecorderError
from recorder.logfile.log import LogMessage, RunLog, read_log

MAX_EVAL_AGENTS = 1000  # above it, a period takes seconds: say how to score it instead
BIG_LOG_BYTES = 50_000_000  # above it, say that the log is being read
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


class SummaryTap:
    """Keeps, as an in-process run writes its log (``LogWriter``'s ``watch``: states, then
    each step's telemetry), the messages of the periods the summary will show if the run
    completes, and scores the first of them in a thread as soon as its steps are all
    written (the kernels release the GIL, so it runs beside the run on a second core)."""

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self._state, telemetry = _data_topics(config)
        self._topics = {self._state, *telemetry}
        # states 0 .. steps, none missing (checked as they come); none kept if not scored
        total = 0 if config.n_agents > MAX_EVAL_AGENTS else (config.steps + 1) // config.period
        self.periods = sorted({1, total - 1, total} - {0, -1}) if total else []
        self._wanted = _steps_of(self.periods, config.period)
        self._first_end = self.periods[0] * config.period if self.periods else None
        self.messages: list[LogMessage] = []
        self._next = 0  # the step of the next state, while they come in order
        self._regular = True  # every state in step order, each payload's step read
        self.first: Background | None = None

    def __call__(self, topic: str, log_time: int, payload: bytes) -> None:
        if topic not in self._topics:
            return
        k = peek_step(payload)
        if k is None:
            self._regular = False
            return
        if topic == self._state:
            self._regular &= k == self._next
            self._next = k + 1
            if k == self._first_end and self._regular:
                # every message of the first period's steps is written: score it now
                self.first = Background(_score_first, self.config, list(self.messages), name="d(s)")
        if k in self._wanted:
            self.messages.append(LogMessage(topic, log_time, payload))

    def usable(self) -> bool:
        """Whether the run wrote what the tap assumed: the states of steps 0 .. the last,
        in order, and every payload's step could be read."""
        return bool(self.periods) and self._regular and self._next == self.config.steps + 1

    def close(self) -> None:
        """Nothing to wait for: the first period's scoring runs on a daemon thread."""


def _score_first(config: RunConfig, messages: list[LogMessage]):
    """The first period's score from its messages, or None where the messages written
    later could still change it (a step of an agent without its own telemetry)."""
    from recorder.evaluate.metric import complete_periods, run_data, score_period

    log = RunLog(Path("(in-process)"), config, messages)
    run = run_data(log)
    periods = complete_periods(run.ks, run.positions, run.tau, config.period)
    if not periods or periods[0].index != 1 or not _exact_phases(log, periods[0]):
        return None
    return score_period(shape_from_spec(config.shape), periods[0])


def _exact_phases(log: RunLog, period) -> bool:
    """Whether every scored agent of ``period`` reported its phase at each of its steps, so
    that no report outside the messages kept can be the nearest one (``RunLog.phases``)."""
    steps = set(range(period.k0, period.k1 + 1))
    return all(steps <= {t.k for t in log.telemetry(i)} for i in period.agents)


def _chosen(periods: list) -> list:
    return [periods[j] for j in sorted({0, len(periods) - 2, len(periods) - 1} - {-1})]


def _shown_scores(
    log: RunLog,
    expected: list[int] | None,
    whole: Callable[[], RunLog],
    first: Background | None,
    stopped: Callable[[], bool],
) -> list:
    """The scores of the periods the summary shows. ``log`` holds the messages of the
    periods ``expected`` only (None: it is the whole log); if they do not give those
    periods exactly as the whole log would, ``whole()`` is read and scored instead.
    ``first``: the first period's score (or None), being computed."""
    from recorder.evaluate.metric import complete_periods, run_data, score_period

    config = log.config
    run = run_data(log)
    periods = complete_periods(run.ks, run.positions, run.tau, config.period)
    if expected is not None:
        found = [p for p in periods if p.index in expected]
        if [p.index for p in found] != expected or not all(_exact_phases(log, p) for p in found):
            log, expected = whole(), None
            run = run_data(log)
            periods = complete_periods(run.ks, run.positions, run.tau, config.period)
    if not periods:
        raise EvaluationSkipped(
            f"d(s): no complete period (a period is {config.period} steps, 1/eta)"
        )
    chosen = _chosen(periods) if expected is None else found
    early = first.result() if first is not None else None
    if early is not None and chosen[0].index == early.period:
        done, chosen = [early], chosen[1:]
    else:
        done = []
    shape = shape_from_spec(config.shape)

    def one(period):
        if stopped():
            raise EvaluationSkipped("d(s): evaluation stopped")
        return score_period(shape, period)

    jobs = [Background(one, period, name="d(s)") for period in chosen]  # the kernels free the GIL
    return done + [job.result() for job in jobs]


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
    progress: bool = True,
) -> Scores:
    """d(s) of the first and the last two complete periods (every period with ``plot``,
    which is written); EvaluationSkipped naming why there are none. ``tap``: the messages
    that an in-process run handed over as it wrote them (used if the run went as
    planned). ``note`` says what is being done; ``progress``: a bar while every period is
    scored."""
    if plot is None:
        note("d(s): scoring the first and the last two complete periods (--no-eval skips this)")
    else:
        note("d(s): scoring every period for the figure (--no-eval skips this)")
    from recorder.evaluate.metric import metric_topics  # numba: only once d(s) is asked for

    def read(topics=metric_topics) -> RunLog:
        size = path.stat().st_size if path.exists() else 0
        if size > BIG_LOG_BYTES:
            note(f"reading the {size / 1e6:,.0f} MB log for d(s) (--no-eval skips this)")
        return read_log(path, topics=topics)

    try:
        if plot is not None:
            from recorder.evaluate.plots import plot_metric  # matplotlib: only for the figure

            log = read(None)
            _check_size(log.config, path)
            evaluation = _all_periods(log, progress)
            plot_metric([evaluation], plot)
            scores = list(evaluation.scores)
        elif tap is not None and tap.usable():
            log = RunLog(Path(path), tap.config, tap.messages)
            _check_size(log.config, path)
            scores = _shown_scores(log, tap.periods, read, tap.first, stopped)
        else:
            whole = read()
            _check_size(whole.config, path)
            log, expected = whole, None
            subset = summary_messages(whole.messages, whole.config)
            if subset is not None:
                log = RunLog(whole.path, whole.config, subset[0], whole.truncated)
                expected = subset[1]
            scores = _shown_scores(log, expected, lambda: whole, None, stopped)
        config = log.config
    except RecorderError as exc:
        raise EvaluationSkipped(f"d(s) not computed: {exc}") from exc
    finally:
        if tap is not None:
            tap.close()
    shape = shape_from_spec(config.shape)
    scored = [s for s in scores if s.d is not None and s.transform is not None]
    if not scored:
        raise EvaluationSkipped("d(s): no period has an agent with telemetry throughout")
    return Scores(
        periods=tuple((s.period, float(s.d)) for s in scored),
        extent=shape.size / config.eta,  # the formed shape: gamma enlarged 1/eta times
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
