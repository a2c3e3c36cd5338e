"""d(s) on logs where the answer is known, and on a real run."""

import math

import numpy as np
import pytest

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus import keys
from bus.messages import Event, Telemetry, WorldState
from deploy.inproc import run_inproc
from recorder.errors import EvaluationError
from recorder.evaluate.metric import complete_periods, evaluate_log, period_curves, refine, run_data
from recorder.evaluate.similarity import Similarity, agent_distances, fit_similarity, umeyama
from recorder.logfile.log import LogWriter, read_log

TRUTH = Similarity(e=150.0, theta=2.5, x_t=-40.0, y_t=75.0)


def write_log(
    path,
    *,
    n_agents=3,
    steps=300,
    eta=0.01,
    shape="fourier1",
    transform=TRUTH,
    offset=None,
    lost=None,
    telemetry=True,
):
    """A log whose rovers sit exactly at transform(gamma(tau_i(k))) (+ offset(k, i)).

    ``lost`` = (agent, k): from step k on that rover is dead and its agent silent.
    """
    config = RunConfig(
        run_id="syn",
        n_agents=n_agents,
        steps=steps,
        eta=eta,
        shape={"kind": "builtin", "name": shape},
    )
    gamma = shape_from_spec(config.shape)
    tau0 = (0.25 + np.arange(n_agents) / n_agents) % 1.0
    position = None
    with LogWriter(path, config) as log:
        log.write(keys.event("syn"), 0, Event(kind="run-start", k=0).encode())
        for k in range(steps + 1):
            tau = (tau0 + k * eta) % 1.0
            alive = [not (lost and i == lost[0] and k >= lost[1]) for i in range(n_agents)]
            target = transform.apply(gamma.points(tau))
            if offset is not None:
                target = target + np.array([offset(k, i) for i in range(n_agents)])
            position = np.where(np.array(alive)[:, None], target, position)
            t_ns = k * 50_000_000
            state = WorldState(
                k=k,
                t=k * 0.05,
                pos=tuple((float(x), float(y)) for x, y in position),
                psi=(0.0,) * n_agents,
                alive=tuple(alive),
                last_cmd=(k - 1,) * n_agents,
            )
            log.write(keys.world_state("syn"), t_ns, state.encode())
            for i in range(n_agents):
                if telemetry and k < steps and alive[i]:
                    log.write(
                        keys.telemetry("syn", i), t_ns, Telemetry(k=k, tau=float(tau[i])).encode()
                    )
        log.write(keys.event("syn"), steps * 50_000_000, Event(kind="run-end", k=steps).encode())
    return path


def assert_transform(found: Similarity, truth: Similarity, tol: float = 1e-6):
    assert abs(found.e - truth.e) <= tol * truth.e, (found, truth)
    assert abs(math.remainder(found.theta - truth.theta, 2 * math.pi)) <= tol, (found, truth)
    assert abs(found.x_t - truth.x_t) <= tol * truth.e, (found, truth)
    assert abs(found.y_t - truth.y_t) <= tol * truth.e, (found, truth)


# --- the transform -------------------------------------------------------------------------


def test_umeyama_recovers_a_similarity_exactly():
    rng = np.random.default_rng(0)
    g = rng.normal(size=(50, 2))
    assert_transform(umeyama(TRUTH.apply(g), g), TRUTH, 1e-12)


def test_umeyama_does_not_reflect():
    g = np.random.default_rng(1).normal(size=(30, 2))
    mirrored = g * np.array([1.0, -1.0])
    fit = umeyama(mirrored, g)
    assert fit.e < 1.0  # the best rotation of a mirror image shrinks it; no reflection allowed


def test_similarity_round_trip():
    t = Similarity.from_linear(TRUTH.a, TRUTH.b, TRUTH.x_t, TRUTH.y_t)
    assert_transform(t, TRUTH, 1e-14)


# --- synthetic logs with a known answer ------------------------------------------------------


@pytest.mark.parametrize("shape", ["fourier1", "star", "heart"])
def test_an_exact_copy_scores_zero_and_gives_back_the_transform(tmp_path, shape):
    evaluation = evaluate_log(read_log(write_log(tmp_path / "copy.mcap", shape=shape)))
    assert [s.period for s in evaluation.scores] == [1, 2, 3]
    for s in evaluation.scores:
        assert s.d < 1e-9 * TRUTH.e, s
        assert_transform(s.transform, TRUTH)
        assert s.agents == (0, 1, 2) and s.excluded == ()
    assert evaluation.notes == ()


