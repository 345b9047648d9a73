"""Domains whose actions are not all legal: every policy picks legal actions only; a rollout policy and a zero
Q-function for episodes that end within the lookahead's depth."""

import numpy as np
import pytest

from mtfactors.envs import Herding
from mtfactors.planning import GreedyQPolicy, LookaheadPolicy, RandomPolicy, ZeroQ, evaluate


class Fenced(Herding):
    """The herding task where the dog may not walk left on the first ten cells, nor stay on the last ten."""

    def legal_actions(self, states):
        p = np.asarray(states)[..., 0, 0]
        legal = np.ones(p.shape + (3,), dtype=bool)
        legal[..., 0] = p >= 10
        legal[..., 1] = p < self.n_cells - 10
        return legal


FENCED = Fenced()


class Constant:
    """A Q-function that prefers action 0, then 1: greedy picks an illegal action whenever it can."""

    def q_values(self, agent_states):
        return np.broadcast_to([2.0, 1.0, 0.0], np.shape(agent_states)[:-1] + (3,)).copy()


def states_on(cells):
    states = FENCED.sample_initial(np.random.default_rng(0), (len(cells),))
    states[:, 0, 0] = cells
    return states


def test_the_random_policy_draws_legal_actions_uniformly():
    states = states_on([2.0] * 3000 + [35.0] * 3000)
    actions = RandomPolicy(FENCED).act(states, np.random.default_rng(1))
    near, far = actions[:3000], actions[3000:]
    assert set(near) == {1, 2} and set(far) == {0, 2}
    assert abs((near == 1).mean() - 0.5) < 0.05 and abs((far == 0).mean() - 0.5) < 0.05
    # one Generator per episode: the same actions as the episodes one by one
    rngs = [np.random.default_rng(seed) for seed in range(6)]
    batch = RandomPolicy(FENCED).act(states[::1000], rngs)
    rngs = [np.random.default_rng(seed) for seed in range(6)]
    alone = [RandomPolicy(FENCED).act(states[i * 1000:i * 1000 + 1], [rngs[i]])[0] for i in range(6)]
    np.testing.assert_array_equal(batch, alone)
    probabilities = RandomPolicy(FENCED).action_probabilities(states[[0, 3000]])
    np.testing.assert_allclose(probabilities, [[0, 0.5, 0.5], [0.5, 0, 0.5]])


def test_greedy_and_lookahead_never_pick_an_illegal_action():
    states = states_on([2.0, 5.0, 20.0, 35.0, 38.0])
    greedy = GreedyQPolicy(Constant(), FENCED).act(states)
    np.testing.assert_array_equal(greedy, [1, 1, 0, 0, 0])
    lookahead = LookaheadPolicy(FENCED, Constant(), depth=3, n_rollouts=2, domain=FENCED)
    scores = lookahead.scores(states, np.random.default_rng(0))
    assert np.isneginf(scores[0, 0]) and np.isneginf(scores[3, 1]) and np.isfinite(scores[2]).all()
    actions = lookahead.act(states, np.random.default_rng(0))
    legal = FENCED.legal_actions(states)
    assert legal[np.arange(5), actions].all()
    result = evaluate(lookahead, n_episodes=3, max_steps=40, random_state=2, domain=FENCED)
    assert np.isfinite(result["value"])


def test_a_rollout_policy_with_a_zero_q_function():
    states = states_on([2.0, 20.0, 35.0])
    policy = LookaheadPolicy(FENCED, ZeroQ(3), depth=4, n_rollouts=3, domain=FENCED,
                             rollout_policy=RandomPolicy(FENCED))
    rngs = [np.random.default_rng(seed) for seed in range(3)]
    batch = policy.scores(states, rngs)
    rngs = [np.random.default_rng(seed) for seed in range(3)]
    alone = np.concatenate([policy.scores(states[i:i + 1], [rngs[i]]) for i in range(3)])
    np.testing.assert_array_equal(batch, alone)  # each episode decides from its own stream
    assert np.isneginf(batch[0, 0]) and np.isneginf(batch[2, 1])
    np.testing.assert_array_equal(ZeroQ(3).q_values(np.zeros((2, 5, 2))), np.zeros((2, 5, 3)))
    with pytest.raises(TypeError, match="rollout_policy must provide action_probabilities"):
        LookaheadPolicy(FENCED, ZeroQ(3), domain=FENCED, rollout_policy=object())
    with pytest.raises(ValueError, match="n_actions must be"):
        ZeroQ(0)


def test_a_bad_legal_actions_is_refused():
    class Broken(Herding):
        def legal_actions(self, states):
            return np.ones(np.shape(states)[:-2] + (2,), dtype=bool)

    with pytest.raises(ValueError, match=r"domain.legal_actions must return bools of shape \(1, 3\)"):
        RandomPolicy(Broken()).act(Broken().sample_initial(0, (1,)), 0)
