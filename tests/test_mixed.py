"""Mixed factors (the product family): the beads with a discrete mood beside their real numbers."""

import warnings

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning

from mtfactors import Transitions, collect_uniform
from mtfactors.envs import BeadsOnAWire
from mtfactors.models import MTFactors, STFactors, load_model, most_frequent_assignment, type_recovery
from mtfactors.models.rows import build_blocks

NOISY = BeadsOnAWire(noise_std=1.0)
MOODY = BeadsOnAWire(noise_std=1.0, mood=True)


def fit_quietly(model, data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return model.fit(data)


def without_mood(data):
    return Transitions(data.states[..., :3], data.actions, data.next_states[..., :3], object_types=data.object_types,
                       domain=NOISY.to_config())


@pytest.fixture(scope="module")
def moody_data():
    return collect_uniform(200, random_state=0, domain=MOODY)


def test_the_parts_are_the_gaussian_of_the_real_numbers_and_the_categorical_of_the_mood(moody_data):
    mixed = fit_quietly(MTFactors(MOODY, n_components=2, random_state=0), moody_data)
    assert mixed.family == "product" and mixed.family_.name == "product"
    gaussian, categorical = mixed.family_.parts
    np.testing.assert_array_equal(gaussian.entries, [0, 1, 2])
    np.testing.assert_array_equal(categorical.entries, [3])
    # the Gaussian part sees the real numbers only: the same features as the beads without the mood
    plain = fit_quietly(MTFactors(NOISY, n_components=2, random_state=0), without_mood(moody_data))
    assert gaussian.features.n_features(2) == plain.family_.features.n_features(2)
    # the table of the product is the sum of the parts' tables
    dependency = MOODY.dependency(moody_data.states)
    block = build_blocks(mixed.family_, moody_data.states, moody_data.actions, dependency, moody_data.next_states)[2]
    group = np.arange(block.n_rows) % 5
    stats = mixed.family_.statistics(block.data, group, 5)
    params = mixed.parameters_[2][np.arange(4)]
    parts = [part.table(s, p) for part, s, p in zip(mixed.family_.parts, stats.parts, params.parts, strict=True)]
    np.testing.assert_allclose(mixed.family_.table(stats, params), parts[0] + parts[1])
    np.testing.assert_allclose(mixed.family_.row_table(block.data, params),
                               sum(part.row_table(block.data.part(i), params.parts[i])
                                   for i, part in enumerate(mixed.family_.parts)))


def test_sampling_draws_each_part_from_its_own_noise(moody_data):
    mixed = fit_quietly(MTFactors(MOODY, n_components=2, random_state=0), moody_data)
    state = MOODY.sample_initial(np.random.default_rng(1), (6,))
    actions = np.arange(6) % 3
    noise = np.random.default_rng(2).standard_normal(state.shape)
    drawn = mixed.transition_with_noise(state, actions, noise)
    assert set(np.unique(drawn[..., 3])) <= {0.0, 1.0}
    changed = noise.copy()
    changed[..., 3] = -noise[..., 3]  # the mood's noise only
    again = mixed.transition_with_noise(state, actions, changed)
    np.testing.assert_array_equal(again[..., :3], drawn[..., :3])
    one = np.stack([mixed.transition_with_noise(state[i], actions[i], noise[i]) for i in range(6)])
    np.testing.assert_array_equal(one, drawn)
    alone = mixed.sample_agent_alone(state[:, 0], actions, 0)
    assert alone.shape == (6, 4) and set(np.unique(alone[:, 3])) <= {0.0, 1.0}
    for kind in ("count", "variance"):
        assert np.all(mixed.uncertainty(state, actions, kind=kind) > 0)


def test_mixed_models_round_trip(moody_data, tmp_path):
    test = collect_uniform(100, random_state=5, domain=MOODY)
    for model in (fit_quietly(MTFactors(MOODY, n_components=2, random_state=0), moody_data),
                  STFactors(MOODY).fit(moody_data)):
        path = tmp_path / f"{model._kind}.npz"
        model.save(path)
        loaded = load_model(path)
        assert loaded.family_.name == "product"
        np.testing.assert_array_equal(loaded.log_likelihood(test), model.log_likelihood(test))


def test_the_mood_raises_type_recovery_at_a_fixed_n():
    # N = 20 transitions of the noisy beads (noise_std 1): their real numbers alone hardly tell the two types
    # apart; the mood, which follows a type-dependent chain conditioned on the neighbour's, does. The same start
    # rows for both (every row of an object), 8 data sets.
    recovered = {"without": [], "with": []}
    for seed in range(8):
        data = collect_uniform(20, random_state=seed, domain=MOODY)
        for name, domain, train in (("without", NOISY, without_mood(data)), ("with", MOODY, data)):
            model = fit_quietly(MTFactors(domain, n_components=2, analytic_rows="all", random_state=seed), train)
            recovered[name].append(type_recovery(most_frequent_assignment(model.assignments_), domain.object_types))
    assert np.mean(recovered["with"]) > np.mean(recovered["without"]) + 0.3, recovered
