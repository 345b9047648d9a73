"""FittedQ: analytic Q-values on a deterministic chain, the lake's goal, errors."""

import numpy as np
import pytest

from mtfactors import LakeCrossing, LakeParams
from mtfactors.planning import FittedQ, agent_alone_transitions

GAMMA = 0.9
GOAL = 5  # states 0..4 are transient, reaching 5 pays 1 and ends the episode


def chain(repeats=10):
    """Every (state, action) of a 6-state chain, ``repeats`` times.

    Action 1 moves right, action 0 moves left (state 0 stays). Reaching the
    last state pays 1 and is absorbing.
    """
    states = np.tile(np.repeat(np.arange(GOAL, dtype=float), repeats), 2)
    actions = np.repeat([0, 1], GOAL * repeats)
    next_states = np.where(actions == 1, states + 1, np.maximum(states - 1, 0))
    rewards = (next_states == GOAL).astype(float)
    return states[:, None], actions, rewards, next_states[:, None], next_states == GOAL


def analytic_q(iterations=None):
    """Q_k of the chain after k iterations (Q* for k large): reward 1 is
    ``GOAL - 1 - s`` more steps away when moving right from s."""
    s = np.arange(GOAL)
    steps_right = GOAL - 1 - s  # steps after the first right move
    steps_left = 1 + (GOAL - 1 - np.maximum(s - 1, 0))
    right = GAMMA**steps_right
    left = GAMMA**steps_left
    if iterations is not None:
        right = np.where(steps_right < iterations, right, 0.0)
        left = np.where(steps_left < iterations, left, 0.0)
    return np.column_stack([left, right])


def fit_chain(**kwargs):
    params = dict(n_iterations=8, n_estimators=3, min_samples_leaf=1)
    params.update(kwargs)
    return FittedQ(**params, random_state=0).fit_transitions(*chain(), n_actions=2, gamma=GAMMA)


def test_chain_reaches_the_analytic_q_values():
    q = fit_chain()
    np.testing.assert_allclose(q.q_values(np.arange(GOAL, dtype=float)[:, None]), analytic_q(), atol=1e-12)
    np.testing.assert_array_equal(q.greedy_actions(np.arange(GOAL, dtype=float)[:, None]), np.ones(GOAL))


@pytest.mark.parametrize("iterations", [1, 2, 3])
def test_k_iterations_carry_the_reward_k_steps_back(iterations):
    q = fit_chain(n_iterations=iterations)
    np.testing.assert_allclose(q.q_values(np.arange(GOAL, dtype=float)[:, None]), analytic_q(iterations), atol=1e-12)


def test_monitor_records_q_after_every_iteration():
    q = FittedQ(n_iterations=6, n_estimators=2, min_samples_leaf=1, random_state=0).fit_transitions(
        *chain(), n_actions=2, gamma=GAMMA, monitor=[[0.0], [4.0]]
    )
    for k, record in enumerate(q.history_, start=1):
        np.testing.assert_allclose(record["monitor"], analytic_q(k)[[0, 4]], atol=1e-12)
    with pytest.raises(ValueError, match="monitor must be finite states of shape"):
        fit_chain(n_iterations=1).fit_transitions(*chain(), n_actions=2, gamma=GAMMA, monitor=[0.0])


def test_frozen_iterations_continue_the_iteration():
    # Structures from 6 rebuilt iterations separate every state; the frozen
    # iterations then only refresh the leaves and carry the values further.
    q = fit_chain(n_iterations=6, n_frozen_iterations=4)
    np.testing.assert_allclose(q.q_values(np.arange(GOAL, dtype=float)[:, None]), analytic_q(), atol=1e-12)
    assert [h["frozen"] for h in q.history_] == [False] * 6 + [True] * 4
    assert q.history_[-1]["delta"] == 0.0


def test_leaf_size_by_holdout_picks_from_the_grid():
    q = fit_chain(min_samples_leaf=(1, 4, 40), selection_iteration=2)
    assert set(q.validation_mse_) == {1, 4, 40}
    # Leaves of 40 samples must average different states: worse on the holdout.
    assert q.validation_mse_[40] > q.validation_mse_[1]
    assert q.min_samples_leaf_ in (1, 4)


def small_lake_q(**kwargs):
    params = dict(n_samples=6000, n_iterations=3, n_estimators=3, min_samples_leaf=2)
    params.update(kwargs)
    return FittedQ(**params, random_state=3).fit(LakeCrossing())


