"""``dsg run`` on a Dyn-THOR sequence: per-stage graphs and changes, a saved map, and a resumed stage."""

import json

from dsg_env.cli import main
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.mapping.io import load_map


def test_dsg_run_writes_stage_graphs_changes_and_the_map(tiny_data, tmp_path, capsys):
    seq = tiny_data / "0000_FloorPlan1"
    out = tmp_path / "run"
    rc = main(["run", "--format", "dynthor", "--data", str(seq), "--method", "dsg", "--out", str(out),
               "--width", "96", "--height", "72"])
    assert rc == 0
    g1 = SceneGraph.load(out / "scene_graph_0_stage1.json")
    g2 = SceneGraph.load(out / "scene_graph_1_stage2.json")
    assert len(g1) > 0 and len(g2) > 0
    assert {n.state for n in g1.nodes()} <= {"stable"}  # nothing can have changed in the first visit
    ch = json.loads((out / "changes_1_stage2.json").read_text())
    assert ch["keyframes"] == 6 and set(ch["states"]) == set(g2.node_ids())
    run = json.loads((out / "run.json").read_text())
    assert run["run_info"]["method"] == "dsg" and [s["stage"] for s in run["stages"]] == ["stage1", "stage2"]
    m = load_map(out / "map")
    assert len(m.keyframes) == 12 and m.stage == 1

    # a user's second visit on the saved map: the map continues as the next stage
    rc = main(["run", "--format", "dynthor", "--data", str(seq), "--method", "dsg", "--out", str(tmp_path / "r2"),
               "--width", "96", "--height", "72", "--resume-map", str(out / "map"), "--no-relations",
               "--set", "map.optim.iterations=2"])
    assert rc == 0 and load_map(tmp_path / "r2" / "map").stage == 3
    cfg = json.loads((tmp_path / "r2" / "run.json").read_text())["run_info"]["config"]  # --set is recorded
    assert cfg["map"]["optim"]["iterations"] == 2 and cfg["map"]["width"] == 96


def test_dsg_run_rejects_bad_input(tmp_path, capsys):
    assert main(["run", "--format", "dynthor", "--data", str(tmp_path / "nope"), "--out", str(tmp_path)]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["run", "--format", "3rscan", "--data", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert "--rescan" in capsys.readouterr().err


def test_saved_map_is_transactional_resume_of_a_broken_map_is_one_error_line(tiny_data, tmp_path, capsys):
    broken = tmp_path / "map"
    broken.mkdir()
    (broken / "map.json").write_text("{}")
    rc = main(["run", "--format", "dynthor", "--data", str(tiny_data / "0000_FloorPlan1"), "--out",
               str(tmp_path / "o"), "--resume-map", str(broken)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: --resume-map: ") and "gaussians.npz: missing" in err
    assert "Traceback" not in err
