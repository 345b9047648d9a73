"""The herding domain (discrete factor states) against its specification: shapes, determinism, the sampler against
the table, ``g_f`` against a brute force, the known rule, the config, the rewards and the protocols."""

from __future__ import annotations

import doctest
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chisquare

import mtfactors.envs.herding
from mtfactors.domain import AgentModel, Domain, NoiseDrivenModel, check_provides
from mtfactors.envs import KNOWN_DOMAINS, Herding, domain_from_config

HERDING = Herding()
#: One sheep of each type: small hand-made states.
SMALL = Herding(n_objects_per_type=(1, 1, 1, 1))
LEFT, STAY, RIGHT = 0, 1, 2


def index_of_type(domain, sheep_type, which=0):
    """The factor index of the ``which``-th sheep of ``sheep_type``."""
    return int(np.flatnonzero(domain.object_types == sheep_type)[which])


def spec_probabilities(sheep_type, neighbour_heading, heading, action=None, slip=0.1):
    """``P(h')`` of one factor as the specification states it, written out case by case (``neighbour_heading`` None
    when alone; the dog reads ``action``)."""
    if sheep_type == 0:
        p = np.zeros(3)
        p[action] += 1.0 - slip
        p[STAY] += slip
        return p
    alone = neighbour_heading is None
    if sheep_type in (1, 2) and alone:
        return np.where(np.arange(3) == heading, 0.6, 0.2)
    if sheep_type == 1:
        return np.where(np.arange(3) == neighbour_heading, 0.8, 0.1)
    if sheep_type == 2:
        return np.where(np.arange(3) == 2 - neighbour_heading, 0.8, 0.1)
    if sheep_type == 3:
        return np.where(np.arange(3) == heading, 0.9, 0.05)
    if alone:
        return np.full(3, 1.0 / 3.0)
    return np.where(np.arange(3) == STAY, 0.7, 0.15)


def brute_force_dependency(domain, state):
    """``g_f(s)`` of one state (n_factors, 2) by loops: the nearest other factor within the radius (inclusive),
    ties to the lower index; the dog always alone."""
    out = np.full((domain.n_factors, 2), -1, dtype=np.int64)
    for f in range(domain.n_factors):
        out[f, 0] = f
        if f == 0:
            continue
        best, best_distance = -1, np.inf
        for g in range(domain.n_factors):
            distance = abs(state[f, 0] - state[g, 0])
            if g != f and distance <= domain.radius and distance < best_distance:
                best, best_distance = g, distance
        out[f, 1] = best
    return out


# ------------------------------------------------------------------ constants
def test_the_defaults():
    assert HERDING.n_factors == 21 and HERDING.factor_dim == 2 and HERDING.n_actions == 3
    assert HERDING.max_dependencies == 2 and HERDING.n_type_samples == 1 and HERDING.n_types == 4
    assert sorted(np.bincount(HERDING.object_types).tolist()) == [1, 5, 5, 5, 5] and HERDING.object_types[0] == 0
    assert HERDING.object_types[1:6].tolist() != [1] * 5  # shuffled
    assert Herding.entry_kinds == ("known", ("categorical", 3))
    np.testing.assert_array_equal(HERDING.action_table, [[-1.0], [0.0], [1.0]])
    np.testing.assert_array_equal(HERDING.state_low, [0.0, 0.0])
    np.testing.assert_array_equal(HERDING.state_high, [39.0, 2.0])
    np.testing.assert_array_equal(HERDING.state_scale, [39.0, 2.0])
    np.testing.assert_array_equal(HERDING.action_scale, [1.0])
    assert HERDING.gamma == 0.95 and HERDING.max_steps == 120 and HERDING.radius == 2 and HERDING.n_cells == 40
    assert dict(HERDING.bonus_weights) == {"count": 0.05, "variance": 1.0}
    assert HERDING.dangerous_types == (2,) and Herding(n_objects_per_type=(3,)).dangerous_types == ()
    assert repr(HERDING) == "Herding(n_factors=21, n_types=4, n_cells=40)"


