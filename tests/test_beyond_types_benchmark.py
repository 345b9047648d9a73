"""benchmarks/beyond_types.py on the tiny preset: both ways run on the same data, and the tables render."""

import json

from benchmarks import beyond_types


def test_the_two_ways_differ_only_by_the_option():
    ways = beyond_types.configs("tiny")
    off, on = ways["extra-features"], ways["types-without"]
    key = "select_types_without_extra_features"
    assert not off["beyond"][key] and on["beyond"][key]
    assert {k: v for k, v in off.items() if k != "beyond"} == {k: v for k, v in on.items() if k != "beyond"}
    assert off["beyond"]["extra_features"] and off["beyond"]["shrink_to_pooled"]


def test_a_tiny_types_unit_and_the_render(tmp_path):
    unit = beyond_types.run_unit("types", 300, 0, 1, preset="tiny")
    assert set(unit["ways"]) == set(beyond_types.WAYS)
    for way in unit["ways"].values():
        assert len(way["blocks"]) == 4 and 0.0 <= way["blocks"][0][1] <= 1.0 and way["n_components"] in (2, 4, 6)
    (tmp_path / "types-s00300-000.json").write_text(json.dumps(unit))
    trial = {"kind": "trial", "size": 300, "index": 0, "machine": unit["machine"], "seconds": 1.0,
             "ways": {w: dict(unit["ways"][w], value=0.5, success=0.9) for w in beyond_types.WAYS}}
    (tmp_path / "trial-s00300-000.json").write_text(json.dumps(trial))
    text = beyond_types.render(tmp_path)
    assert "MT-factors at 300 samples, 1 trials" in text and "Figure 5 at 300 samples, 1 runs" in text
    assert "| success (mean) | 90.0% | 90.0% |  |" in text
