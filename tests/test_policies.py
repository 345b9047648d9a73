"""RandomPolicy and GreedyQPolicy: per-episode randomness, greedy choice, errors."""

import numpy as np
import pytest

from mtfactors import LakeCrossing
from mtfactors.planning import GreedyQPolicy, RandomPolicy


class TableQ:
    """Q depends on the boat's first coordinate only: argmax = int(b) % 5."""

    def q_values(self, agent_states):
        b = np.asarray(agent_states)[..., 0].astype(int)
        return (np.arange(5) == (b % 5)[..., None]).astype(float)


def states(n):
    return LakeCrossing().sample_initial(0, (n,))


def test_random_policy_uses_each_episode_stream():
    policy = RandomPolicy()
    rngs = [np.random.default_rng(s) for s in range(6)]
    batch = policy.act(states(6), rngs)
    single = [policy.act(states(1), [np.random.default_rng(s)])[0] for s in range(6)]
    np.testing.assert_array_equal(batch, single)
    assert batch.dtype == np.int64 and batch.shape == (6,)


def test_random_policy_is_uniform():
    actions = RandomPolicy().act(states(5000), np.random.default_rng(0))
    counts = np.bincount(actions, minlength=5)
    assert counts.sum() == 5000 and np.all(np.abs(counts - 1000) < 120)


def test_greedy_q_policy_picks_the_argmax_on_the_boat():
    s = states(7)
    s[:, 0, 0] = np.arange(7) + 0.5
    s[:, 1:, 0] = 3.0  # objects are ignored
    np.testing.assert_array_equal(GreedyQPolicy(TableQ()).act(s), np.arange(7) % 5)


def test_bad_inputs():
    with pytest.raises(TypeError, match="q_values"):
        GreedyQPolicy(object())
    with pytest.raises(TypeError, match="domain must provide"):
        RandomPolicy(domain=3)
    with pytest.raises(ValueError, match=r"states must have shape \(B, 41, 5\)"):
        RandomPolicy().act(np.zeros((41, 5)), 0)
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 41, 5\)"):
        GreedyQPolicy(TableQ()).act(np.zeros((2, 40, 5)))
    with pytest.raises(ValueError, match="one Generator per state"):
        RandomPolicy().act(states(3), [np.random.default_rng(0)] * 2)
    with pytest.raises(TypeError, match="numpy.random.Generator objects"):
        RandomPolicy().act(states(2), [0, 1])
