"""The optional discrete mood of the beads domain (``BeadsOnAWire(mood=True)``): off by default, the default domain
unchanged; with it, a fourth categorical number of a factor whose table and sampler are checked here."""

from __future__ import annotations

import doctest
import json

import numpy as np
import pytest
from scipy.special import ndtr
from scipy.stats import chisquare

import mtfactors.envs.beads
from mtfactors.domain import Domain, check_provides
from mtfactors.envs import BeadsOnAWire, domain_from_config

MOODY = BeadsOnAWire(mood=True)
PLAIN = BeadsOnAWire()
#: A small moody domain: the agent, 2 conformists (type 1) and 2 contrarians (type 2).
SMALL = BeadsOnAWire(n_objects_per_type=(2, 2), mood=True)
#: The configuration of the default domain written before the mood existed.
OLD_CONFIG = {"domain": "beads", "n_objects_per_type": [6, 6], "length": 60.0, "radius": 3.0, "noise_std": 0.05,
              "push": 0.3, "shuffle_seed": 0, "start": 30.0, "goal": 60.0, "goal_reward": 10.0, "fall_reward": -1.0,
              "touch_reward": -0.05, "dangerous_types": [2], "gamma": 0.98, "max_steps": 150}


def spec_probability(object_type, neighbour_mood, own_mood):
    """``P(m' = 1)`` from the words of the specification (``neighbour_mood`` None: alone)."""
    if object_type == 0:
        keep = 0.9
        return keep if own_mood == 1 else 1.0 - keep
    if neighbour_mood is None:
        target = own_mood if object_type == 1 else 1 - own_mood
        return 0.8 if target == 1 else 0.2
    target = neighbour_mood if object_type == 1 else 1 - neighbour_mood
    return 0.9 if target == 1 else 0.1


def moody_states(domain, rng, batch_shape):
    """Uniform states, a quarter of the beads bunched so that neighbours are common."""
    states = domain.sample_uniform(rng, batch_shape)
    states[..., ::4, 0] = rng.uniform(20.0, 24.0, states[..., ::4, 0].shape)
    return states


def indices_of_type(domain, object_type):
    return [int(i) for i in np.flatnonzero(domain.object_types == object_type)]


# ---------------------------------------------------------------- mood off
def test_without_the_mood_the_domain_is_the_old_one():
    assert PLAIN.to_config() == OLD_CONFIG and "mood" not in PLAIN.to_config()
    assert getattr(PLAIN, "entry_kinds", None) is None and not hasattr(BeadsOnAWire, "entry_kinds")
    assert PLAIN.factor_dim == 3 and BeadsOnAWire.factor_dim == 3 and PLAIN.mood is False
    for bounds in (PLAIN.state_low, PLAIN.state_high, PLAIN.state_scale):
        assert bounds.shape == (3,)
    assert repr(PLAIN) == "BeadsOnAWire(n_factors=13, n_types=2)"
    assert BeadsOnAWire.from_config(OLD_CONFIG).to_config() == OLD_CONFIG
    assert BeadsOnAWire.from_config({**OLD_CONFIG, "mood": False}).to_config() == OLD_CONFIG
    with pytest.raises(ValueError, match="mood=True"):
        PLAIN.mood_probabilities(PLAIN.sample_initial(0), 1)


def test_without_the_mood_the_step_is_the_mean_plus_the_noise():
    states, actions = PLAIN.sample_uniform(0, (5,)), PLAIN.sample_actions(1, (5,))
    noise = np.random.default_rng(2).standard_normal(states.shape)
    expected = PLAIN.expected_next(states, actions) + PLAIN.noise_std * noise
    np.testing.assert_array_equal(PLAIN.step(states, actions, 2), expected)
    np.testing.assert_array_equal(PLAIN.transition_with_noise(states, actions, noise), expected)