def test_the_table_is_the_specification():
    for domain in (HERDING, Herding(slip=0.3)):
        table = domain.transition_table
        assert table.shape == (5, 4, 3, 3) and not table.flags.writeable
        np.testing.assert_allclose(table.sum(-1), 1.0)
        for t in range(1, 5):
            for n in range(4):
                for h in range(3):
                    np.testing.assert_allclose(table[t, n, h], spec_probabilities(t, None if n == 3 else n, h))
        for a in range(3):
            for h in range(3):
                np.testing.assert_allclose(table[0, a, h], spec_probabilities(0, None, h, a, slip=domain.slip))
    np.testing.assert_array_equal(Herding.transition_table, HERDING.transition_table)  # the default slip
    # types 1 and 2 differ only in their interactions
    np.testing.assert_array_equal(HERDING.transition_table[1, 3], HERDING.transition_table[2, 3])
    assert not np.array_equal(HERDING.transition_table[1, :3], HERDING.transition_table[2, :3])


def test_the_class_docstring_example_runs():
    finder, runner = doctest.DocTestFinder(), doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(mtfactors.envs.herding.Herding, "Herding", globs={}):
        runner.run(test)
    assert runner.failures == 0 and runner.tries >= 3


# --------------------------------------------------------------------- shapes
@pytest.mark.parametrize("batch_shape", [(), (4,), (2, 3)])
def test_batch_shapes_and_a_batch_is_its_elements(batch_shape):
    rng = np.random.default_rng(1)
    states = HERDING.sample_uniform(rng, batch_shape)
    actions = HERDING.sample_actions(rng, batch_shape)
    noise = rng.standard_normal(states.shape)
    assert states.shape == batch_shape + (21, 2) and actions.shape == batch_shape
    following = HERDING.transition_with_noise(states, actions, noise)
    assert following.shape == states.shape and HERDING.step(states, actions, rng).shape == states.shape
    assert HERDING.sample_next(states, actions, 2).shape == states.shape
    probabilities = HERDING.next_heading_probabilities(states, actions)
    assert probabilities.shape == batch_shape + (21, 3)
    np.testing.assert_allclose(probabilities.sum(-1), 1.0)
    assert HERDING.dependency(states).shape == batch_shape + (21, 2)
    for shaped in (HERDING.reward(states, actions, following), HERDING.terminal(following),
                   HERDING.at_goal(following), HERDING.bumps(following), HERDING.agent_reward(following[..., 0, :]),
                   HERDING.agent_terminal(following[..., 0, :])):
        assert shaped.shape == batch_shape
    assert HERDING.sample_agent_alone(states[..., 0, :], actions, 3).shape == batch_shape + (2,)
    for index in np.ndindex(*batch_shape):
        one = HERDING.transition_with_noise(states[index], actions[index], noise[index])
        np.testing.assert_array_equal(following[index], one)
        np.testing.assert_array_equal(probabilities[index], HERDING.next_heading_probabilities(states[index],
                                                                                               actions[index]))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), crowded=st.booleans())
def test_a_batch_is_its_elements_on_random_states(seed, crowded):
    domain = Herding(n_cells=8) if crowded else HERDING
    rng = np.random.default_rng(seed)
    states = domain.sample_uniform(rng, (5,))
    actions = domain.sample_actions(rng, (5,))
    noise = rng.standard_normal(states.shape)
    batched = domain.transition_with_noise(states, actions, noise)
    for i in range(5):
        np.testing.assert_array_equal(batched[i], domain.transition_with_noise(states[i], actions[i], noise[i]))