def test_the_scale_is_not_assumed_near_one(tmp_path):
    tiny = Similarity(e=0.02, theta=-1.0, x_t=0.5, y_t=0.25)
    evaluation = evaluate_log(read_log(write_log(tmp_path / "tiny.mcap", transform=tiny)))
    for s in evaluation.scores:
        assert s.d < 1e-9 * tiny.e
        assert_transform(s.transform, tiny)


def test_a_known_offset_gives_a_known_distance(tmp_path):
    """Every rover is off its point by r, alternately to either side of a fixed direction.

    The diagonal coupling gives r. No transform does better: at every step the desired
    point would have to move towards the rover, i.e. an affine function of gamma(tau_k)
    would change sign between consecutive steps, 99 times a lap, while a line meets
    fourier1 at most 6 times; and another coupling pairs a rover with a desired point a
    step (> 2r) away.
    """
    r = 0.3
    direction = np.array([0.6, 0.8])
    gamma = shape_from_spec({"kind": "builtin", "name": "fourier1"})
    steps = np.diff(TRUTH.apply(gamma.points(np.linspace(0, 1, 101))), axis=0)
    assert np.min(np.hypot(*steps.T)) > 2 * r  # the premise
    path = write_log(tmp_path / "offset.mcap", offset=lambda k, i: (-1) ** k * r * direction)
    for s in evaluate_log(read_log(path)).scores:
        assert abs(s.d - r) < 1e-6 * r, s
        assert all(abs(v - r) < 1e-6 * r for v in s.per_agent.values())
        assert_transform(s.transform, TRUTH, 1e-5)


def test_a_lost_agent_is_left_out_of_its_periods(tmp_path):
    path = write_log(tmp_path / "lost.mcap", steps=400, lost=(2, 150))
    evaluation = evaluate_log(read_log(path))
    agents = [s.agents for s in evaluation.scores]
    assert agents == [(0, 1, 2), (0, 1), (0, 1), (0, 1)]
    assert [s.excluded for s in evaluation.scores] == [(), (2,), (2,), (2,)]
    assert all(s.d < 1e-9 * TRUTH.e for s in evaluation.scores)
    assert any("period 2: agents [2] left out" in note for note in evaluation.notes)
    assert set(evaluation.scores[1].per_agent) == {0, 1}


def test_only_complete_periods_count(tmp_path):
    evaluation = evaluate_log(read_log(write_log(tmp_path / "p.mcap", steps=250)))
    assert [(s.period, s.k0, s.k1) for s in evaluation.scores] == [(1, 0, 99), (2, 100, 199)]


def test_a_missing_state_drops_its_period():
    ks = np.array([k for k in range(300) if k != 150])
    pos = np.zeros((len(ks), 2, 2))
    tau = np.zeros((len(ks), 2))
    assert [p.index for p in complete_periods(ks, pos, tau, 100)] == [1, 3]


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(steps=60), "fewer than one complete period"),
        (dict(telemetry=False), "telemetry channel for any agent"),
    ],
)
def test_logs_that_cannot_be_scored_are_named(tmp_path, kwargs, match):
    log = read_log(write_log(tmp_path / "bad.mcap", **kwargs))
    with pytest.raises(EvaluationError, match=match):
        evaluate_log(log)


def test_a_log_without_states_is_named(tmp_path):
    config = RunConfig(run_id="empty", n_agents=3)
    with LogWriter(tmp_path / "empty.mcap", config) as log:
        log.write(keys.telemetry("empty", 0), 0, Telemetry(k=0, tau=0.0).encode())
    with pytest.raises(EvaluationError, match="world/state channel"):
        run_data(read_log(tmp_path / "empty.mcap"))


# --- resampling ------------------------------------------------------------------------------