# -------------------------------------------------------------- the domain
def test_the_moody_domain_declares_its_kinds_and_bounds():
    assert MOODY.mood is True and MOODY.factor_dim == 4
    assert MOODY.entry_kinds == ("real", "real", "real", ("categorical", 2))
    np.testing.assert_array_equal(MOODY.state_low, np.r_[PLAIN.state_low, 0.0])
    np.testing.assert_array_equal(MOODY.state_high, np.r_[PLAIN.state_high, 1.0])
    np.testing.assert_array_equal(MOODY.state_scale, np.r_[PLAIN.state_scale, 1.0])
    assert MOODY.to_config() == {**OLD_CONFIG, "mood": True}
    assert repr(MOODY) == "BeadsOnAWire(n_factors=13, n_types=2, mood=True)"
    check_provides(MOODY, Domain, "domain")


def test_the_mood_table_is_the_specification():
    table = BeadsOnAWire.mood_table
    assert table.shape == (3, 3, 2) and not table.flags.writeable
    for t in range(3):
        for n in (0, 1, None):
            for m in (0, 1):
                assert table[t, 2 if n is None else n, m] == pytest.approx(spec_probability(t, n, m)), (t, n, m)


def test_mood_must_be_a_bool():
    for bad in (1, 0, "yes", None, 1.0):
        with pytest.raises(TypeError, match="mood"):
            BeadsOnAWire(mood=bad)
    assert BeadsOnAWire(mood=np.bool_(True)).mood is True


def test_config_round_trip():
    for domain in (MOODY, BeadsOnAWire(n_objects_per_type=(3, 4), shuffle_seed=2, radius=2.0, mood=True)):
        config = json.loads(json.dumps(domain.to_config()))
        rebuilt = domain_from_config(config)
        assert isinstance(rebuilt, BeadsOnAWire) and rebuilt.mood is True
        assert rebuilt.to_config() == domain.to_config()
        np.testing.assert_array_equal(rebuilt.object_types, domain.object_types)
    with pytest.raises(ValueError, match="unknown fields"):
        BeadsOnAWire.from_config({**OLD_CONFIG, "moods": True})
    with pytest.raises(TypeError, match="mood"):
        BeadsOnAWire.from_config({**OLD_CONFIG, "mood": "true"})


def test_the_class_docstring_example_runs():
    finder, runner = doctest.DocTestFinder(), doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(mtfactors.envs.beads.BeadsOnAWire, "BeadsOnAWire", globs={}):
        runner.run(test)
    assert runner.failures == 0 and runner.tries >= 6


# ------------------------------------------------------------------ shapes
@pytest.mark.parametrize("batch_shape", [(), (4,), (2, 3)])
def test_shapes(batch_shape):
    rng = np.random.default_rng(0)
    n = MOODY.n_factors
    states = MOODY.sample_initial(rng, batch_shape)
    assert states.shape == batch_shape + (n, 4)
    np.testing.assert_array_equal(states[..., 0, :], np.broadcast_to([30.0, 0.0, 0.0, 0.0], batch_shape + (4,)))
    actions = MOODY.sample_actions(rng, batch_shape)
    noise = rng.standard_normal(states.shape)
    for following in (MOODY.step(states, actions, rng), MOODY.transition_with_noise(states, actions, noise),
                      MOODY.sample_next(states, actions, rng), MOODY.sample_uniform(rng, batch_shape)):
        assert following.shape == batch_shape + (n, 4)
        assert np.all(np.isin(following[..., 3], (0.0, 1.0)))
    assert MOODY.expected_next(states, actions).shape == batch_shape + (n, 4)
    assert MOODY.mood_probabilities(states, actions).shape == batch_shape + (n,)
    assert MOODY.dependency(states).shape == batch_shape + (n, 2)
    for value in (MOODY.reward(states, actions, states), MOODY.terminal(states), MOODY.at_goal(states),
                  MOODY.touching(states), MOODY.agent_reward(states[..., 0, :]),
                  MOODY.agent_terminal(states[..., 0, :])):
        assert value.shape == batch_shape
    assert MOODY.sample_agent_alone(states[..., 0, :], actions, rng).shape == batch_shape + (4,)


