"""LookaheadPolicy: known best actions on a deterministic toy, rollout rules, batching."""

import numpy as np
import pytest

from mtfactors import LakeCrossing, LakeParams
from mtfactors.planning import FittedQ, GreedyQPolicy, LookaheadPolicy

GAMMA = 0.9
MOVES = np.array([0.0, 1.0, -1.0])  # action 0 stays, 1 goes up, 2 goes down


class Line:
    """A 1-d toy domain: factor 0 is the agent's position, factor 1 an inert
    object. Reaching 3 pays +1, reaching -1 pays -1; both end the episode."""

    n_factors, factor_dim, n_actions, gamma = 2, 1, 3, GAMMA

    def reward(self, states, actions, next_states):
        x = next_states[..., 0, 0]
        return np.where(x >= 3, 1.0, np.where(x <= -1, -1.0, 0.0))

    def terminal(self, next_states):
        x = next_states[..., 0, 0]
        return (x >= 3) | (x <= -1)


class LineModel:
    """Deterministic dynamics of :class:`Line`; records the calls."""

    n_type_samples = 1

    def __init__(self):
        self.calls = []

    def sample_next(self, states, actions, rng, *, type_sample=None):
        self.calls.append((np.array(actions), type_sample))
        out = np.array(states, dtype=float)
        out[..., 0, 0] += MOVES[actions]
        return out


class LinearQ:
    """Q(x, a) = sign * (x + move(a)): a guide up (+1) or down (-1)."""

    def __init__(self, sign):
        self.sign = sign

    def q_values(self, agent_states):
        return self.sign * (np.asarray(agent_states)[..., :1] + MOVES)


def state(x):
    return np.array([[[x], [7.0]]])


def test_known_best_action_and_scores():
    # Guide up: action 1 reaches 3 at step index 2, action 0 one step later,
    # action 2 falls into the -1 trap at once. Terminal: reward once, no bootstrap.
    policy = LookaheadPolicy(LineModel(), LinearQ(+1), depth=5, n_rollouts=2, domain=Line())
    scores = policy.scores(state(0.0), np.random.default_rng(0))
    np.testing.assert_allclose(scores, [[GAMMA**3, GAMMA**2, -1.0]])
    assert policy.act(state(0.0), np.random.default_rng(0)).tolist() == [1]


def test_lookahead_overrides_a_misleading_q_function():
    # The guide points down into the trap: greedy Q walks in, the lookahead sees
    # the trap coming and prefers the action that delays it the most.
    domain = Line()
    policy = LookaheadPolicy(LineModel(), LinearQ(-1), depth=5, n_rollouts=1, domain=domain)
    np.testing.assert_allclose(policy.scores(state(0.0), 0), [[-GAMMA, -(GAMMA**2), -1.0]])
    assert policy.act(state(0.0), 0).tolist() == [1]
    assert GreedyQPolicy(LinearQ(-1), domain=domain).act(state(0.0)).tolist() == [2]


def test_bootstrap_at_the_horizon_and_greedy_later_actions():
    # From 0.5 nothing terminal is reached in 2 steps: the score is
    # gamma^2 * max_a Q(x_2, a) with the greedy (up) action at step 1.
    model = LineModel()
    policy = LookaheadPolicy(model, LinearQ(+1), depth=2, n_rollouts=1, domain=Line())
    scores = policy.scores(state(0.5), 0)
    x2 = 0.5 + MOVES + 1.0
    np.testing.assert_allclose(scores, [GAMMA**2 * (x2 + 1.0)])
    first, second = model.calls[0][0], model.calls[1][0]
    np.testing.assert_array_equal(first[0, :, 0], [0, 1, 2])
    np.testing.assert_array_equal(second, np.ones_like(second))


def test_depth_zero_is_the_greedy_policy():
    policy = LookaheadPolicy(LineModel(), LinearQ(+1), depth=0, domain=Line())
    np.testing.assert_allclose(policy.scores(state(1.0), 0), LinearQ(+1).q_values([[1.0]]))
    assert policy.act(state(1.0), 0).tolist() == [1]


