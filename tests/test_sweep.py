from drivesfm.sweep import experiment_records, write_sweep


def _metrics(variant, ate, k_pairs):
    return {"data": {"variant": variant, "label": variant, "ate_rmse_m": ate, "num_registered": 10,
                     "num_frames": 10, "num_pairs": k_pairs, "time_min": 0.5}}


def _entry(rev, name, k, ates):
    return {"rev": rev, "name": name, "data": {
        "rev": rev,
        "params": {"params.yaml": {"data": {"temporal": {"k": k}, "dataset": {"name": "synthetic"}}}},
        "metrics": {f"metrics/{v}.json": _metrics(v, a, 10 * k) for v, a in ates.items()}}}


def test_records_and_outputs_from_exp_show(tmp_path):
    exp_show = [{**_entry("workspace", None, 5, {"temporal": 0.5, "semantic": 0.2}), "experiments": None},
                {**_entry("abc1234def", "main", 5, {"temporal": 0.5, "semantic": 0.2}), "experiments": [
                    {"revs": [_entry("1111111aaa", "exp-k3", 3, {"temporal": 0.9, "semantic": 0.3})]},
                    {"revs": [_entry("2222222bbb", "exp-k10", 10, {"temporal": 0.4, "semantic": None})]},
                ]}]
    records = experiment_records(exp_show)
    assert {(r["experiment"], r["variant"], r["k"]) for r in records} >= {
        ("exp-k3", "temporal", 3), ("exp-k10", "semantic", 10), ("main", "semantic", 5)}
    md, png = write_sweep(records, tmp_path)
    text = md.read_text()
    assert "| exp-k3 | synthetic | temporal | 3 | 0.9000 |" in text
    assert "| exp-k10 | synthetic | semantic | 10 | — |" in text  # failed run: no ATE
    assert png.stat().st_size > 1000