def test_a_batch_is_its_elements_with_the_same_noise():
    rng = np.random.default_rng(1)
    states = moody_states(MOODY, rng, (3, 4))
    actions = MOODY.sample_actions(rng, (3, 4))
    noise = rng.standard_normal(states.shape)
    batch = MOODY.transition_with_noise(states, actions, noise)
    probabilities = MOODY.mood_probabilities(states, actions)
    expected = MOODY.expected_next(states, actions)
    for index in np.ndindex(3, 4):
        np.testing.assert_array_equal(batch[index], MOODY.transition_with_noise(states[index], actions[index],
                                                                                noise[index]))
        np.testing.assert_array_equal(probabilities[index], MOODY.mood_probabilities(states[index], actions[index]))
        np.testing.assert_array_equal(expected[index], MOODY.expected_next(states[index], actions[index]))
    # the step is transition_with_noise with states.shape standard normals
    np.testing.assert_array_equal(MOODY.step(states, actions, 5),
                                  MOODY.transition_with_noise(states, actions,
                                                              np.random.default_rng(5).standard_normal(states.shape)))


def test_the_same_seed_gives_the_same_rollout():
    def rollout(seed):
        rng = np.random.default_rng(seed)
        states = [MOODY.sample_initial(rng, (6,))]
        for _ in range(25):
            states.append(MOODY.step(states[-1], MOODY.sample_actions(rng, (6,)), rng))
        return np.stack(states)

    first = rollout(7)
    np.testing.assert_array_equal(first, rollout(7))
    assert not np.array_equal(first, rollout(8))
    assert np.all(np.isin(first[..., 3], (0.0, 1.0))) and np.any(first[1:, :, 1:, 3] != first[:-1, :, 1:, 3])


# ---------------------------------------------- the mood is beside the reals
def test_the_mood_does_not_change_the_real_dynamics():
    rng = np.random.default_rng(2)
    states = moody_states(MOODY, rng, (50,))
    actions = MOODY.sample_actions(rng, (50,))
    noise = rng.standard_normal(states.shape)
    np.testing.assert_array_equal(MOODY.transition_with_noise(states, actions, noise)[..., :3],
                                  PLAIN.transition_with_noise(states[..., :3], actions, noise[..., :3]))
    np.testing.assert_array_equal(MOODY.expected_next(states, actions)[..., :3],
                                  PLAIN.expected_next(states[..., :3], actions))
    np.testing.assert_array_equal(MOODY.dependency(states), PLAIN.dependency(states[..., :3]))
    following = MOODY.transition_with_noise(states, actions, noise)
    np.testing.assert_array_equal(MOODY.reward(states, actions, following),
                                  PLAIN.reward(states[..., :3], actions, following[..., :3]))
    np.testing.assert_array_equal(MOODY.terminal(following), PLAIN.terminal(following[..., :3]))
    np.testing.assert_array_equal(MOODY.at_goal(following), PLAIN.at_goal(following[..., :3]))
    # the samplers draw the real numbers first, as without the mood
    np.testing.assert_array_equal(MOODY.sample_uniform(3, (4,))[..., :3], PLAIN.sample_uniform(3, (4,)))
    np.testing.assert_array_equal(MOODY.sample_initial(3, (4,))[..., :3], PLAIN.sample_initial(3, (4,)))


def test_the_expected_mood_is_its_probability():
    rng = np.random.default_rng(4)
    states = moody_states(MOODY, rng, (20,))
    actions = MOODY.sample_actions(rng, (20,))
    np.testing.assert_array_equal(MOODY.expected_next(states, actions)[..., 3], MOODY.mood_probabilities(states,
                                                                                                        actions))


