"""The learners are general: a second domain (13 factors, D = 3, a 1-d action table, tuples of
at most 2, two object types) fits with the same code, and MT-factors recovers the types."""

import json

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score
from synthetic_domain import BeadsOnAWire

from mtfactors import Transitions, collect_uniform
from mtfactors.features import FeatureMap
from mtfactors.models import MTFactors, STFactors, most_frequent_assignment, select_model

BEADS = BeadsOnAWire()


def test_the_domain_has_the_lake_interface():
    rng = np.random.default_rng(0)
    states = BEADS.sample_uniform(rng, (50, 2))
    assert states.shape == (50, 2, 13, 3)
    dependency = BEADS.dependency(states)
    assert dependency.shape == (50, 2, 13, 2) and dependency.dtype == np.int64
    np.testing.assert_array_equal(dependency[..., 0], np.broadcast_to(np.arange(13), (50, 2, 13)))  # itself first
    # the second entry is the nearest factor within the radius, or -1
    p = states[..., 0]
    distance = np.abs(p[..., :, None] - p[..., None, :]) + np.where(np.eye(13, dtype=bool), np.inf, 0)
    nearest = distance.argmin(-1)
    close = distance.min(-1) < BEADS.radius
    np.testing.assert_array_equal(dependency[..., 1], np.where(close, nearest, -1))
    assert BEADS.object_types[0] == 0 and sorted(np.bincount(BEADS.object_types)[1:]) == [6, 6]
    assert FeatureMap.for_domain(BEADS).n_features(2) == 36  # z = (1, 3 + 3, 1)
    actions = BEADS.sample_actions(rng, (50, 2))
    nxt = BEADS.step(states, actions, rng)
    assert np.abs(nxt - BEADS.expected_next(states, actions)).max() < 6 * BEADS.noise_std
    data = collect_uniform(20, random_state=0, domain=BEADS)
    assert data.domain == BEADS.to_config() and data.n_actions == 3


@pytest.mark.parametrize("seed", [0, 1])
def test_mt_factors_recovers_the_two_types_exactly(seed):
    data = collect_uniform(500, random_state=seed, domain=BEADS)
    model = MTFactors(BEADS, n_components=2, ridge=0.1, n_gibbs_samples=5, random_state=seed).fit(data)
    truth = BEADS.object_types[1:]
    assert adjusted_rand_score(truth, most_frequent_assignment(model.assignments_)) == 1.0
    # every stored sample agrees, so objects of one type always share it and the two types never do
    same = truth[:, None] == truth[None, :]
    np.testing.assert_array_equal(model.coassignment_, same.astype(float))


def test_both_learners_fit_and_predict_with_the_same_code():
    data = collect_uniform(400, random_state=3, domain=BEADS)
    test = collect_uniform(300, random_state=4, domain=BEADS)
    mt = MTFactors(BEADS, n_components=2, ridge=0.1, n_gibbs_samples=5, random_state=0).fit(data)
    st = STFactors(BEADS, ridge=0.1).fit(data)
    for model in (mt, st):
        states = test.states[:6].reshape(2, 3, 13, 3)
        draws = model.sample_next(states, test.actions[:6].reshape(2, 3), 0)
        assert draws.shape == states.shape and np.all(np.isfinite(draws))
        assert model.sample_agent_alone(states[..., 0, :], np.zeros((2, 3), int), 0).shape == (2, 3, 3)
        assert model.log_likelihood(test).shape == (300,)
    # the true model is in the model class: MT-factors (12 objects, 2 types) is close to the simulator's
    # exact log-density and clearly better than ST-factors (one model per object and tuple)
    z = (test.next_states - BEADS.expected_next(test.states, test.actions)) / BEADS.noise_std
    true_ll = (-0.5 * z**2 - np.log(BEADS.noise_std) - 0.5 * np.log(2 * np.pi)).sum((1, 2)).mean()
    mt_ll, st_ll = mt.score(test), st.score(test)
    assert mt_ll > st_ll + 10
    assert true_ll - 5 < mt_ll < true_ll + 5


