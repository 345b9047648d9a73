"""The highway-env adapter (the extra mtfactors[highway], installed by the test command): its states are
highway-env's vehicles, its driver types the ones documented, the same seed gives the same data, and the features
relative to a vehicle leave a moved data set's fit unchanged."""

import sys
import warnings

import highway_env  # noqa: F401  (a missing extra fails here: the test command installs it)
import numpy as np
import pytest

from mtfactors import Transitions
from mtfactors.cli import main
from mtfactors.data import collect_simulated
from mtfactors.envs import HighwayTraffic, domain_from_config
from mtfactors.envs.highway import DRIVER_TYPES
from mtfactors.models import MTFactors, STFactors

TRAFFIC = HighwayTraffic(n_per_type=2, episode_steps=10)


@pytest.fixture(scope="module")
def data():
    return collect_simulated(60, random_state=0, domain=TRAFFIC)


def test_the_states_are_highway_env_s_vehicles_and_the_types_the_documented_ones():
    env = TRAFFIC._make_env()
    try:
        road = TRAFFIC._reset(env, 3)
        classes = TRAFFIC.driver_classes()
        for _ in range(3):
            states = TRAFFIC.read_states(road)
            assert states.shape == (TRAFFIC.n_factors, 4)
            for f, vehicle in enumerate(road.vehicles[:TRAFFIC.n_factors]):
                np.testing.assert_array_equal(states[f], [vehicle.position[0], vehicle.position[1], vehicle.speed,
                                                          vehicle.heading])
                if f == 0:
                    assert type(vehicle).__name__ == "MDPVehicle"
                    continue
                name = list(DRIVER_TYPES)[TRAFFIC.object_types[f] - 1]
                assert type(vehicle) is classes[name]
                assert vehicle.target_speed == DRIVER_TYPES[name]["target_speed"]
                for key, value in DRIVER_TYPES[name].items():
                    if key != "target_speed":
                        assert getattr(vehicle, key) == value
            env.step(1)
    finally:
        env.close()
    np.testing.assert_array_equal(TRAFFIC.object_types, [0, 1, 2, 3, 1, 2, 3])


def test_same_seed_same_data_and_the_data_record_the_truth(data):
    again = collect_simulated(60, random_state=0, domain=TRAFFIC)
    for name in ("states", "actions", "next_states"):
        np.testing.assert_array_equal(getattr(again, name), getattr(data, name))
    other = collect_simulated(60, random_state=1, domain=TRAFFIC)
    assert not np.array_equal(other.states, data.states)
    np.testing.assert_array_equal(data.object_types, TRAFFIC.object_types)
    assert domain_from_config(data.domain).to_config() == TRAFFIC.to_config()
    assert set(np.unique(data.actions)) <= set(range(5))
    # the process noise: the same collection without it (the same random stream) differs in the first step's
    # next speeds and lateral positions of the other vehicles by about 0.2 m/s and 0.05 m, the ego's not at all
    quiet = collect_simulated(1, random_state=0, domain=HighwayTraffic(n_per_type=2, episode_steps=10,
                                                                       speed_noise=0.0, lateral_noise=0.0))
    np.testing.assert_array_equal(quiet.states[0], data.states[0])
    change = data.next_states[0] - quiet.next_states[0]
    np.testing.assert_array_equal(change[0], 0.0)
    assert 0.05 < np.std(change[1:, 2]) < 0.5 and 0.01 < np.std(change[1:, 1]) < 0.15


def test_the_leader_is_the_nearest_vehicle_ahead_in_the_lane(data):
    dependency = TRAFFIC.dependency(data.states)
    for n in range(0, data.n_samples, 7):
        s = data.states[n]
        for f in range(TRAFFIC.n_factors):
            lane = 4.0 * np.round(s[f, 1] / 4.0)
            ahead = [(s[g, 0] - s[f, 0], g) for g in range(TRAFFIC.n_factors)
                     if g != f and abs(s[g, 1] - lane) <= 2.5 and 0 < s[g, 0] - s[f, 0] < TRAFFIC.radius]
            assert dependency[n, f, 0] == f
            assert dependency[n, f, 1] == (min(ahead)[1] if ahead else -1)