class TypedModel(LineModel):
    """Type sample k moves by (1 + k) * move: checks one k per rollout."""

    n_type_samples = 3

    def transition_with_noise(self, states, actions, noise, *, type_sample=None):
        self.calls.append((np.array(actions), np.array(type_sample)))
        out = np.array(states, dtype=float)
        out[..., 0, 0] += MOVES[actions] * (1 + type_sample) + 0.0 * noise[..., 0, 0]
        return out


def test_one_type_sample_per_rollout():
    model = TypedModel()
    policy = LookaheadPolicy(model, LinearQ(+1), depth=3, n_rollouts=50, domain=Line())
    policy.scores(np.concatenate([state(20.0), state(30.0)]), [np.random.default_rng(1), np.random.default_rng(2)])
    samples = [k for _, k in model.calls]
    assert samples[0].shape == (2, 3, 50)
    for k in samples[1:]:
        np.testing.assert_array_equal(k, samples[0])
    assert set(np.unique(samples[0])) == {0, 1, 2}


class NoisyModel(TypedModel):
    """Moves by move + noise; records the noise of every call."""

    def transition_with_noise(self, states, actions, noise, *, type_sample=None):
        self.calls.append((np.array(noise), None if type_sample is None else np.array(type_sample)))
        out = np.array(states, dtype=float)
        out[..., 0, 0] += MOVES[actions] + noise[..., 0, 0]
        return out


@pytest.mark.parametrize("common", [False, True])
def test_common_random_numbers_give_every_action_the_same_draws(common):
    model = NoisyModel()
    policy = LookaheadPolicy(model, LinearQ(+1), depth=3, n_rollouts=4, domain=Line(),
                             common_random_numbers=common)
    policy.scores(np.concatenate([state(20.0), state(30.0)]), [np.random.default_rng(1), np.random.default_rng(2)])
    for noise, types in model.calls:
        assert noise.shape == (2, 3, 4, 2, 1) and types.shape == (2, 3, 4)
        same = np.all(noise == noise[:, :1]) and np.all(types == types[:, :1])
        assert same == common
        assert np.all(noise[0] != noise[1])  # episodes keep their own streams


def test_noise_scale_zero_rolls_out_the_mean():
    model = NoisyModel()
    policy = LookaheadPolicy(model, LinearQ(+1), depth=2, n_rollouts=3, domain=Line(), noise_scale=0.0)
    scores = policy.scores(state(0.5), np.random.default_rng(0))
    assert all(np.all(noise == 0) for noise, _ in model.calls)
    half = LookaheadPolicy(NoisyModel(), LinearQ(+1), depth=2, n_rollouts=3, domain=Line(), noise_scale=0.5)
    half.scores(state(0.5), np.random.default_rng(0))
    full = LookaheadPolicy(NoisyModel(), LinearQ(+1), depth=2, n_rollouts=3, domain=Line())
    full.scores(state(0.5), np.random.default_rng(0))
    np.testing.assert_array_equal(half.model.calls[0][0], 0.5 * full.model.calls[0][0])
    # Deterministic model: every rollout scores alike, so the mean equals LineModel's.
    np.testing.assert_allclose(scores, LookaheadPolicy(LineModel(), LinearQ(+1), depth=2, n_rollouts=1,
                                                       domain=Line()).scores(state(0.5), 0))
    with pytest.raises(ValueError, match="noise_scale must be >= 0"):
        LookaheadPolicy(NoisyModel(), LinearQ(+1), domain=Line(), noise_scale=-1.0)
    with pytest.raises(ValueError, match="need a model with transition_with_noise"):
        LookaheadPolicy(LineModel(), LinearQ(+1), domain=Line(), common_random_numbers=True)
    with pytest.raises(TypeError, match="common_random_numbers must be True or False"):
        LookaheadPolicy(NoisyModel(), LinearQ(+1), domain=Line(), common_random_numbers="yes")


