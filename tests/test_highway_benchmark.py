"""benchmarks/highway.py at a tiny size: every method is scored, the true IDM forecast is the simulator's car
following, and the tables and figures render."""

import json

import numpy as np

from benchmarks import highway


def test_the_true_idm_forecast_is_the_simulator_s_car_following():
    from mtfactors import collect_simulated
    from mtfactors.envs import HighwayTraffic

    quiet = HighwayTraffic(speed_noise=0.0, lateral_noise=0.0)
    data = collect_simulated(30, random_state=0, domain=quiet)
    forecast = highway.true_idm_step(data.states, quiet.object_types)[:, 1:]
    error = np.abs(forecast - data.next_states[:, 1:, 2])
    # exact up to the simulator's lane changes (MOBIL) and its leaders' own accelerations within the step
    assert np.median(error) < 0.05 and np.mean(error < 0.3) > 0.8
    constant = np.abs(data.states[:, 1:, 2] - data.next_states[:, 1:, 2])
    assert np.mean(error) < 0.5 * np.mean(constant)


def test_a_tiny_study_and_its_render(tmp_path):
    for seed in (0, 1):
        unit = highway.run_unit(seed, sizes=(120, 240), test_steps=20, out_dir=tmp_path)
        assert {r["method"] for r in unit["results"]} == set(highway.METHODS)
        for record in unit["results"]:
            assert record["speed_rmse"] > 0 and record["lateral_rmse"] >= 0
            if record["method"] == "mt":
                assert -1 <= record["ari"] <= 1 and len(record["coassignment"]) == 12
        (tmp_path / f"seed-{seed:02d}.json").write_text(json.dumps(unit))
    assert "added ['mt-all-rows']" in highway.add_variants(tmp_path, 0)  # on the same data, read from its parts
    assert highway.add_variants(tmp_path, 0) == "seed 0: nothing to add"
    text = highway.render(tmp_path, figures=tmp_path / "figures")
    assert "MT, start on all rows" in text
    assert "| 120 (10) |" in text and "**The goals**" in text and "ARI >= 0.9 from 5,000" in text
    assert (tmp_path / "figures" / "highway_curves.png").stat().st_size > 0
    assert (tmp_path / "figures" / "highway_coassignment.png").stat().st_size > 0