def test_selection_works_on_the_second_domain():
    data = collect_uniform(300, random_state=6, domain=BEADS)
    model = select_model(data, "mt", random_state=0, domain=BEADS, grid={"n_components": [2, 3], "ridge": [0.1]},
                         n_gibbs_samples=3)
    assert model.n_components in (2, 3) and len(model.selection_) == 2


def test_hand_made_transitions_of_the_domain():
    rng = np.random.default_rng(2)
    states = BEADS.sample_uniform(rng, (200,))
    actions = BEADS.sample_actions(rng, (200,))
    data = Transitions(states, actions, BEADS.step(states, actions, rng), BEADS.object_types, n_actions=3)
    model = STFactors(BEADS, ridge=1.0).fit(data)
    assert set(model.parameters_) == {1, 2}


# ------------------------------------------------------------------ the planning members (mtfactors.envs.beads)
def test_the_domain_provides_every_protocol():
    from mtfactors.domain import AgentModel, Domain, NoiseDrivenModel, check_provides

    for protocol in (Domain, NoiseDrivenModel, AgentModel):
        assert check_provides(BEADS, protocol, "domain") is BEADS
    assert BEADS.n_type_samples == 1 and 0 < BEADS.gamma < 1
    for domain in (BEADS, BeadsOnAWire((3,), 40.0, start=5.0, goal=35.0, touch_reward=-1.0, shuffle_seed=2)):
        config = json.loads(json.dumps(domain.to_config()))
        assert BeadsOnAWire.from_config(config).to_config() == config
    one_type = BeadsOnAWire((3,))
    assert one_type.dangerous_types == () and one_type.n_factors == 4
    states = one_type.sample_initial(0, (5,))
    np.testing.assert_array_equal(one_type.reward(states, np.ones(5, int), states), 0.0)


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_planning_members_have_the_batch_shape(batch):
    rng = np.random.default_rng(1)
    states = BEADS.sample_initial(rng, batch)
    assert states.shape == batch + (13, 3)
    np.testing.assert_array_equal(states[..., 0, :], np.broadcast_to([BEADS.start, 0.0, 0.0], batch + (3,)))
    actions = BEADS.sample_actions(rng, batch)
    following = BEADS.step(states, actions, rng)
    noise = rng.standard_normal(states.shape)
    assert BEADS.transition_with_noise(states, actions, noise, type_sample=np.zeros(batch, int)).shape == states.shape
    for values in (BEADS.reward(states, actions, following), BEADS.terminal(following), BEADS.at_goal(following),
                   BEADS.touching(following), BEADS.agent_reward(following[..., 0, :]),
                   BEADS.agent_terminal(following[..., 0, :])):
        assert values.shape == batch
    assert BEADS.sample_agent_alone(states[..., 0, :], actions, rng).shape == batch + (3,)


def test_a_batch_equals_its_elements_one_by_one():
    rng = np.random.default_rng(2)
    states = BEADS.sample_uniform(rng, (6,))
    actions = BEADS.sample_actions(rng, (6,))
    noise = rng.standard_normal(states.shape)
    batch = BEADS.transition_with_noise(states, actions, noise)
    rewards = BEADS.reward(states, actions, batch)
    for n in range(6):
        single = BEADS.transition_with_noise(states[n], actions[n], noise[n])
        np.testing.assert_array_equal(single, batch[n])
        assert BEADS.reward(states[n], actions[n], single) == rewards[n]
        assert BEADS.terminal(single) == BEADS.terminal(batch)[n]


def test_the_same_seed_gives_the_same_result_and_randomness_comes_from_rng_only():
    states = BEADS.sample_uniform(0, (20,))
    np.testing.assert_array_equal(states, BEADS.sample_uniform(np.random.default_rng(0), (20,)))
    np.testing.assert_array_equal(BEADS.sample_initial(3, (4,)), BEADS.sample_initial(3, (4,)))
    actions = BEADS.sample_actions(1, (20,))
    np.testing.assert_array_equal(BEADS.step(states, actions, 7), BEADS.step(states, actions, 7))
    np.testing.assert_array_equal(BEADS.sample_next(states, actions, 7), BEADS.step(states, actions, 7))
    agent = states[:, 0, :]
    alone = BEADS.sample_agent_alone(agent, actions, 5)
    np.testing.assert_array_equal(alone, BEADS.sample_agent_alone(agent, actions, np.random.default_rng(5)))
    assert not np.array_equal(BEADS.step(states, actions, 7), BEADS.step(states, actions, 8))