@pytest.fixture(scope="module")
def lake_q():
    q_function = FittedQ(n_samples=4000, n_iterations=2, n_estimators=2, min_samples_leaf=5, random_state=0)
    return q_function.fit(LakeCrossing())


def test_batch_equals_one_by_one_on_the_simulator(lake_q):
    domain = LakeCrossing()
    policy = LookaheadPolicy(domain, lake_q, depth=3, n_rollouts=2, domain=domain)
    states = domain.sample_initial(0, (4,))
    states[:, 0, :2] = [[20, 5], [100, 100], [150, 180], [5, 100]]
    seeds = [11, 12, 13, 14]
    batch = policy.scores(states, [np.random.default_rng(s) for s in seeds])
    single = np.concatenate([policy.scores(states[i : i + 1], [np.random.default_rng(seeds[i])]) for i in range(4)])
    np.testing.assert_array_equal(batch, single)
    assert batch.shape == (4, domain.n_actions)


@pytest.mark.parametrize("method", ["st", "mt"])
def test_batch_equals_one_by_one_with_a_learned_model(lake_q, method):
    # The learned models take each episode's own noise (transition_with_noise),
    # so a batch of episodes scores exactly as the episodes one by one.
    from mtfactors import collect_uniform
    from mtfactors.models import MTFactors, STFactors

    domain = LakeCrossing()
    data = collect_uniform(600, random_state=3)
    model = STFactors(ridge=1.0) if method == "st" else MTFactors(n_components=2, ridge=1.0, n_gibbs_samples=3,
                                                                  random_state=0)
    model.fit(data)
    policy = LookaheadPolicy(model, lake_q, depth=2, n_rollouts=2, domain=domain)
    states = domain.sample_initial(1, (3,))
    seeds = [21, 22, 23]
    batch = policy.scores(states, [np.random.default_rng(s) for s in seeds])
    single = np.concatenate([policy.scores(states[i : i + 1], [np.random.default_rng(seeds[i])]) for i in range(3)])
    np.testing.assert_array_equal(batch, single)


def test_true_model_rollouts_use_the_simulator_dynamics(lake_q):
    # Without noise, one rollout of depth 1 scores r(s, a, s') + gamma * max Q(s').
    domain = LakeCrossing(LakeParams(noise_std=(0.0,) * 5))
    policy = LookaheadPolicy(domain, lake_q, depth=1, n_rollouts=1, domain=domain)
    states = domain.sample_initial(3, (1,))
    following = domain.step(np.repeat(states, domain.n_actions, axis=0), np.arange(domain.n_actions), 0)
    expected = domain.reward(np.repeat(states, 5, axis=0), np.arange(5), following) + domain.gamma * (
        lake_q.values(following[:, 0]) * ~domain.terminal(following)
    )
    np.testing.assert_allclose(policy.scores(states, 0)[0], expected)


def test_bad_inputs():
    domain = Line()
    with pytest.raises(TypeError, match="sample_next"):
        LookaheadPolicy(object(), LinearQ(1), domain=domain)
    with pytest.raises(TypeError, match="q_values"):
        LookaheadPolicy(LineModel(), object(), domain=domain)
    with pytest.raises(ValueError, match="depth must be >= 0"):
        LookaheadPolicy(LineModel(), LinearQ(1), depth=-1, domain=domain)
    with pytest.raises(TypeError, match="n_rollouts must be an int"):
        LookaheadPolicy(LineModel(), LinearQ(1), n_rollouts=2.0, domain=domain)
    with pytest.raises(TypeError, match="domain must provide"):
        LookaheadPolicy(LineModel(), LinearQ(1), domain=object())
    policy = LookaheadPolicy(LineModel(), LinearQ(1), domain=domain)
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 2, 1\)"):
        policy.act(np.zeros((1, 3, 1)), 0)
    with pytest.raises(ValueError, match="one Generator per state"):
        policy.act(np.zeros((2, 2, 1)), [np.random.default_rng(0)])
    with pytest.raises(TypeError, match="rngs must"):
        policy.act(np.zeros((1, 2, 1)), "seed")
