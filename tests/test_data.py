"""Transitions: validation, .npz I/O, splits, and the collectors."""

import json
import os
import zipfile

import numpy as np
import pytest

from mtfactors import Transitions, collect_episodes, collect_uniform
from mtfactors._io import atomic_savez, load_npz
from mtfactors.data import FORMAT, FORMAT_VERSION
from mtfactors.envs.gym_env import LakeCrossingEnv
from mtfactors.envs.lake import LakeCrossing, LakeParams


@pytest.fixture(scope="module")
def data():
    return collect_uniform(60, random_state=0)


def test_collect_uniform_is_the_papers_training_data(data):
    lake = LakeCrossing()
    assert data.states.shape == data.next_states.shape == (60, 41, 5)
    assert data.actions.shape == (60,) and data.actions.dtype == np.int64
    assert np.all(data.states >= lake.state_low) and np.all(data.states <= lake.state_high)
    assert not np.all(data.states[:, 0] == lake.params.boat_start)  # the boat too is uniform
    np.testing.assert_array_equal(data.object_types, lake.object_types)
    assert data.n_actions == 5 and data.domain == lake.to_config()
    # next states follow the dynamics: expected_next, clipped, plus small noise
    expected = lake.expected_next(data.states, data.actions)
    expected[..., 2:4] = np.clip(expected[..., 2:4], -5, 5)
    expected[..., 4] = np.clip(expected[..., 4], -np.pi / 6, np.pi / 6)
    assert np.abs(data.next_states - expected).max() < 0.3  # 6 sigma of the noise


def test_same_seed_same_data_different_seed_different(data):
    again = collect_uniform(60, random_state=0)
    for name in ("states", "actions", "next_states"):
        np.testing.assert_array_equal(getattr(again, name), getattr(data, name))
    other = collect_uniform(60, random_state=1)
    assert not np.array_equal(other.states, data.states)
    assert not np.array_equal(collect_uniform(60, random_state=np.random.default_rng(1)).next_states, data.next_states)


def test_collect_uniform_with_another_domain():
    lake = LakeCrossing(LakeParams(n_objects_per_type=(2, 3), inertia=(0.05, 0.1, 0.2), rho=np.ones((3, 3))))
    small = collect_uniform(5, random_state=0, domain=lake)
    assert small.states.shape == (5, 6, 5)
    assert LakeParams.from_dict(small.domain["params"]) == lake.params


def test_save_load_round_trip(tmp_path, data):
    path = tmp_path / "sub" / "data.npz"
    data.save(path)
    loaded = Transitions.load(path)
    for name in ("states", "actions", "next_states", "object_types"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(data, name))
    assert loaded.n_actions == 5 and loaded.domain == data.domain
    assert not list(path.parent.glob("*.tmp"))  # atomic: no temporary left
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    plain = Transitions(data.states[:3], data.actions[:3], data.next_states[:3])
    plain.save(tmp_path / "plain.npz")
    assert Transitions.load(tmp_path / "plain.npz").object_types is None


def test_split_and_subset(data):
    train, valid = data.split(2 / 3, random_state=0)
    assert (len(train), len(valid)) == (40, 20)
    together = np.sort(np.concatenate([train.states[:, 0, 0], valid.states[:, 0, 0]]))
    np.testing.assert_array_equal(together, np.sort(data.states[:, 0, 0]))
    again, _ = data.split(2 / 3, random_state=0)
    np.testing.assert_array_equal(again.states, train.states)
    assert len(data.subset(data.actions == 0)) == int(np.sum(data.actions == 0))
    assert len(Transitions.concatenate([train, valid])) == 60


def test_collect_episodes_from_the_gym_env():
    env = LakeCrossingEnv(params=LakeParams(max_steps=15))
    episodes = collect_episodes(env, n_episodes=3, random_state=0)
    assert 3 <= len(episodes) <= 45
    np.testing.assert_array_equal(episodes.object_types, env.domain.object_types)
    # consecutive transitions chain within an episode
    chained = np.all(episodes.states[1:] == episodes.next_states[:-1], axis=(1, 2))
    assert chained.sum() >= len(episodes) - 3
    again = collect_episodes(LakeCrossingEnv(params=LakeParams(max_steps=15)), n_episodes=3, random_state=0)
    np.testing.assert_array_equal(again.next_states, episodes.next_states)
    always_stop = collect_episodes(env, policy=lambda observation, rng: 0, n_episodes=1, random_state=0)
    assert np.all(always_stop.actions == 0)