def test_the_samplers_draw_the_grid():
    states = HERDING.sample_uniform(0, (2000,))
    assert np.all(states == np.round(states)) and states.dtype == np.float64
    assert set(np.unique(states[..., 0])) == set(range(40)) and set(np.unique(states[..., 1])) == {0, 1, 2}
    start = HERDING.sample_initial(0, (2000,))
    np.testing.assert_array_equal(start[:, 0], np.tile([0.0, 1.0], (2000, 1)))
    assert set(np.unique(start[:, 1:, 0])) == set(range(3, 40)) and set(np.unique(start[:, 1:, 1])) == {0, 1, 2}
    assert set(np.unique(Herding(min_start=0).sample_initial(0, (500,))[:, 1:, 0])) == set(range(40))
    assert set(np.unique(HERDING.sample_actions(0, (100,)))) == {0, 1, 2}
    assert HERDING.sample_initial(0).shape == (21, 2) and HERDING.sample_actions(0, 3).shape == (3,)


# ---------------------------------------------------------------- determinism
def rollout(seed, n_steps=30):
    rng = np.random.default_rng(seed)
    states = HERDING.sample_initial(rng, (3,))
    path = [states]
    for _ in range(n_steps):
        states = HERDING.step(states, HERDING.sample_actions(rng, (3,)), rng)
        path.append(states)
    return np.stack(path)


def test_the_same_seed_gives_the_same_rollout():
    np.testing.assert_array_equal(rollout(5), rollout(5))
    assert not np.array_equal(rollout(5), rollout(6))


def test_the_step_from_noise_is_deterministic_and_is_the_step():
    rng = np.random.default_rng(0)
    states, actions = HERDING.sample_uniform(rng, (50,)), HERDING.sample_actions(rng, (50,))
    noise = rng.standard_normal(states.shape)
    first = HERDING.transition_with_noise(states, actions, noise)
    np.testing.assert_array_equal(first, HERDING.transition_with_noise(states, actions, noise.copy()))
    # step draws standard_normal(states.shape) and steps from it; sample_next is step
    drawn = np.random.default_rng(9).standard_normal(states.shape)
    np.testing.assert_array_equal(HERDING.step(states, actions, 9),
                                  HERDING.transition_with_noise(states, actions, drawn))
    np.testing.assert_array_equal(HERDING.sample_next(states, actions, 9), HERDING.step(states, actions, 9))
    # noise[..., 0] is unused; type_sample is ignored
    shifted = noise.copy()
    shifted[..., 0] += 5.0
    np.testing.assert_array_equal(first, HERDING.transition_with_noise(states, actions, shifted, type_sample=3))


def test_the_step_follows_the_rule_of_the_position():
    rng = np.random.default_rng(2)
    states, actions = HERDING.sample_uniform(rng, (500,)), HERDING.sample_actions(rng, (500,))
    following = HERDING.step(states, actions, rng)
    assert set(np.unique(following[..., 1])) == {0.0, 1.0, 2.0}
    np.testing.assert_array_equal(following[..., 0], np.clip(states[..., 0] + following[..., 1] - 1, 0, 39))
    # the dog told to stay surely stays
    still = HERDING.step(states, np.ones(500, dtype=int), rng)
    np.testing.assert_array_equal(still[:, 0], np.column_stack([states[:, 0, 0], np.ones(500)]))


def test_the_inverse_cdf_never_draws_a_value_of_probability_zero():
    state = SMALL.sample_initial(0)
    state[0] = (10.0, 1.0)
    for noise_value in (-40.0, -8.5, 8.5, 40.0):  # u = 0 and u = 1 (ndtr saturates)
        noise = np.full(state.shape, noise_value)
        for action in range(3):
            probabilities = SMALL.next_heading_probabilities(state, action)
            heading = SMALL.transition_with_noise(state, action, noise)[:, 1].astype(int)
            assert np.all(probabilities[np.arange(SMALL.n_factors), heading] > 0)
    # u = 0 draws the first value of positive probability, u = 1 the last
    assert SMALL.transition_with_noise(state, RIGHT, np.full(state.shape, -40.0))[0, 1] == STAY
    assert SMALL.transition_with_noise(state, LEFT, np.full(state.shape, 40.0))[0, 1] == STAY


