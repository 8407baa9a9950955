"""``dsg demo`` end to end at a tiny size: the report folder has every figure and a readable graph."""

import json

import pytest

from dsg_env.cli import main
from dsg_env.cli.demo import run_demo
from dsg_env.graph.scene_graph import SceneGraph


def test_demo_help(capsys):
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "--out" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_writes_the_report(tmp_path):
    lines = []
    s = run_demo(tmp_path, keyframes=6, relocated=2, width=96, height=72, progress=False, log=lines.append)
    text = "\n".join(lines)
    assert "Change states" in text and "Scene graph G = (V, E)" in text and "Node metrics" in text
    for name in s["figures"] + ["scene_graph.json", "summary.json"]:
        assert (tmp_path / name).stat().st_size > 500, name
    assert {"before_after.png", "topdown.png", "scene_graph.png"} <= set(s["figures"])
    assert "optimal_view.png" in s["figures"] or "map_vs_observation.png" in s["figures"]
    g = SceneGraph.load(tmp_path / "scene_graph.json")
    assert len(g) > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["changes"]) == len(summary["relocations"]) >= 1
