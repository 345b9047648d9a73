"""benchmarks/hartigan_starts.py on the tiny preset: every count is taken, and the two searches agree."""

from benchmarks import hartigan_starts


def test_the_counts_of_one_tiny_selection():
    record = hartigan_starts.count(1, 0, preset="tiny")
    assert record["fits"] > 0 and record["starts"] % record["fits"] == 0  # n_init starts per fit
    assert record["types_differ"] == 0 and record["objective_max_rel"] < 1e-9
    assert 0 <= record["strict_maximum_differs"] <= record["ties"] <= record["fits"]
    assert record["compiled_rule_differs"] == 0