def test_transition_with_noise_is_step_with_the_same_draws():
    states = BEADS.sample_uniform(0, (30, 2))
    actions = BEADS.sample_actions(1, (30, 2))
    noise = np.random.default_rng(9).standard_normal(states.shape)
    stepped = BEADS.step(states, actions, np.random.default_rng(9))
    np.testing.assert_array_equal(BEADS.transition_with_noise(states, actions, noise), stepped)
    np.testing.assert_array_equal(stepped, BEADS.expected_next(states, actions) + BEADS.noise_std * noise)


def _agent_alone_states(n, rng):
    """States in which no bead is within the radius of the agent (objects on [agent + 5, 60])."""
    states = BEADS.sample_uniform(rng, (n,))
    states[:, 0, 0] = rng.uniform(0, 20, n)
    states[:, 1:, 0] = states[:, :1, 0] + rng.uniform(BEADS.radius + 2, 40, (n, 12))
    assert np.all(BEADS.dependency(states)[:, 0, 1] == -1)
    return states


def test_the_agent_alone_is_the_full_step_when_no_bead_is_near():
    rng = np.random.default_rng(4)
    states = _agent_alone_states(50, rng)
    actions = BEADS.sample_actions(rng, (50,))
    # the same draws: the agent's noise is the first D numbers of each state's noise
    alone = BEADS.sample_agent_alone(states[:, 0, :], actions, np.random.default_rng(11))
    noise = np.zeros(states.shape)
    noise[:, 0, :] = np.random.default_rng(11).standard_normal((50, 3))
    np.testing.assert_allclose(alone, BEADS.transition_with_noise(states, actions, noise)[:, 0, :], rtol=0, atol=1e-12)
    # and without noise, exactly the agent's equations
    quiet = BeadsOnAWire(noise_std=0.0)
    p, v, u = states[:, 0, 0], states[:, 0, 1], states[:, 0, 2]
    expected = np.stack([p + v, 0.8 * v + 0.3 * quiet.action_table[actions, 0], 0.2 * u], axis=-1)
    np.testing.assert_allclose(quiet.sample_agent_alone(states[:, 0, :], actions, 0), expected, atol=1e-12)
    np.testing.assert_allclose(quiet.step(states, actions, 0)[:, 0, :], expected, atol=1e-12)


def test_the_reward_and_the_end_of_the_task():
    state = np.zeros((13, 3))
    state[:, 0] = 100.0 + 4.5 * np.arange(13)  # the objects past the end of the wire, apart
    state[0, 0] = 30.0
    states = np.stack([state] * 4)
    states[1, 0, 0] = 60.0  # at the goal
    states[2, 0, 0] = -0.1  # fell off the left end
    dangerous = np.flatnonzero(BEADS.object_types == 2)[0]
    harmless = np.flatnonzero(BEADS.object_types == 1)[0]
    states[3, dangerous, 0] = 31.0  # a dangerous bead within the radius of the agent
    actions = np.ones(4, int)
    np.testing.assert_allclose(BEADS.reward(states, actions, states), [0.0, 10.0, -1.0, -0.05])
    np.testing.assert_array_equal(BEADS.terminal(states), [False, True, True, False])
    np.testing.assert_array_equal(BEADS.at_goal(states), [False, True, False, False])
    np.testing.assert_array_equal(BEADS.touching(states), [False, False, False, True])
    np.testing.assert_allclose(BEADS.agent_reward(states[:, 0, :]), [0.0, 10.0, -1.0, 0.0])  # nobody to touch
    np.testing.assert_array_equal(BEADS.agent_terminal(states[:, 0, :]), BEADS.terminal(states))
    touching_harmless = state.copy()
    touching_harmless[harmless, 0] = 31.0
    assert BEADS.reward(touching_harmless, 1, touching_harmless) == 0.0