# ------------------------------------------------------------ bad input
GOOD = np.zeros((4, 41, 5))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"states": np.zeros((4, 41))}, ValueError, "states must have shape"),
        ({"states": np.zeros((0, 41, 5)), "next_states": np.zeros((0, 41, 5)), "actions": np.zeros(0, int)},
         ValueError, "at least one transition"),
        ({"next_states": np.zeros((4, 40, 5))}, ValueError, "next_states must have the shape of states"),
        ({"states": np.full((4, 41, 5), np.nan)}, ValueError, "states must be finite"),
        ({"next_states": np.full((4, 41, 5), np.inf)}, ValueError, "next_states must be finite"),
        ({"states": [["a"]]}, TypeError, "states must be a numeric array"),
        ({"actions": np.zeros(3, int)}, ValueError, r"actions must have shape \(4,\)"),
        ({"actions": np.zeros(4)}, TypeError, "actions must be an integer array"),
        ({"actions": np.array([0, 1, 2, -1])}, ValueError, "actions must be >= 0"),
        ({"actions": np.array([0, 1, 2, 5]), "n_actions": 5}, ValueError, r"actions must be in \[0, 4\]"),
        ({"object_types": np.zeros(40, int)}, ValueError, r"object_types must have shape \(41,\)"),
        ({"object_types": np.zeros(41)}, TypeError, "object_types must be an integer array"),
        ({"domain": "lake"}, TypeError, "domain must be a dict"),
        ({"n_actions": 0}, ValueError, "n_actions must be >= 1"),
    ],
)
def test_bad_transitions(kwargs, error, match):
    arguments = {"states": GOOD, "actions": np.zeros(4, int), "next_states": GOOD, **kwargs}
    with pytest.raises(error, match=match):
        Transitions(**arguments)


def test_bad_files(tmp_path, data):
    with pytest.raises(ValueError, match="no such file"):
        Transitions.load(tmp_path / "missing.npz")
    data.save(tmp_path / "good.npz")
    raw = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="not a readable .npz file"):
        Transitions.load(tmp_path / "truncated.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match="not a readable .npz file"):
        Transitions.load(tmp_path / "text.npz")
    np.savez(tmp_path / "foreign.npz", states=data.states)
    with pytest.raises(ValueError, match="not an mtfactors file"):
        Transitions.load(tmp_path / "foreign.npz")
    atomic_savez(tmp_path / "model.npz", {"format": "mtfactors.model", "version": 1}, {"w": np.zeros(3)})
    with pytest.raises(ValueError, match="expected a mtfactors.transitions file, got 'mtfactors.model'"):
        Transitions.load(tmp_path / "model.npz")
    atomic_savez(tmp_path / "newer.npz", {"format": FORMAT, "version": FORMAT_VERSION + 1}, {"states": GOOD})
    with pytest.raises(ValueError, match="unsupported mtfactors.transitions version"):
        Transitions.load(tmp_path / "newer.npz")
    atomic_savez(tmp_path / "partial.npz", {"format": FORMAT, "version": 1}, {"states": GOOD})
    with pytest.raises(ValueError, match="missing array 'actions'"):
        Transitions.load(tmp_path / "partial.npz")
    atomic_savez(tmp_path / "bad.npz", {"format": FORMAT, "version": 1},
                 {"states": GOOD, "actions": np.zeros(4, int), "next_states": GOOD * np.nan})
    with pytest.raises(ValueError, match="invalid transitions: next_states must be finite"):
        Transitions.load(tmp_path / "bad.npz")
    # an object array would need pickle: refused, not unpickled
    with zipfile.ZipFile(tmp_path / "pickled.npz", "w") as archive:
        with archive.open("__meta__.npy", "w") as handle:
            np.lib.format.write_array(handle, np.array([{"format": FORMAT}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="not a readable .npz file"):
        load_npz(tmp_path / "pickled.npz", FORMAT, FORMAT_VERSION)
    with pytest.raises(ValueError, match="must end with .npz"):
        data.save(tmp_path / "data.csv")
    (tmp_path / "meta.npz").write_bytes(b"")
    with pytest.raises(ValueError):
        Transitions.load(tmp_path / "meta.npz")
    assert json.loads(json.dumps(data.domain)) == data.domain


def test_bad_collect_arguments(data):
    with pytest.raises(ValueError, match="n_samples must be >= 1"):
        collect_uniform(0)
    with pytest.raises(TypeError, match="n_samples must be an int"):
        collect_uniform(2.5)
    with pytest.raises(TypeError, match="random_state must be"):
        collect_uniform(3, random_state="zero")
    with pytest.raises(TypeError, match="domain must provide"):
        collect_uniform(3, domain=object())
    with pytest.raises(ValueError, match="n_episodes must be >= 1"):
        collect_episodes(LakeCrossingEnv(), n_episodes=0)
    with pytest.raises(TypeError, match="policy must be callable"):
        collect_episodes(LakeCrossingEnv(), policy=3)
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\)"):
        data.split(1.5)
    with pytest.raises(ValueError, match="one part would be empty"):
        data.subset([0, 1]).split(0.1)
    with pytest.raises(ValueError, match="index out of range"):
        data.subset([100])
    with pytest.raises(ValueError, match="boolean index must have shape"):
        data.subset(np.ones(3, bool))
    with pytest.raises(TypeError, match="index must be integers or booleans"):
        data.subset(np.array([0.5]))
    with pytest.raises(TypeError, match="concatenate expects"):
        Transitions.concatenate([])