def test_resampling_both_curves_lifts_the_half_step_floor():
    """The rover passes exactly along gamma but half a step out of phase (ends aligned)."""
    gamma = shape_from_spec({"kind": "builtin", "name": "fourier1"})
    eta, steps = 0.01, 100
    tau = (0.1 + eta * np.arange(steps)) % 1.0
    shifted = tau.copy()
    shifted[1:-1] += eta / 2
    positions = TRUTH.apply(gamma.points(shifted))[None]
    coarse = agent_distances(*period_curves(gamma, positions, tau[None]), TRUTH)[0]
    # the desired curve alone made finer: the floor stays
    fine_desired = TRUTH.apply(gamma.points(refine(tau[None, :, None], 8)[..., 0]))
    from recorder.evaluate.frechet import frechet

    desired_only = frechet(positions[0], fine_desired[0])
    both = agent_distances(*period_curves(gamma, positions, tau[None], 8), TRUTH)[0]
    assert desired_only > 0.95 * coarse
    assert both < 0.2 * coarse


def test_resampled_an_exact_copy_scores_its_chords(tmp_path):
    """Resampled, the rover's path is its straight moves: an exact copy at the samples
    is then off the curve by the chords' sagitta, and by no more."""
    evaluation = evaluate_log(read_log(write_log(tmp_path / "copy.mcap")), resample=4)
    assert evaluation.resample == 4
    run = evaluation.run
    gamma = shape_from_spec(run.config.shape)
    for s, period in zip(evaluation.scores, complete_periods(run.ks, run.positions, run.tau, 100)):
        traj, g = period_curves(gamma, period.positions, period.tau, 4)
        sagitta = float(np.max(np.hypot(*(traj - TRUTH.apply(g)).T)))
        assert 0 < s.d <= sagitta + 1e-9, (s.d, sagitta)
        assert abs(s.transform.e / TRUTH.e - 1) < 0.01


def test_resample_must_be_a_positive_integer():
    gamma = shape_from_spec({"kind": "builtin", "name": "circle"})
    with pytest.raises(EvaluationError, match="resample"):
        period_curves(gamma, np.zeros((1, 5, 2)), np.zeros((1, 5)), 0)


# --- the search ------------------------------------------------------------------------------


def test_the_search_never_ends_above_its_start_and_is_reproducible():
    rng = np.random.default_rng(4)
    gamma = shape_from_spec({"kind": "builtin", "name": "fourier2"})
    tau = (np.arange(3)[:, None] / 3 + 0.01 * np.arange(100)) % 1.0
    traj = TRUTH.apply(gamma.points(tau)) + rng.normal(scale=8.0, size=(3, 100, 2))
    x, g = period_curves(gamma, traj, tau)
    fit = fit_similarity(x, g)
    assert fit.d <= fit.d_start
    assert fit.d == fit_similarity(x, g).d
    assert math.isclose(fit.d, float(np.mean(fit.per_agent)))
    with pytest.raises(EvaluationError, match="effort"):
        fit_similarity(x, g, effort=0)


def test_more_effort_searches_more():
    gamma = shape_from_spec({"kind": "builtin", "name": "fourier3"})
    tau = (np.arange(3)[:, None] / 3 + 0.01 * np.arange(100)) % 1.0
    wobble = 6.0 * np.sin(np.arange(100) * 0.7)[None, :, None]
    x, g = period_curves(gamma, TRUTH.apply(gamma.points(tau)) + wobble, tau)
    little, much = fit_similarity(x, g, effort=0.1), fit_similarity(x, g, effort=2.0)
    assert much.evaluations > 2 * little.evaluations
    assert much.d <= little.d * (1 + 1e-8)


# --- a real run --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("real") / "m1.mcap"
    config = RunConfig(run_id="t", n_agents=3, method=1, steps=1000, seed=1)
    run_inproc(config, path, viewing=False)  # scored with them: test_launcher.py, --plot
    return read_log(path)


def test_a_method_1_run_converges_then_stays_flat(real_log):
    evaluation = evaluate_log(real_log)
    d = [s.d for s in evaluation.scores]
    assert len(d) == 10
    assert d[0] > d[1] > d[2] > d[3]  # falls over the first periods
    assert d[0] > 3 * d[-1]
    assert max(d[4:]) - min(d[4:]) < 0.02 * d[-1]  # then flat
    for s in evaluation.scores[3:]:
        assert 90 < s.transform.e < 110  # gamma enlarged about 1/eta times
    assert evaluation.scores[-1].evaluations > 1000


def test_threads_do_not_change_the_result(real_log):
    one = evaluate_log(real_log, workers=1, effort=0.2).scores
    two = evaluate_log(real_log, workers=2, effort=0.2).scores
    assert [s.to_dict() for s in one] == [s.to_dict() for s in two]