def test_the_inverse_cdf_is_the_smallest_value_whose_cumulative_probability_exceeds_u():
    rng = np.random.default_rng(4)
    states, actions = HERDING.sample_uniform(rng, (400,)), HERDING.sample_actions(rng, (400,))
    noise = rng.standard_normal(states.shape)
    from scipy.special import ndtr

    cdf = np.cumsum(HERDING.next_heading_probabilities(states, actions), axis=-1)
    expected = np.minimum(np.sum(cdf <= ndtr(noise[..., 1])[..., None], axis=-1), 2)
    np.testing.assert_array_equal(HERDING.transition_with_noise(states, actions, noise)[..., 1], expected)


# --------------------------------------------------------------- the sampler
def test_the_sampler_against_the_probabilities():
    """20,000 draws of ``h'`` from one state against ``next_heading_probabilities`` (chi-square): a follower and a
    contrarian with a neighbour, a stubborn alone, the dog."""
    follower, contrarian, stubborn, wanderer = (index_of_type(SMALL, t) for t in (1, 2, 3, 4))
    state = np.zeros((SMALL.n_factors, 2))
    state[0] = (19.0, 2.0)  # the dog, the contrarian's neighbour (heading right)
    state[contrarian] = (20.0, 1.0)
    state[follower] = (10.0, 0.0)  # the follower and the wanderer are each other's neighbours
    state[wanderer] = (11.0, 2.0)
    state[stubborn] = (35.0, 2.0)  # alone
    dependency = SMALL.dependency(state)
    assert dependency[contrarian, 1] == 0 and dependency[follower, 1] == wanderer
    assert dependency[wanderer, 1] == follower and dependency[stubborn, 1] == -1 and dependency[0, 1] == -1
    probabilities = SMALL.next_heading_probabilities(state, RIGHT)
    cases = {0: spec_probabilities(0, None, 2, RIGHT), follower: spec_probabilities(1, 2, 0),
             contrarian: spec_probabilities(2, 2, 1), stubborn: spec_probabilities(3, None, 2),
             wanderer: spec_probabilities(4, 0, 2)}
    for factor, expected in cases.items():
        np.testing.assert_allclose(probabilities[factor], expected)
    n_draws = 20_000
    following = SMALL.step(np.broadcast_to(state, (n_draws,) + state.shape), np.full(n_draws, RIGHT), 12345)
    for factor, expected in cases.items():
        counts = np.bincount(following[:, factor, 1].astype(int), minlength=3)
        possible = expected > 0
        assert np.all(counts[~possible] == 0)
        result = chisquare(counts[possible], n_draws * expected[possible])
        assert result.pvalue > 1e-3, (factor, counts, expected)
    np.testing.assert_array_equal(following[..., 0], np.clip(state[:, 0] + following[..., 1] - 1, 0, 39))


def test_the_dog_alone_is_the_dog_of_the_step():
    rng = np.random.default_rng(3)
    for seed in range(20):
        state, action = HERDING.sample_uniform(rng), int(rng.integers(3))
        np.testing.assert_array_equal(HERDING.sample_agent_alone(state[0], action, seed),
                                      HERDING.step(state, action, seed)[0])
    agent = np.broadcast_to([38.0, 0.0], (20_000, 2))
    alone = HERDING.sample_agent_alone(agent, np.full(20_000, RIGHT), 7)
    counts = np.bincount(alone[:, 1].astype(int), minlength=3)
    assert counts[0] == 0 and chisquare(counts[1:], [2_000, 18_000]).pvalue > 1e-3
    np.testing.assert_array_equal(alone[:, 0], np.minimum(38.0 + alone[:, 1] - 1, 39.0))


# ------------------------------------------------------------------ g_f(s)
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_cells=st.integers(2, 40), radius=st.integers(0, 4),
       counts=st.lists(st.integers(0, 4), min_size=1, max_size=4).filter(lambda c: sum(c) >= 1))
