"""dsg_env/io.py: the one atomic writer (umask-respecting mode, fsync, cleanup) and JSON conversion."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from dsg_env import io as dio
from dsg_env.geometry import AABB


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield 0o640
    finally:
        os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(Path(p).stat().st_mode)


def test_atomic_writers_respect_umask(tmp_path, umask_027):
    """Every writer of the project leaves 0o666 & ~umask (0640 here), not mkstemp's private 0600."""
    import matplotlib.pyplot as plt

    from dsg_env.data import io as data_io
    from dsg_env.graph.scene_graph import SceneGraph
    from dsg_env.mapping import MapConfig, SemanticGaussianMap
    from dsg_env.mapping.io import export_ply, save_map
    from dsg_env.viz import save_figure
    from dsg_env.viz.cloud import write_object_cloud_ply

    want = umask_027
    files = [
        dio.write_bytes_atomic(tmp_path / "a.bin", b"x"),
        dio.write_text_atomic(tmp_path / "a.txt", "x"),
        dio.write_json_atomic(tmp_path / "a.json", {"x": 1}),
        data_io.write_json_atomic(tmp_path / "d.json", {"x": 1}),
        data_io.write_png_atomic(tmp_path / "d.png", np.zeros((2, 2, 3), np.uint8)),
        data_io.save_npy_atomic(tmp_path / "d.npy", np.zeros(3)),
    ]
    with dio.atomic_path(tmp_path / "p.bin") as tmp:
        Path(tmp).write_bytes(b"y")
    files.append(tmp_path / "p.bin")
    g = SceneGraph()
    g.add_node("Cup|1", "Cup")
    files += [g.save(tmp_path / "g.json"), g.to_graphml(tmp_path / "g.graphml")]
    m = SemanticGaussianMap(MapConfig(width=8, height=6))
    save_map(m, tmp_path / "map")
    files += sorted(p for p in (tmp_path / "map").iterdir() if p.is_file())
    files.append(export_ply(m.store, tmp_path / "g.ply"))
    files.append(write_object_cloud_ply(tmp_path / "c.ply", np.zeros((2, 3)), [1, 2]))
    fig, _ = plt.subplots(figsize=(1, 1))
    files.append(save_figure(fig, tmp_path / "f.png", dpi=20, close=True))
    modes = {Path(p).relative_to(tmp_path).as_posix(): oct(_mode(p)) for p in files}
    assert modes == dict.fromkeys(modes, oct(want))
    assert len(modes) >= 14
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]  # no temp file left behind


def test_atomic_path_failure_leaves_target_and_no_temp(tmp_path):
    p = dio.write_bytes_atomic(tmp_path / "x.bin", b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with dio.atomic_path(p) as tmp:
            Path(tmp).write_bytes(b"half")
            raise RuntimeError("boom")
    assert p.read_bytes() == b"old"
    assert [q.name for q in tmp_path.iterdir()] == ["x.bin"]
    with dio.atomic_path(p, suffix=".ply") as tmp:
        assert tmp.endswith(".ply") and os.path.exists(tmp)
        Path(tmp).write_bytes(b"new")
    assert p.read_bytes() == b"new" and [q.name for q in tmp_path.iterdir()] == ["x.bin"]


def test_jsonable_and_json_writer(tmp_path):
    box = AABB(np.zeros(3), np.ones(3))
    x = dio.jsonable({1: (np.float32(1.5), np.arange(2)), "p": Path("a/b"), "box": box, "o": None})
    assert x == {"1": [1.5, [0, 1]], "p": "a/b", "box": box.to_dict(), "o": None}
    json.dumps(x)
    p = dio.write_json_atomic(tmp_path / "j.json", {"b": np.int64(2), "a": box})
    assert json.loads(p.read_text()) == {"a": box.to_dict(), "b": 2} and p.read_text().endswith("\n")
    with pytest.raises(ValueError, match="j.json: cannot write JSON"):
        dio.write_json_atomic(p, {"x": float("nan")})
    with pytest.raises(TypeError, match="object"):
        dio.write_json_atomic(p, {"x": object()})
    assert json.loads(p.read_text())["b"] == 2  # the old file survives a failed write
