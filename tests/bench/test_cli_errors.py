"""Every ``dsg`` error a user or a hostile input can provoke is one stderr line, exit code 2, before any work."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dsg_env.cli import main
from dsg_env.cli.args import _can_write_in

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nobody can create files in (a mode-0555 folder; root ignores the mode: a sysfs folder)."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        if _can_write_in(d):
            d.chmod(0o755)
            d = Path("/sys/kernel")
            if not d.is_dir() or _can_write_in(d):
                pytest.skip("no read-only folder on this machine (running as root without sysfs)")
        yield d
    finally:
        (tmp_path / "ro").chmod(0o755)


def _one_line_error(capsys, argv) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (argv, rc, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, (argv, err)
    assert "error:" in lines[0]
    return lines[0]


def test_cli_errors_are_one_line_with_exit_code_2(tiny_data, tmp_path, capsys, read_only_dir):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    out = str(tmp_path / "o")
    seq = str(tiny_data / "0000_FloorPlan1")

    assert "FloorPlan9999" in _one_line_error(capsys, ["sim", "render", "--scene", "FloorPlan9999", "--out", out])
    assert "is a file" in _one_line_error(capsys, ["sim", "render", "--out", str(a_file / "x.png")])
    assert "is a file" in _one_line_error(capsys, ["data", "dynthor", "--small", "--out", str(a_file)])
    assert "not writable" in _one_line_error(capsys, ["data", "dynthor", "--small", "--out",
                                                      str(read_only_dir / "ds")])
    assert "--seed" in _one_line_error(capsys, ["data", "dynthor", "--small", "--out", out, "--seed", "-1"])
    assert "1x1" in _one_line_error(capsys, ["data", "dynthor", "--small", "--out", out, "--size", "1x1"])
    assert "--size must look like" in _one_line_error(capsys, ["data", "dynthor", "--out", out, "--size", "big"])
    assert "--width" in _one_line_error(capsys, ["bench", "dynthor", "--data", str(tiny_data), "--width", "0",
                                                 "--out", out])
    assert "--iterations" in _one_line_error(capsys, ["bench", "dynthor", "--data", str(tiny_data),
                                                      "--iterations", "-1", "--out", out])
    line = _one_line_error(capsys, ["bench", "dynthor", "--data", str(tiny_data), "--sequences", "9999_Nope",
                                    "--out", out])
    assert "9999_Nope" in line and "0000_FloorPlan1" in line
    assert "--workers" in _one_line_error(capsys, ["bench", "dynthor", "--data", str(tiny_data), "--workers", "0",
                                                   "--out", out])
    assert "--data" in _one_line_error(capsys, ["bench", "dynthor", "--generate", "small", "--data", str(a_file),
                                                "--out", out])
    assert "--seed" in _one_line_error(capsys, ["demo", "--out", out, "--seed", "-1"])
    assert "--episodes" in _one_line_error(capsys, ["agents", "eval", "--episodes", "0", "--out", out])
    assert "unknown task" in _one_line_error(capsys, ["agents", "train", "--task", "DSG/Nope-v0",
                                                      "--log-dir", out])
    assert "magic" in _one_line_error(capsys, ["agents", "eval", "--graph-sources", "magic", "--out", out])
    assert "colour" in _one_line_error(capsys, ["agents", "eval", "--env", "colour=red", "--out", out])
    assert not Path(out).exists()  # nothing was started

    # a read-only output folder is refused before stage 1 runs, not after it
    t0 = time.perf_counter()
    line = _one_line_error(capsys, ["run", "--format", "dynthor", "--data", seq, "--out", str(read_only_dir / "run")])
    assert "not writable" in line and time.perf_counter() - t0 < 5.0

    # a dataset root given where a sequence is expected names the sequences to pick from
    line = _one_line_error(capsys, ["run", "--format", "dynthor", "--data", str(tiny_data), "--out", out])
    assert "is a dataset" in line and "pick a sequence" in line and "0000_FloorPlan1" in line
    assert "done.json" not in line


def test_cli_errors_one_line_from_the_console(tmp_path):
    """The real process: exit status 2 and one stderr line, no traceback."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.run([sys.executable, "-m", "dsg_env.cli", "data", "dynthor", "--out", str(tmp_path / "d"),
                        "--seed", "-1"], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines() == ["dsg data dynthor: error: argument --seed: must be >= 0, got -1 "
                                             "(see dsg data dynthor --help)"]


def test_cli_sim_render_out_folder_writes_inside(tmp_path, capsys):
    folder = tmp_path / "figs"
    folder.mkdir()
    assert main(["sim", "render", "--out", str(folder), "--view", "agent", "--width", "32", "--height", "32",
                 "--no-shadows"]) == 0
    assert [p.name for p in folder.iterdir()] == ["FloorPlan1_agent.png"]
    assert str(folder / "FloorPlan1_agent.png") in capsys.readouterr().out
    # a new folder named with a trailing slash is created and written into as well
    assert main(["sim", "render", "--out", f"{tmp_path / 'new'}/", "--view", "agent", "--width", "32",
                 "--height", "32", "--no-shadows", "--scene", "FloorPlan201"]) == 0
    assert (tmp_path / "new" / "FloorPlan201_agent.png").stat().st_size > 1000
    assert "--out" in _one_line_error(capsys, ["sim", "render", "--out", str(tmp_path / "x.txt"), "--view", "agent",
                                               "--width", "32", "--height", "32"])
