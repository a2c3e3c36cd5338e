"""The launcher's words for lost and refused agents (deploy.summary), and exit status 3."""

from deploy.summary import EXIT_LOST_AGENTS, RunReport, losses_line, outcome, refused_line

WORLD = {"outcome": "complete", "steps": 100, "lost": [], "moved": True}


def report(**world):
    return RunReport(n_agents=3, planned=100, log="x.mcap", world={**WORLD, **world},
                     world_status=0)  # fmt: skip


def test_a_run_that_lost_an_agent_has_its_own_exit_status_and_names_it():
    losses = [{"agent": 1, "k": 40, "kind": "agent-timeout", "rejoined": 52},
              {"agent": 2, "k": 60, "kind": "agent-lost", "rejoined": None}]  # fmt: skip
    result = outcome(report(losses=losses, lost=[2]))
    assert (result.status, result.headline) == (EXIT_LOST_AGENTS, "done, with lost agents")
    assert losses_line({"losses": losses}) == (
        "lost agents: 1 at step 40 (agent-timeout), back at step 52; "
        "2 at step 60 (agent-lost), not back"
    )
    assert outcome(report()).status == 0 and losses_line(WORLD) is None


def test_an_agent_lost_at_the_end_without_losses_is_still_named():
    assert outcome(report(lost=[0])).status == EXIT_LOST_AGENTS
    assert losses_line({"lost": [0], "losses": ["junk"]}) == "lost agents: 0, not back"


def test_refused_second_agents_are_named():
    assert refused_line({"refused": {"2": 1}}) == "refused: a second agent 2 (1x)"
    assert refused_line(WORLD) is None and refused_line({"refused": "x"}) is None