def test_relative_features_leave_a_moved_data_set_s_fit_unchanged(data):
    moved = Transitions(data.states + [1000.0, 0, 0, 0], data.actions, data.next_states + [1000.0, 0, 0, 0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for make in (lambda: STFactors(TRAFFIC, ridge=0.1, covariance_floor=1e-2),
                     lambda: MTFactors(TRAFFIC, n_components=3, ridge=0.1, covariance_floor=1e-2, random_state=0)):
            a, b = make().fit(data), make().fit(moved)
            for length, params in a.parameters_.items():
                np.testing.assert_allclose(b.parameters_[length].weights, params.weights, rtol=1e-6, atol=1e-8)
            np.testing.assert_allclose(b.log_likelihood(moved), a.log_likelihood(data), rtol=1e-6)


def test_the_command_line_collects_fits_and_shows_the_types(tmp_path, capsys):
    data_path, model_path = tmp_path / "traffic.npz", tmp_path / "model.npz"
    assert main(["collect", "--domain", "highway", "--samples", "20", "--seed", "2", "--out", str(data_path)]) == 0
    assert not (tmp_path / "traffic.npz.parts").exists()  # the parts are removed once the file is written
    assert main(["fit", str(data_path), "--method", "mt", "--components", "3", "--out", str(model_path)]) == 0
    assert main(["types", str(model_path), "--out", str(tmp_path / "types.png")]) == 0
    assert (tmp_path / "types.png").stat().st_size > 0


def test_without_the_extra_collecting_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "highway_env", None)  # import highway_env then raises ImportError
    with pytest.raises(ImportError, match=r'pip install "mtfactors\[highway\]"'):
        collect_simulated(5, random_state=0, domain=TRAFFIC)
    assert main(["collect", "--domain", "highway", "--samples", "5", "--out", str(tmp_path / "x.npz")]) == 2
    assert 'pip install "mtfactors[highway]"' in capsys.readouterr().err


@pytest.mark.parametrize("kwargs, message", [({"n_per_type": 0}, "n_per_type must be >= 1"),
                                             ({"radius": 0.0}, "radius must be > 0"),
                                             ({"speed_noise": -1.0}, "speed_noise must be >= 0")])
def test_bad_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        HighwayTraffic(**kwargs)


def test_a_collection_into_parts_resumes_exactly(tmp_path, monkeypatch):
    from mtfactors import data as data_module

    monkeypatch.setattr(data_module, "SIMULATED_PART", 15)
    whole = collect_simulated(40, random_state=4, domain=TRAFFIC)
    calls = []
    original = HighwayTraffic.simulate

    def counting(self, n_samples, rng, stop_at=None, **kwargs):
        calls.append(n_samples)
        if len(calls) == stop_at:
            raise KeyboardInterrupt  # the collection is interrupted in its second part
        return original(self, n_samples, rng, **kwargs)

    monkeypatch.setattr(HighwayTraffic, "simulate", lambda self, n, rng, **kw: counting(self, n, rng, 2, **kw))
    with pytest.raises(KeyboardInterrupt):
        collect_simulated(40, random_state=4, domain=TRAFFIC, parts=tmp_path / "parts")
    assert sorted(p.name for p in (tmp_path / "parts").iterdir()) == ["part-00000.npz"]
    calls.clear()
    monkeypatch.setattr(HighwayTraffic, "simulate", lambda self, n, rng, **kw: counting(self, n, rng, None, **kw))
    resumed = collect_simulated(40, random_state=4, domain=TRAFFIC, parts=tmp_path / "parts")
    assert calls == [15, 10]  # the first part is read, not simulated again
    for name in ("states", "actions", "next_states"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(whole, name))
    with pytest.raises(ValueError, match="part of another collection"):
        collect_simulated(40, random_state=5, domain=TRAFFIC, parts=tmp_path / "parts")
