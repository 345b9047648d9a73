"""benchmarks/scaling.py on tiny lakes: the records, the slopes, the section and the figure."""

import json

import numpy as np

from benchmarks import scaling


def test_the_scaling_records_the_table_and_the_figure(tmp_path, monkeypatch):
    monkeypatch.setattr(scaling, "OUT", tmp_path)
    monkeypatch.setattr(scaling, "FIGURE", tmp_path / "scaling.png")
    monkeypatch.setattr(scaling, "HELD_OUT", 50)
    records = [scaling.measure(k, 3000) for k in (2, 6)]
    for record in records:
        assert set(record["ns_per_factor_row"]) == set(scaling.STAGES)
        assert all(value > 0 for value in record["ns_per_factor_row"].values())
        assert record["factor_rows"] == record["n_samples"] * record["n_factors"] <= 3000
        assert record["size"] == 200 * np.sqrt(4 * record["objects_per_type"] / 40)
    fitted = scaling.slopes(records)
    f = np.log([r["n_factors"] for r in records])
    step = np.log([r["ns_per_factor_row"]["step"] for r in records])
    assert np.isclose(fitted["step"], (step[1] - step[0]) / (f[1] - f[0]))
    shared = scaling.sharing_point(2, 300)
    assert set(shared["ari"]) == {"mt-paper", "mt-all"} and set(shared["held_out"]) == {"st", "mt-paper", "mt-all"}
    (tmp_path / "sharing-K2-N300.json").write_text(json.dumps(shared))
    per_object = scaling.per_object_point(2, 30)
    assert per_object["mt_ms_per_object"] == 1e3 * per_object["mt_seconds"] / (per_object["n_factors"] - 1)
    (tmp_path / "per-object-K2.json").write_text(json.dumps(per_object))
    text = scaling.render(records)
    assert "| slope |" in text and "Sharing by population size" in text and "ms per object" in text
    scaling.figure(records)
    assert (tmp_path / "scaling.png").stat().st_size > 0