def test_the_dependency_against_a_brute_force(seed, n_cells, radius, counts):
    domain = Herding(n_objects_per_type=counts, n_cells=n_cells, radius=radius, min_start=0)
    states = domain.sample_uniform(seed, (4,))
    dependency = domain.dependency(states)
    assert dependency.dtype == np.int64 and dependency.shape == (4, domain.n_factors, 2)
    for state, found in zip(states, dependency, strict=True):
        np.testing.assert_array_equal(found, brute_force_dependency(domain, state))
    # the cells' method (used for positions on the track) and all pairs' (the reference) agree, crowded or not
    np.testing.assert_array_equal(domain.dependency_by_cells(states), domain.dependency_by_pairs(states))
    crowded = states.copy()
    crowded[..., 0] = np.random.default_rng(seed).integers(0, min(n_cells, 3), size=crowded.shape[:-1])
    np.testing.assert_array_equal(domain.dependency_by_cells(crowded), domain.dependency_by_pairs(crowded))
    off_track = states.copy()
    off_track[..., 0] += 0.5  # not cells: the pairs' method
    np.testing.assert_array_equal(domain.dependency(off_track), domain.dependency_by_pairs(off_track))


def test_the_dependency_on_hand_made_states():
    follower, contrarian, stubborn, wanderer = (index_of_type(SMALL, t) for t in (1, 2, 3, 4))
    state = np.zeros((SMALL.n_factors, 2))
    state[:, 0] = 30.0
    state[0, 0] = 10.0
    state[follower, 0] = 12.0  # the radius (2) is inclusive: the dog is the follower's neighbour
    state[contrarian, 0] = 13.0  # the follower is nearer than the dog is to it
    state[stubborn, 0] = 20.0  # the stubborn and the wanderer are 3 cells apart: both alone
    state[wanderer, 0] = 23.0
    expected = {0: -1, follower: contrarian, contrarian: follower, stubborn: -1, wanderer: -1}
    dependency = SMALL.dependency(state)
    np.testing.assert_array_equal(dependency[:, 0], np.arange(SMALL.n_factors))
    assert {f: int(dependency[f, 1]) for f in expected} == expected
    # exact ties go to the lower index; the dog next to a sheep stays alone
    state[follower, 0], state[contrarian, 0], state[stubborn, 0] = 11.0, 12.0, 13.0
    dependency = SMALL.dependency(state)
    assert dependency[0, 1] == -1 and dependency[follower, 1] == 0
    assert dependency[contrarian, 1] == min(follower, stubborn)
    # everyone on one cell: the dog is everyone's neighbour, the first sheep the dog's is not
    state[:, 0] = 5.0
    np.testing.assert_array_equal(SMALL.dependency(state)[:, 1], [-1, 0, 0, 0, 0])
    assert Herding(radius=0, n_objects_per_type=(1,)).dependency([[4.0, 1.0], [5.0, 1.0]])[1, 1] == -1


# ------------------------------------------------------------------ complete
def test_complete_sets_the_positions_by_the_rule_and_clips_both_ends():
    states = np.array([[[0.0, 1.0], [39.0, 0.0], [20.0, 2.0]]] * 3)
    headings = np.array([[0.0, 2.0, 0.0], [2.0, 0.0, 1.0], [1.0, 1.0, 2.0]])
    next_states = np.stack([np.full((3, 3), 7.0), headings], axis=-1)  # stale positions, replaced
    before = next_states.copy()
    completed = HERDING.complete(states, np.zeros(3, dtype=int), next_states, None)
    np.testing.assert_array_equal(next_states, before)  # a copy
    np.testing.assert_array_equal(completed[..., 1], headings)
    np.testing.assert_array_equal(completed[..., 0], [[0.0, 39.0, 19.0], [1.0, 38.0, 20.0], [0.0, 39.0, 21.0]])
    # any number of factors: one (the dog alone) and more than n_factors
    one = HERDING.complete(states[:, :1], [0, 1, 2], next_states[:, :1], np.zeros((3, 1, 2)))
    np.testing.assert_array_equal(one, completed[:, :1])
    many = np.zeros((2, 50, 2))
    many[..., 1] = 2.0
    np.testing.assert_array_equal(HERDING.complete(many, [1, 1], many, None)[..., 0], np.ones((2, 50)))
    assert HERDING.complete(states[0, :1], 2, next_states[0, :1]).shape == (1, 2)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30))
