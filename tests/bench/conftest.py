"""A tiny generated Dyn-THOR dataset (one kitchen sequence, 6 keyframes per stage) shared by these tests."""

from pathlib import Path

import pytest

from dsg_env.data.dynthor import generate_dataset, preset_config


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "dynthor"
    cfg = preset_config("small", min_relocated=1, max_relocated=2, trajectory={"keyframes": 6}, fsync=False,
                        threads=1)
    generate_dataset(out, cfg, seeds=[0], progress=False)
    return out