def test_the_probabilities_follow_the_type_the_neighbour_and_the_own_mood():
    rng = np.random.default_rng(5)
    states = moody_states(MOODY, rng, (200,))
    actions = MOODY.sample_actions(rng, (200,))
    probabilities = MOODY.mood_probabilities(states, actions)
    neighbour = MOODY.dependency(states)[..., 1]
    assert np.any(neighbour >= 0) and np.any(neighbour[:, 1:] == -1)
    for b in range(0, 200, 7):
        for f in range(MOODY.n_factors):
            g = neighbour[b, f]
            n = None if g < 0 else int(states[b, g, 3])
            assert probabilities[b, f] == pytest.approx(spec_probability(MOODY.object_types[f], n,
                                                                         int(states[b, f, 3])))


def test_the_mood_is_the_inverse_cdf_at_the_noise():
    rng = np.random.default_rng(6)
    states = moody_states(MOODY, rng, (100,))
    actions = MOODY.sample_actions(rng, (100,))
    noise = rng.standard_normal(states.shape)
    p_one = MOODY.mood_probabilities(states, actions)
    expected = np.where(ndtr(noise[..., 3]) < 1.0 - p_one, 0.0, 1.0)
    np.testing.assert_array_equal(MOODY.transition_with_noise(states, actions, noise)[..., 3], expected)
    # far in the tails: surely 0, surely 1
    noise[..., 3] = -40.0
    assert np.all(MOODY.transition_with_noise(states, actions, noise)[..., 3] == 0.0)
    noise[..., 3] = 40.0
    assert np.all(MOODY.transition_with_noise(states, actions, noise)[..., 3] == 1.0)


# --------------------------------------------------------------- the sampler
def test_the_sampler_against_the_probabilities():
    """20,000 draws of ``m'`` from one state against ``mood_probabilities`` (chi-square): a conformist with a
    neighbour, a contrarian alone, the agent; and a contrarian with a neighbour, a conformist alone."""
    conformist, other_conformist = indices_of_type(SMALL, 1)
    contrarian, other_contrarian = indices_of_type(SMALL, 2)
    state = np.zeros((SMALL.n_factors, 4))
    state[0] = (30.0, 0.0, 0.0, 1.0)  # the agent, alone, of mood 1
    state[conformist] = (10.0, 0.0, 0.0, 0.0)  # its neighbour: the other conformist, of mood 1
    state[other_conformist] = (11.0, 0.0, 0.0, 1.0)  # its neighbour: the conformist, of mood 0
    state[contrarian] = (45.0, 0.0, 0.0, 1.0)  # alone, of mood 1
    state[other_contrarian] = (55.0, 0.0, 0.0, 0.0)  # alone, of mood 0
    dependency = SMALL.dependency(state)
    assert dependency[conformist, 1] == other_conformist and dependency[other_conformist, 1] == conformist
    assert dependency[0, 1] == -1 and dependency[contrarian, 1] == -1 and dependency[other_contrarian, 1] == -1
    action = 1
    probabilities = SMALL.mood_probabilities(state, action)
    cases = {0: 0.9, conformist: 0.9, other_conformist: 0.1, contrarian: 0.2, other_contrarian: 0.8}
    for factor, expected in cases.items():
        assert probabilities[factor] == pytest.approx(expected), factor
    n_draws = 20_000
    following = SMALL.step(np.broadcast_to(state, (n_draws,) + state.shape), np.full(n_draws, action), 12345)
    for factor, p_one in cases.items():
        ones = int(np.sum(following[:, factor, 3]))
        result = chisquare([n_draws - ones, ones], [n_draws * (1.0 - p_one), n_draws * p_one])
        assert result.pvalue > 1e-3, (factor, ones, p_one)


