"""The learners are general: a second domain (13 factors, D = 3, a 1-d action table, tuples of
at most 2, two object types) fits with the same code, and MT-factors recovers the types."""

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from mtfactors import Transitions, collect_uniform
from mtfactors.cli.types import most_frequent_assignment
from mtfactors.features import FeatureMap
from mtfactors.models import MTFactors, STFactors, select_model

from synthetic_domain import BeadsOnAWire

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
