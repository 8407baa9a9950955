"""``dsg agents eval`` with the noisy-oracle: the F1 / MRR columns, the noise sweep files, bad noise input."""

from __future__ import annotations

import csv
import json

from dsg_env.cli import main

CHEAP = ["--env", "width=64", "height=64", "max_steps=25"]


def test_eval_prints_f1_and_mrr_and_sweeps(tmp_path, capsys):
    out = tmp_path / "eval"
    rc = main(["agents", "eval", "--task", "DSG/MovedObjectSearch-Bathroom-v0", "--graph-sources", "oracle,noisy-oracle",
               "--episodes", "2", "--noise", json.dumps({"miss_rate": 0.5, "ghost_rate": 1.0}),
               "--noise-sweep", "0,2", "--out", str(out), *CHEAP])
    assert rc == 0
    text = capsys.readouterr().out
    table = text.split("noisy-oracle sweep")[0]
    assert "node F1" in table and "MRR" in table and "noisy-oracle" in table
    data = json.loads((out / "agents_eval.json").read_text())
    assert data["summary"]["oracle"]["node_f1"] == 1.0 > data["summary"]["noisy-oracle"]["node_f1"]
    assert data["env_kwargs"]["graph_noise"]["miss_rate"] == 0.5
    sweep = json.loads((out / "agents_sweep.json").read_text())
    assert [r["scale"] for r in sweep["rows"]] == [0.0, 2.0] and sweep["base_noise"]["ghost_rate"] == 1.0
    assert sweep["rows"][1]["noise"]["miss_rate"] == 1.0  # 0.5 x 2, clipped
    assert sweep["rows"][0]["node_f1"] > sweep["rows"][1]["node_f1"]
    with open(out / "agents_sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["scale"]) for r in rows] == [0.0, 2.0] and {"success", "spl", "node_f1", "mrr"} <= set(rows[0])
    assert (out / "agents_sweep.png").stat().st_size > 1000


def test_bad_noise_input_is_one_line_rc2(tmp_path, capsys):
    base = ["agents", "eval", "--task", "DSG/ObjectSearch-Bathroom-v0", "--graph-sources", "noisy-oracle",
            "--out", str(tmp_path / "o")]
    for bad in (str(tmp_path / "missing.json"), '{"miss_rate": 2}', "{nope"):
        assert main([*base, "--noise", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--noise" in err[0], err
    assert main([*base, "--noise-sweep", "0,-1"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