def test_a_contrarian_with_a_neighbour_and_the_agent_with_one():
    contrarian = indices_of_type(SMALL, 2)[0]
    state = np.zeros((SMALL.n_factors, 4))
    state[:, 0] = (5.0, 15.0, 25.0, 35.0, 45.0)
    state[0] = (20.0, 0.0, 0.0, 0.0)  # the agent, of mood 0, next to the contrarian of mood 0
    state[contrarian] = (21.0, 0.0, 0.0, 0.0)
    assert SMALL.dependency(state)[0, 1] == contrarian and SMALL.dependency(state)[contrarian, 1] == 0
    n_draws = 20_000
    following = SMALL.step(np.broadcast_to(state, (n_draws,) + state.shape), np.full(n_draws, 2), 99)
    for factor, p_one in ((0, 0.1), (contrarian, 0.9)):
        assert SMALL.mood_probabilities(state, 2)[factor] == pytest.approx(p_one)
        ones = int(np.sum(following[:, factor, 3]))
        assert chisquare([n_draws - ones, ones], [n_draws * (1.0 - p_one), n_draws * p_one]).pvalue > 1e-3


def test_the_agent_alone():
    """``sample_agent_alone``: the real numbers of the agent without a neighbour, its mood kept with 0.9."""
    rng = np.random.default_rng(8)
    mean_of = BeadsOnAWire(noise_std=0.0)
    for seed in range(10):
        agent = np.r_[rng.uniform(0.0, 60.0), rng.uniform(-1.0, 1.0, 2), rng.integers(2)]
        action = int(rng.integers(3))
        noise = np.random.default_rng(seed).standard_normal(4)
        expected = np.empty(4)
        expected[:3] = mean_of.sample_agent_alone(agent[:3], action, 0) + MOODY.noise_std * noise[:3]
        p_one = 0.9 if agent[3] == 1.0 else 0.1
        expected[3] = 0.0 if ndtr(noise[3]) < 1.0 - p_one else 1.0
        np.testing.assert_allclose(MOODY.sample_agent_alone(agent, action, seed), expected, rtol=0, atol=1e-12)
        assert MOODY.sample_agent_alone(agent, action, seed)[3] == expected[3]
    n_draws = 20_000
    alone = MOODY.sample_agent_alone(np.broadcast_to([30.0, 0.0, 0.0, 0.0], (n_draws, 4)), np.full(n_draws, 2), 7)
    ones = int(np.sum(alone[:, 3]))
    assert chisquare([n_draws - ones, ones], [0.9 * n_draws, 0.1 * n_draws]).pvalue > 1e-3


def test_the_uniform_moods():
    states = MOODY.sample_uniform(11, (4_000,))
    ones = int(np.sum(states[..., 3]))
    total = states[..., 3].size
    assert chisquare([total - ones, ones]).pvalue > 1e-3
    initial = MOODY.sample_initial(11, (4_000,))
    assert np.all(initial[:, 0, 3] == 0.0) and set(np.unique(initial[:, 1:, 3])) == {0.0, 1.0}


# -------------------------------------------------------------- validation
def test_moods_outside_zero_and_one_are_refused():
    states = MOODY.sample_initial(0, (2,))
    states[1, 3, 3] = 0.5
    actions = np.array([1, 1])
    for call in (lambda: MOODY.step(states, actions, 0), lambda: MOODY.expected_next(states, actions),
                 lambda: MOODY.mood_probabilities(states, actions),
                 lambda: MOODY.transition_with_noise(states, actions, np.zeros(states.shape))):
        with pytest.raises(ValueError, match=r"states must have moods \(column 3\) in \{0, 1\}, got 0.5"):
            call()
    with pytest.raises(ValueError, match="agent_states must have moods"):
        MOODY.sample_agent_alone([30.0, 0.0, 0.0, 2.0], 1, 0)


def test_the_shapes_of_the_other_domain_are_refused():
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 13, 4\)"):
        MOODY.step(PLAIN.sample_initial(0), 1, 0)
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 13, 3\)"):
        PLAIN.step(MOODY.sample_initial(0), 1, 0)
    states = MOODY.sample_initial(0, (2,))
    with pytest.raises(ValueError, match="noise"):
        MOODY.transition_with_noise(states, [1, 1], np.zeros((2, 13, 3)))
