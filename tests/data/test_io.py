"""data/io.py: atomic writers, deterministic encoders, checked readers."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

from dsg_env.data import io as dio


def test_json_atomic_round_trip_and_numpy(tmp_path):
    p = tmp_path / "a" / "b.json"
    dio.write_json_atomic(p, {"z": np.float32(1.5), "a": np.arange(3), "n": np.int64(4)})
    assert dio.read_json(p) == {"a": [0, 1, 2], "n": 4, "z": 1.5}
    first = p.read_bytes()
    dio.write_json_atomic(p, {"n": 4, "a": [0, 1, 2], "z": 1.5})
    assert p.read_bytes() == first  # sorted keys: same content, same bytes
    assert [q.name for q in p.parent.iterdir()] == ["b.json"]  # no temp file left
    with pytest.raises(dio.DataError, match="b.json: cannot write JSON"):
        dio.write_json_atomic(p, {"x": float("nan")})
    assert dio.read_json(p) == {"a": [0, 1, 2], "n": 4, "z": 1.5}  # the old file survives a failed write


def test_failed_write_leaves_target_untouched(tmp_path, monkeypatch):
    p = tmp_path / "x.bin"
    dio.write_bytes_atomic(p, b"old")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        dio.write_bytes_atomic(p, b"new")
    assert p.read_bytes() == b"old"
    assert [q.name for q in tmp_path.iterdir()] == ["x.bin"]


def test_corrupt_json_names_the_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"a": 1,,}')
    with pytest.raises(dio.DataError, match=r"bad\.json: corrupt JSON \(.* line 1, column 9\)"):
        dio.read_json(p)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        dio.read_json(tmp_path / "missing.json")


def test_png_rgb_and_depth_round_trip_deterministic(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 6.0, (12, 16)).astype(np.float32)
    depth[0, :4] = 0.0
    dio.write_png_atomic(tmp_path / "c.png", rgb)
    dio.write_depth_png_atomic(tmp_path / "d.png", depth)
    np.testing.assert_array_equal(dio.read_image(tmp_path / "c.png"), rgb)  # RGB order preserved
    back = dio.read_depth(tmp_path / "d.png", scale=1000.0)
    assert back.dtype == np.float32
    np.testing.assert_allclose(back, depth, atol=5e-4)
    assert (back[0, :4] == 0).all()
    h1 = hashlib.sha256((tmp_path / "d.png").read_bytes()).hexdigest()
    dio.write_depth_png_atomic(tmp_path / "d2.png", depth)
    assert hashlib.sha256((tmp_path / "d2.png").read_bytes()).hexdigest() == h1


def test_depth_writer_refuses_bad_values(tmp_path):
    with pytest.raises(dio.DataError, match="d.png: depth contains NaN"):
        dio.write_depth_png_atomic(tmp_path / "d.png", np.full((2, 2), np.nan))
    with pytest.raises(dio.DataError, match="does not fit 16 bits"):
        dio.write_depth_png_atomic(tmp_path / "d.png", np.full((2, 2), 70.0))
    with pytest.raises(dio.DataError, match="negative"):
        dio.write_depth_png_atomic(tmp_path / "d.png", -np.ones((2, 2)))
    assert not (tmp_path / "d.png").exists()


def test_npy_atomic_and_corrupt_reads(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    dio.save_npy_atomic(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(dio.read_npy(tmp_path / "a.npy"), a)
    (tmp_path / "b.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(dio.DataError, match=r"b\.npy: corrupt \.npy"):
        dio.read_npy(tmp_path / "b.npy")
    (tmp_path / "c.png").write_bytes(b"not a png")
    with pytest.raises(dio.DataError, match=r"c\.png: not a readable image"):
        dio.read_image(tmp_path / "c.png")
    nan = np.ones((2, 2), np.float32)
    nan[0, 0] = np.nan
    dio.save_npy_atomic(tmp_path / "nan.npy", nan)
    with pytest.raises(dio.DataError, match=r"nan\.npy: depth contains NaN \(1 pixels\)"):
        dio.read_depth(tmp_path / "nan.npy", scale=1.0)
