"""The ablation's hybrid rollout model (benchmarks/ablation.py) takes each row from the part it names."""

import numpy as np
import pytest

from benchmarks.ablation import Hybrid
from mtfactors import LakeCrossing, collect_uniform
from mtfactors.models import STFactors


@pytest.fixture(scope="module")
def setting():
    domain = LakeCrossing()
    model = STFactors(ridge=1.0).fit(collect_uniform(800, random_state=0))
    states = domain.sample_uniform(1, (300,))
    states[:150, 1, :2] = states[:150, 0, :2] + 1.0  # half the boats touch object 1
    actions = np.random.default_rng(2).integers(0, 5, size=300)
    noise = np.random.default_rng(3).standard_normal(states.shape)
    return domain, model, states, actions, noise


def test_each_row_comes_from_the_part_it_names(setting):
    domain, model, states, actions, noise = setting
    learned = model.transition_with_noise(states, actions, noise)
    true = domain._transition(states, actions, noise)
    np.testing.assert_array_equal(Hybrid(model, domain).transition_with_noise(states, actions, noise), learned)
    both = Hybrid(model, domain, boat_alone="true", rest="true").transition_with_noise(states, actions, noise)
    np.testing.assert_array_equal(both, true)
    alone = (domain.dependency(states)[:, 0, :] >= 0).sum(-1) == 1
    assert 0 < alone.sum() < alone.size
    boat_true = Hybrid(model, domain, boat_alone="true").transition_with_noise(states, actions, noise)
    np.testing.assert_array_equal(boat_true[alone, 0], true[alone, 0])
    np.testing.assert_array_equal(boat_true[~alone, 0], learned[~alone, 0])
    np.testing.assert_array_equal(boat_true[:, 1:], learned[:, 1:])
    rest_true = Hybrid(model, domain, rest="true").transition_with_noise(states, actions, noise)
    np.testing.assert_array_equal(rest_true[alone, 0], learned[alone, 0])
    np.testing.assert_array_equal(rest_true[~alone, 0], true[~alone, 0])
    np.testing.assert_array_equal(rest_true[:, 1:], true[:, 1:])


def test_simulator_noise_around_the_learned_means(setting):
    domain, model, states, actions, noise = setting
    means = model.transition_with_noise(states, actions, np.zeros_like(noise))
    out = Hybrid(model, domain, noise="simulator").transition_with_noise(states, actions, noise)
    np.testing.assert_allclose(out, means + noise * np.asarray(domain.params.noise_std), rtol=1e-12, atol=1e-12)
