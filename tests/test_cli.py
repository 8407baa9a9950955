"""The ``dsg`` command package: lazy imports for ``--help`` / ``--version``, every command's help, the
entry-point groups loaded only when needed."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dsg_env import __version__
from dsg_env.cli import COMMANDS, build_parser, main

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "torch", "open3d", "matplotlib", "dsg_env.pipeline", "dsg_env.sim", "dsg_env.envs", "tasks")


def _modules_after(argv: list[str]) -> tuple[str, set[str]]:
    """Run ``dsg argv`` in a fresh interpreter; returns its stdout and the modules it had imported."""
    code = ("import sys\nfrom dsg_env.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print('MODULES', ' '.join(sorted(sys.modules)))\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    out, _, mods = p.stdout.rpartition("MODULES ")
    return out, set(mods.split())


@pytest.mark.parametrize("argv", [["--help"], ["--version"], []])
def test_top_level_help_and_version_import_no_layer(argv):
    out, mods = _modules_after(argv)
    assert not [m for m in HEAVY if m in mods], sorted(m for m in HEAVY if m in mods)
    if argv == ["--version"]:
        assert out.strip() == f"dsg-env {__version__}"
    else:
        for command in ("sim", "data", "run", "bench", "demo", "agents"):  # agents: through its entry point
            assert f"    {command} " in out, out


@pytest.mark.parametrize("argv", [["sim", "render"], ["sim", "relocate"], ["data", "dynthor"], ["data", "stats"],
                                  ["run"], ["bench", "dynthor"], ["demo"], ["agents", "eval"], ["agents", "train"]])
def test_every_command_prints_its_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: dsg {' '.join(argv)} ")
    if argv in (["run"], ["demo"]):  # options declared on demand: the pipeline's method registry
        assert "{conceptgraphs,dsg,dsg-noremove,dsg-single,dynamicgsg}" in out
    if argv == ["bench", "dynthor"]:
        assert "--methods METHODS" in out and "oracle-map" in out  # the default: every method


def _commands(argv: list[str]) -> set[str]:
    return set(build_parser(argv)._subparsers._group_actions[0].choices)


def test_entry_point_groups_load_only_when_needed():
    assert "agents" not in _commands(["data", "stats", "x"])
    assert "agents" in _commands(["agents", "eval"])
    assert "agents" in _commands(["nope"])  # the error lists every command
    assert len(COMMANDS) == len(set(COMMANDS))


def test_deferred_options_are_checked_like_the_others(capsys):
    assert main(["run", "--format", "dynthor", "--data", "x", "--out", "o", "--method", "magic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "invalid choice: 'magic'" in err[0] and err[0].startswith("dsg run: error:")


def test_python_dash_m_runs_the_cli():
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.run([sys.executable, "-m", "dsg_env.cli", "--version"], capture_output=True, text=True, env=env,
                       timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == f"dsg-env {__version__}"


@pytest.mark.parametrize("argv", [
    ["run", "--format", "dynthor", "--data", "nope"],
    ["bench", "dynthor", "--data", "nope"],
    ["demo"],
])
def test_bad_config_overrides_are_one_line_before_any_work(argv, tmp_path, capsys):
    out = tmp_path / "out"
    for bad, says in ((["--set", "map.optim.iterationz=3"], "no field 'iterationz'"),
                      (["--set", "map.optim.iterations"], "expected PATH=VALUE")):
        assert main([*argv, "--out", str(out), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0] and "Traceback" not in err[0], err
    assert not out.exists()


def test_shared_value_parsers_name_the_bad_item():
    import argparse

    from dsg_env.cli.args import key_values, non_negative_float, positive_float

    assert key_values(["a=1", "b=x", "c={\"k\": [1, 2]}"]) == {"a": 1, "b": "x", "c": {"k": [1, 2]}}
    with pytest.raises(ValueError, match="--env: expected KEY=VALUE, got 'oops'"):
        key_values(["oops"])
    assert positive_float("0.5") == 0.5 and non_negative_float("0") == 0.0
    for parse, bad in ((positive_float, "0"), (positive_float, "x"), (non_negative_float, "-1")):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            parse(bad)