def test_complete_on_random_states(seed, n):
    rng = np.random.default_rng(seed)
    states = rng.integers(0, [40, 3], size=(3, n, 2)).astype(float)
    next_states = rng.integers(0, [40, 3], size=(3, n, 2)).astype(float)
    completed = HERDING.complete(states, [0, 1, 2], next_states, rng.standard_normal((3, n, 2)))
    np.testing.assert_array_equal(completed[..., 0], np.clip(states[..., 0] + next_states[..., 1] - 1, 0, 39))
    np.testing.assert_array_equal(completed[..., 1], next_states[..., 1])


def test_complete_refuses_bad_input():
    with pytest.raises(ValueError, match="next_states must have the shape of states"):
        HERDING.complete(np.zeros((2, 2)), 0, np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"next_states must have headings \(column 1\) in \{0, 1, 2\}, got 3"):
        HERDING.complete(np.zeros((2, 2)), 0, [[0.0, 1.0], [0.0, 3.0]])
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., n_factors, 2\)"):
        HERDING.complete(np.zeros((2, 3)), 0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="actions must have shape"):
        HERDING.complete(np.zeros((2, 2)), [0, 1], np.zeros((2, 2)))


# ------------------------------------------------------------------- config
def test_the_config_round_trip():
    domain = Herding((2, 3, 0, 1), n_cells=25, radius=1, slip=0.2, shuffle_seed=3, min_start=5, goal_reward=5.0,
                     bump_reward=-2.0, step_reward=-0.1, dangerous_types=(2, 4), gamma=0.9, max_steps=60)
    config = json.loads(json.dumps(domain.to_config()))
    assert config["domain"] == "herding"
    rebuilt = Herding.from_config(config)
    assert rebuilt.to_config() == domain.to_config()
    np.testing.assert_array_equal(rebuilt.object_types, domain.object_types)
    np.testing.assert_array_equal(rebuilt.transition_table, domain.transition_table)
    again = domain_from_config(HERDING.to_config())
    assert isinstance(again, Herding) and again.to_config() == HERDING.to_config()
    assert KNOWN_DOMAINS["herding"] is Herding


def test_the_config_refuses_unknown_fields_and_other_domains():
    with pytest.raises(ValueError, match=r"unknown fields \['speed'\]"):
        Herding.from_config({**HERDING.to_config(), "speed": 2})
    with pytest.raises(ValueError, match="herding domain config"):
        Herding.from_config({"domain": "beads"})
    with pytest.raises(ValueError, match="herding domain config"):
        Herding.from_config([("domain", "herding")])
    with pytest.raises(ValueError, match="invalid herding config: slip must be <= 1"):
        domain_from_config({**HERDING.to_config(), "slip": 2.0})


