"""Bounded work from one argument: ``--iterations`` is checked, and workers exit with a killed runner."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dsg_env.bench import BenchConfig
from dsg_env.cli import main

REPO = Path(__file__).resolve().parents[2]


def test_unbounded_work_negative_iterations_rejected(tiny_data, tmp_path, capsys):
    with pytest.raises(ValueError, match="--iterations"):
        BenchConfig(map_iterations=-1).validate()
    BenchConfig(map_iterations=0).validate()
    rc = main(["bench", "dynthor", "--data", str(tiny_data), "--out", str(tmp_path / "o"), "--iterations", "-1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--iterations" in err[0] and "-1" in err[0], err
    assert not (tmp_path / "o").exists()


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state, ppid, ...
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_unbounded_work_workers_exit_with_a_killed_parent(tmp_path):
    """``kill -9`` of a runner with process workers: its workers (busy on a long task) exit too."""
    started = tmp_path / "started"
    parent = textwrap.dedent(f"""
        import os, time
        from dsg_env.bench.workers import process_pool
        pool = process_pool(1)
        pool.submit(os.mkdir, {str(started)!r})
        pool.submit(time.sleep, 300)  # the worker is busy when its parent dies
        time.sleep(300)
    """)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", parent], env=env)
    try:
        deadline = time.monotonic() + 180
        while not started.exists():
            assert proc.poll() is None, "the parent script failed"
            assert time.monotonic() < deadline, "the worker never started"
            time.sleep(0.2)
        time.sleep(0.5)  # the worker has taken the sleep task
        workers = _children(proc.pid)
        assert workers
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [w for w in workers if _alive(w)]
        for w in left:  # clean up after a failure
            os.kill(w, signal.SIGKILL)
        assert not left, f"workers {left} outlived their killed parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
