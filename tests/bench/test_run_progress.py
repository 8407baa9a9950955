"""``dsg run``: progress bars with a total and an ETA on a terminal, none in a log; node metrics vs ground truth."""

import io
import json
import sys

from dsg_env.cli import main


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run(tiny_data, out, monkeypatch, stream, stride="3"):
    monkeypatch.setattr(sys, "stderr", stream)
    rc = main(["run", "--format", "dynthor", "--data", str(tiny_data / "0000_FloorPlan1"), "--out", str(out),
               "--stride", stride, "--width", "64", "--height", "48", "--no-relations"])
    monkeypatch.undo()
    assert rc == 0, stream.getvalue()
    return stream.getvalue()


def test_dsg_run_progress_has_total_and_eta_and_prints_node_metrics(tiny_data, tmp_path, monkeypatch):
    tty = _run(tiny_data, tmp_path / "a", monkeypatch, _Terminal())
    assert "stage stage1: 100%" in tty and "2/2 [" in tty and "<" in tty  # total (6 keyframes / stride 3) and ETA
    assert "MRR" in tty and "Missing Residual Rate" in tty and "lower is better" in tty
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert 0.0 <= run["nodes"]["precision"] <= 1.0 and run["nodes"]["n_missing"] >= 1

    log = _run(tiny_data, tmp_path / "b", monkeypatch, io.StringIO(), stride="6")  # a log file: no bars, no control codes
    assert "\r" not in log and "\x1b" not in log and "kf/s" not in log
    assert "nodes vs ground truth: P " in log