@pytest.mark.parametrize("kwargs, error, match", [
    ({"n_objects_per_type": (1, 1, 1, 1, 1)}, ValueError, "n_objects_per_type must be 1 to 4"),
    ({"n_objects_per_type": (0, 0)}, ValueError, "n_objects_per_type must be"),
    ({"n_objects_per_type": (2, -1)}, ValueError, "n_objects_per_type must be"),
    ({"n_objects_per_type": ()}, ValueError, "n_objects_per_type must be"),
    ({"n_objects_per_type": 5}, TypeError, "n_objects_per_type must be a sequence of ints"),
    ({"n_objects_per_type": (1.5, 2)}, TypeError, "n_objects_per_type must be an int"),
    ({"n_cells": 1}, ValueError, "n_cells must be >= 2"),
    ({"n_cells": 40.0}, TypeError, "n_cells must be an int"),
    ({"radius": -1}, ValueError, "radius must be >= 0"),
    ({"radius": 2.5}, TypeError, "radius must be an int"),
    ({"slip": -0.1}, ValueError, "slip must be >= 0"),
    ({"slip": 1.5}, ValueError, "slip must be <= 1"),
    ({"slip": float("nan")}, ValueError, "slip must be finite"),
    ({"shuffle_seed": -1}, ValueError, "shuffle_seed must be >= 0"),
    ({"min_start": 40}, ValueError, "min_start must be <= 39"),
    ({"min_start": -1}, ValueError, "min_start must be >= 0"),
    ({"goal_reward": "10"}, TypeError, "goal_reward must be a real number"),
    ({"bump_reward": float("inf")}, ValueError, "bump_reward must be finite"),
    ({"step_reward": None}, TypeError, "step_reward must be a real number"),
    ({"dangerous_types": (5,)}, ValueError, r"dangerous_types must be sheep types in 1\.\.4"),
    ({"dangerous_types": (0,)}, ValueError, "dangerous_types must be sheep types"),
    ({"dangerous_types": 2}, TypeError, "dangerous_types must be a sequence of ints"),
    ({"gamma": 1.0}, ValueError, "gamma must be < 1"),
    ({"gamma": -0.5}, ValueError, "gamma must be >= 0"),
    ({"max_steps": 0}, ValueError, "max_steps must be >= 1"),
])
def test_bad_parameters_are_refused_by_name(kwargs, error, match):
    with pytest.raises(error, match=match):
        Herding(**kwargs)


def test_bad_states_actions_and_noise_are_refused_by_name():
    state = HERDING.sample_initial(0)
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 21, 2\)"):
        HERDING.step(state[:5], 1, 0)
    bad = state.copy()
    bad[3, 1] = 1.5
    with pytest.raises(ValueError, match=r"states must have headings \(column 1\) in \{0, 1, 2\}, got 1.5"):
        HERDING.step(bad, 1, 0)
    with pytest.raises(ValueError, match="states must have headings"):
        HERDING.next_heading_probabilities(np.where(bad == 1.5, -1.0, bad), 1)
    with pytest.raises(ValueError, match="agent_states must have headings"):
        HERDING.sample_agent_alone([3.0, 4.0], 1, 0)
    with pytest.raises(ValueError, match="states must be finite"):
        HERDING.dependency(np.full((21, 2), np.nan))
    with pytest.raises(ValueError, match=r"actions must be in \[0, 2\], got 3"):
        HERDING.step(state, 3, 0)
    with pytest.raises(TypeError, match="actions must be integer action indices"):
        HERDING.step(state, 0.5, 0)
    with pytest.raises(ValueError, match="noise must have the shape of states"):
        HERDING.transition_with_noise(state[None], [1], np.zeros((2, 21, 2)))
    with pytest.raises(ValueError, match=r"noise must have shape \(\.\.\., 21, 2\)"):
        HERDING.transition_with_noise(state, 1, np.zeros((21, 3)))
    with pytest.raises(TypeError, match="rng must be None"):
        HERDING.step(state, 1, "seed")
    with pytest.raises(ValueError, match="batch_shape must be non-negative"):
        HERDING.sample_uniform(0, (-1,))
    with pytest.raises(ValueError, match="next_states must have shape"):
        HERDING.reward(state, 1, state[None])
    with pytest.raises(ValueError, match=r"next_agent_states must have shape \(\.\.\., 1, 2\)"):
        HERDING.agent_reward([1.0, 2.0, 3.0])


