"""``dsg env prepare``: fills the walkthrough map cache that resets then read; bad input is rc 2."""

from __future__ import annotations

import json

import pytest

import tasks  # noqa: F401  (registers the DSG/ ids)
from dsg_env.bench.prepare import prepare_maps
from dsg_env.cli import main
from dsg_env.envs import DynamicSceneEnv

TASK = "DSG/ObjectSearch-Kitchen-v0"
SMALL = {"scene": "FloorPlan1", "width": 64, "height": 64, "walkthrough_spacing": 50.0}


def _env_args(d: dict) -> list[str]:
    return [a for k, v in d.items() for a in ("--env", f"{k}={json.dumps(v)}")]


def test_prepare_fills_the_cache_a_reset_then_hits(tmp_path, capsys):
    rc = main(["env", "prepare", "--task", TASK, "--cache-dir", str(tmp_path), *_env_args(SMALL)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "1 layouts" in out.out and "1 mapped" in out.out
    env = DynamicSceneEnv(cache_dir=str(tmp_path), **SMALL)
    env.reset(seed=7)
    assert env.source.cache_status == "hit"
    rc = main(["env", "prepare", "--task", TASK, "--cache-dir", str(tmp_path), *_env_args(SMALL)])
    assert rc == 0 and "1 already cached" in capsys.readouterr().out


def test_a_failed_layout_is_one_line_and_the_rest_go_on(tmp_path, monkeypatch):
    kw = {**SMALL, "scene": "kitchen", "random_layout": True}
    drawn = DynamicSceneEnv(**kw).layouts(3)
    assert len(drawn) == 3

    def flaky(self, scene, layout=None):
        if (scene, layout) == drawn[1]:
            raise RuntimeError("simulated\nfailure")
        return "off"

    monkeypatch.setattr(DynamicSceneEnv, "prepare_layout", flaky)
    lines = []
    res = prepare_maps(TASK, 3, workers=1, env_kwargs=kw, cache_dir=str(tmp_path), progress=False,
                       log=lines.append)
    assert [(r["scene"], r["layout"]) for r in res.done] == [drawn[0], drawn[2]]
    assert len(res.errors) == 1 and lines == [f"dsg env prepare: error: {res.errors[0]}"]
    assert "simulated failure" in lines[0]


@pytest.mark.parametrize("argv, msg", [
    (["--task", "DSG/Nope-v0"], "unknown task"),
    (["--task", TASK, "--layouts", "0"], "--layouts"),
    (["--task", TASK, "--workers", "-1"], "--workers"),
    (["--task", TASK, "--env", "bogus=1"], "bogus"),
    (["--task", TASK, "--env", "graph_source=oracle"], "maps no walkthrough"),
    (["--task", TASK, "--env", "graph_every=0"], "graph_every"),
])
def test_bad_input_is_one_line_rc_2(argv, msg, tmp_path, capsys):
    assert main(["env", "prepare", "--cache-dir", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0]