def test_planning_on_the_domain_runs_with_the_library():
    from mtfactors.planning import FittedQ, LookaheadPolicy, RandomPolicy, evaluate

    q = FittedQ(n_samples=2000, n_iterations=3, n_estimators=2, min_samples_leaf=5, random_state=0).fit(
        BEADS, domain=BEADS)
    policy = LookaheadPolicy(BEADS, q, depth=2, n_rollouts=2, domain=BEADS)
    first = evaluate(policy, n_episodes=3, max_steps=5, random_state=0, domain=BEADS)
    again = evaluate(policy, n_episodes=3, max_steps=5, random_state=0, domain=BEADS)
    np.testing.assert_array_equal(first["returns"], again["returns"])
    assert evaluate(RandomPolicy(BEADS), n_episodes=4, max_steps=5, random_state=0, domain=BEADS)["lengths"].max() == 5


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda: BEADS.step(np.zeros((2, 12, 3)), [0, 0], 0), ValueError, r"states must have shape \(\.\.\., 13, 3\)"),
        (lambda: BEADS.step(np.zeros((2, 13, 3)), [0, 3], 0), ValueError, r"actions must be in \[0, 2\]"),
        (lambda: BEADS.step(np.zeros((2, 13, 3)), [0], 0), ValueError, r"actions must have shape \(2,\)"),
        (lambda: BEADS.step(np.zeros((13, 3)), 0.5, 0), TypeError, "actions must be integer"),
        (lambda: BEADS.step(np.zeros((13, 3)), 0, "seed"), TypeError, "rng must be"),
        (lambda: BEADS.transition_with_noise(np.zeros((2, 13, 3)), [0, 0], np.zeros((13, 3))), ValueError,
         "noise must have the shape of states"),
        (lambda: BEADS.reward(np.zeros((2, 13, 3)), [0, 0], np.zeros((13, 3))), ValueError,
         r"next_states must have shape \(2, 13, 3\)"),
        (lambda: BEADS.terminal(np.full((13, 3), np.nan)), ValueError, "next_states must be finite"),
        (lambda: BEADS.agent_reward(np.zeros((4, 2))), ValueError, "next_agent_states must have shape"),
        (lambda: BEADS.sample_agent_alone(np.zeros((4, 3)), np.zeros(3, int), 0), ValueError,
         r"actions must have shape \(4,\)"),
        (lambda: BEADS.sample_initial(0, (-1,)), ValueError, "batch_shape must be non-negative"),
        (lambda: BEADS.sample_uniform(0, "3"), TypeError, "batch_shape must be"),
        (lambda: BeadsOnAWire(n_objects_per_type=(2, 2, 2)), ValueError, "n_objects_per_type must be"),
        (lambda: BeadsOnAWire(n_objects_per_type=6), TypeError, "n_objects_per_type must be a sequence"),
        (lambda: BeadsOnAWire(radius=0), ValueError, "radius must be > 0"),
        (lambda: BeadsOnAWire(noise_std="x"), TypeError, "noise_std must be a real number"),
        (lambda: BeadsOnAWire(start=60.0), ValueError, "start must be < goal"),
        (lambda: BeadsOnAWire(goal=61.0), ValueError, "goal must be <= 60"),
        (lambda: BeadsOnAWire(dangerous_types=(3,)), ValueError, r"dangerous_types must be object types in 1\.\.2"),
        (lambda: BeadsOnAWire(gamma=1.0), ValueError, "gamma must be < 1"),
        (lambda: BeadsOnAWire(max_steps=0), ValueError, "max_steps must be >= 1"),
        (lambda: BeadsOnAWire.from_config({"domain": "lake"}), ValueError, "must be a beads domain config"),
        (lambda: BeadsOnAWire.from_config({"domain": "beads", "speed": 1}), ValueError, r"unknown fields \['speed'\]"),
    ],
)
def test_bad_input_is_named(call, error, message):
    with pytest.raises(error, match=message):
        call()