# -------------------------------------------------------- rewards and the end
def test_rewards_and_the_end_on_hand_made_states():
    first, second = index_of_type(HERDING, 2, 0), index_of_type(HERDING, 2, 1)
    follower = index_of_type(HERDING, 1)
    base = np.zeros((21, 2))
    base[:, 0] = 20.0
    base[:, 1] = 1.0
    base[0, 0] = 5.0
    goal = base.copy()
    goal[0, 0] = 39.0
    one = base.copy()
    one[first, 0] = 5.0
    one[follower, 0] = 5.0  # not of a dangerous type: free
    two = one.copy()
    two[second, 0] = 5.0
    goal_and_bump = goal.copy()
    goal_and_bump[first, 0] = 39.0
    near = base.copy()
    near[first, 0] = 6.0  # next to the dog, not on its cell: free
    next_states = np.stack([base, goal, one, two, goal_and_bump, near])
    states = np.broadcast_to(base, next_states.shape)
    actions = np.full(6, RIGHT)
    np.testing.assert_allclose(HERDING.reward(states, actions, next_states),
                               [-0.01, 9.99, -1.01, -2.01, 8.99, -0.01])
    np.testing.assert_array_equal(HERDING.bumps(next_states), [0, 0, 1, 2, 1, 0])
    np.testing.assert_array_equal(HERDING.terminal(next_states), [False, True, False, False, True, False])
    np.testing.assert_array_equal(HERDING.at_goal(next_states), HERDING.terminal(next_states))
    np.testing.assert_allclose(HERDING.agent_reward(next_states[:, 0]), [-0.01, 9.99, -0.01, -0.01, 9.99, -0.01])
    np.testing.assert_array_equal(HERDING.agent_terminal(next_states[:, 0]), HERDING.terminal(next_states))
    # the parameters of the reward
    other = Herding(goal_reward=1.0, bump_reward=-0.5, step_reward=0.0, dangerous_types=(1, 2))
    np.testing.assert_allclose(other.reward(states, actions, next_states), [0.0, 1.0, -1.0, -1.5, 0.5, 0.0])
    small = Herding(n_cells=10, n_objects_per_type=(1,))
    assert small.terminal([[9.0, 1.0], [3.0, 0.0]]) and not small.terminal([[8.0, 1.0], [9.0, 0.0]])


def test_an_episode_runs_with_the_library():
    from mtfactors.planning import RandomPolicy, evaluate

    domain = Herding(n_cells=12)
    result = evaluate(RandomPolicy(domain), n_episodes=8, max_steps=domain.max_steps, random_state=0, domain=domain)
    assert result["n_episodes"] == 8 and np.all(result["lengths"] <= domain.max_steps)
    assert result["success_rate"] > 0  # a random walk on 12 cells reaches the end within 120 steps now and then


def test_uniform_data_of_the_herding(tmp_path):
    from mtfactors.data import Transitions, collect_uniform

    data = collect_uniform(300, random_state=0, domain=HERDING)
    assert data.states.shape == data.next_states.shape == (300, 21, 2)
    np.testing.assert_array_equal(data.next_states, HERDING.complete(data.states, data.actions, data.next_states))
    data.save(tmp_path / "herding.npz")
    loaded = Transitions.load(tmp_path / "herding.npz")
    np.testing.assert_array_equal(loaded.next_states, data.next_states)
    np.testing.assert_array_equal(loaded.object_types, HERDING.object_types)
    assert isinstance(domain_from_config(loaded.domain), Herding)  # the file's domain is rebuilt by name


# ---------------------------------------------------------------- protocols
def test_the_herding_provides_the_domain_and_model_protocols() -> None:
    # annotated, so that mypy (``mypy tests/test_herding.py``) checks the signatures too
    domain: Domain = Herding()
    simulator: NoiseDrivenModel = Herding()
    agent_model: AgentModel = Herding()
    assert check_provides(domain, Domain, "domain") is domain
    check_provides(simulator, NoiseDrivenModel, "model")
    check_provides(agent_model, AgentModel, "agent_model")


def test_agent_states_for_fitted_q_are_cells_and_headings():
    from mtfactors.planning.fqi import agent_alone_transitions

    states = HERDING.sample_agent_states(0, 500)
    assert states.shape == (500, 2) and np.all(states == np.round(states))
    assert states[:, 0].min() >= 0 and states[:, 0].max() <= HERDING.n_cells - 1 and set(states[:, 1]) == {0, 1, 2}
    # Fitted-Q's agent-alone data come from it (the simulator as the model)
    drawn, _, _, following, _ = agent_alone_transitions(HERDING, HERDING, 200, random_state=1)
    assert np.all(drawn == np.round(drawn)) and np.all(following == np.round(following))