def test_lake_q_values_shape_and_goal():
    domain = LakeCrossing()
    q = small_lake_q()
    assert q.q_values(np.zeros((7, 5))).shape == (7, 5)
    assert q.q_values(np.zeros((2, 3, 5))).shape == (2, 3, 5)
    assert q.values(np.zeros(5)).shape == ()
    # At the goal's centre every action lands in the goal (Q = 10; leaves of
    # 3 trees on 6000 samples blur it, a single action's value by up to half
    # from seed to seed, their mean by less than 3.5 on 12 seeds of either
    # backend); in the middle of the lake, 3 iterations see nothing.
    centre = np.array([*domain.params.goal, 0.0, 0.0, 0.0])
    assert q.q_values(centre).mean() > 6.0
    np.testing.assert_allclose(q.q_values(np.array([100.0, 100.0, 0.0, 0.0, 0.0])), 0.0, atol=0.2)


def test_same_seed_same_q_whatever_the_threads():
    a = small_lake_q(n_jobs=1)
    b = small_lake_q(n_jobs=2)
    grid = LakeCrossing().sample_uniform(0, (200,))[:, 0, :]
    np.testing.assert_array_equal(a.q_values(grid), b.q_values(grid))


def test_agent_alone_transitions_are_uniform_and_labelled():
    domain = LakeCrossing(LakeParams(noise_std=(0.0,) * 5))
    states, actions, rewards, next_states, absorbing = agent_alone_transitions(domain, domain, 2000, 0)
    assert states.shape == next_states.shape == (2000, 5)
    assert np.all(states >= domain.state_low) and np.all(states <= domain.state_high)
    np.testing.assert_array_equal(next_states, domain.sample_agent_alone(states, actions, 0))
    np.testing.assert_array_equal(rewards, domain.agent_reward(next_states))
    np.testing.assert_array_equal(absorbing, domain.agent_terminal(next_states))
    assert set(np.unique(actions)) == set(range(domain.n_actions))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"n_iterations": 0}, ValueError, "n_iterations"),
        ({"n_estimators": 1.5}, TypeError, "n_estimators"),
        ({"min_samples_leaf": ()}, ValueError, "min_samples_leaf"),
        ({"min_samples_leaf": (1, 0)}, ValueError, "min_samples_leaf"),
        ({"min_samples_leaf": "big"}, TypeError, "min_samples_leaf"),
        ({"validation_fraction": 1.0}, ValueError, "validation_fraction"),
        ({"selection_iteration": 9}, ValueError, "selection_iteration"),
        ({"n_frozen_iterations": -1}, ValueError, "n_frozen_iterations"),
    ],
)
def test_bad_hyperparameters(kwargs, error, match):
    with pytest.raises(error, match=match):
        fit_chain(**kwargs)


def test_bad_transitions_and_use_before_fit():
    states, actions, rewards, next_states, absorbing = chain()
    q = FittedQ(n_iterations=2, n_estimators=2, min_samples_leaf=1)
    with pytest.raises(ValueError, match="next_states must have shape"):
        q.fit_transitions(states, actions, rewards, next_states[:-1], absorbing, n_actions=2, gamma=GAMMA)
    with pytest.raises(ValueError, match=r"actions must be in \[0, 1\]"):
        q.fit_transitions(states, actions + 1, rewards, next_states, absorbing, n_actions=2, gamma=GAMMA)
    with pytest.raises(ValueError, match="action 2 has 0"):
        q.fit_transitions(states, actions, rewards, next_states, absorbing, n_actions=3, gamma=GAMMA)
    with pytest.raises(TypeError, match="absorbing must be a bool"):
        q.fit_transitions(states, actions, rewards, next_states, absorbing * 1, n_actions=2, gamma=GAMMA)
    with pytest.raises(ValueError, match="gamma must be < 1"):
        q.fit_transitions(states, actions, rewards, next_states, absorbing, n_actions=2, gamma=1.0)
    with pytest.raises(ValueError, match="rewards must be finite"):
        q.fit_transitions(states, actions, rewards * np.nan, next_states, absorbing, n_actions=2, gamma=GAMMA)
    with pytest.raises(ValueError, match="not fitted"):
        q.q_values(np.zeros((1, 1)))
    with pytest.raises(TypeError, match="sample_agent_alone"):
        q.fit(object())
    q.fit_transitions(states, actions, rewards, next_states, absorbing, n_actions=2, gamma=GAMMA)
    with pytest.raises(ValueError, match=r"agent_states must have shape \(\.\.\., 1\)"):
        q.q_values(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="agent_states must be finite"):
        q.q_values(np.full((3, 1), np.inf))
