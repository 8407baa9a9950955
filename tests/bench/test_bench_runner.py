"""The benchmark runner end to end on a tiny generated Dyn-THOR dataset: tables, cache, resume."""

import json

import pytest

from dsg_env.bench import BenchConfig, run_benchmark, write_report
from dsg_env.bench.runner import (
    REFERENCE_S_PER_KEYFRAME,
    default_workers,
    estimate_seconds,
    load_cached,
    run_task,
    task_keyframes,
)
from dsg_env.cli import main
from dsg_env.data.dynthor import DynThorDataset, generate_dataset, preset_config


def _cfg(**kw):
    return BenchConfig(methods=["dsg", "conceptgraphs"], width=96, height=72, map_iterations=3, **kw)


def test_runner_end_to_end_then_resumes_from_cache(tiny_data, tmp_path):
    out = tmp_path / "res"
    logs = []
    res = run_benchmark(tiny_data, out, _cfg(), workers=1, progress=False, log=logs.append)
    assert "0 cached, 2 to run" in logs[0]
    assert [ln.split(":")[0] for ln in logs[1:]] == ["0000_FloorPlan1 dsg", "0000_FloorPlan1 conceptgraphs"]
    assert [(r["sequence"], r["method"]) for r in res["records"]] == [("0000_FloorPlan1", "dsg"),
                                                                      ("0000_FloorPlan1", "conceptgraphs")]
    rep = write_report(res, out)
    assert set(rep["table1"]) == {"dsg", "conceptgraphs"}
    assert set(rep["table3"]) == {"dsg", "conceptgraphs", "dsg-novisual"}
    for m in rep["table1"].values():
        assert 0.0 <= m["precision"] <= 1.0 and 0.0 <= m["recall"] <= 1.0
    # the metrics are the evaluation of the graph actually produced: recount from the record
    rec = res["records"][0]
    assert rec["nodes"]["n_pred"] <= len(rec["graph"]["nodes"])
    assert rec["nodes"]["n_missing"] >= 1  # the relocation's old instances enter MRR
    assert rec["run_info"]["method"] == "dsg" and rec["run_info"]["rasterizer_backend"]
    saved = json.loads((out / "results.json").read_text())
    assert saved["config"]["methods"] == ["dsg", "conceptgraphs"] and saved["package_version"]
    assert "TABLE I" in (out / "tables.txt").read_text() and (out / "node_metrics.png").stat().st_size > 1000
    assert "| Method |" in (out / "report.md").read_text()
    audit = rec["changes"]["audit"]  # oracle perception: culling is traced to ground truth
    assert audit["relocated"] >= 1 and 0 <= audit["relocated_culled"] <= audit["relocated_mapped"] <= audit["relocated"]
    assert 0 <= audit["stable_lost"] <= audit["stable_culled"] <= audit["stable_mapped"]
    assert "relocated_culled" in (out / "tables.txt").read_text()

    # rerun: everything comes from the cache, identical numbers
    logs.clear()
    again = run_benchmark(tiny_data, out, _cfg(), workers=1, progress=False, log=logs.append)
    assert "2 cached, 0 to run" in logs[0]
    assert [r["nodes"] for r in again["records"]] == [json.loads(json.dumps(r["nodes"])) for r in res["records"]]

    # a corrupt cache entry is recomputed; a changed configuration invalidates the cache
    (out / "cache" / "0000_FloorPlan1" / "conceptgraphs.json").write_text("{broken")
    logs.clear()
    run_benchmark(tiny_data, out, _cfg(), workers=1, progress=False, log=logs.append)
    assert "1 cached, 1 to run" in logs[0]
    seq = DynThorDataset(tiny_data)["0000_FloorPlan1"]
    assert load_cached(out, seq, "dsg", _cfg()) is not None
    assert load_cached(out, seq, "dsg", _cfg(stride=2)) is None  # another config: recomputed


def test_bench_cache_keyed_by_dataset_identity(tiny_data, tmp_path):
    """A regenerated dataset with the same sequence names misses the cache; a junk cache entry is recomputed."""
    cfg = BenchConfig(methods=["conceptgraphs"], width=64, height=48, map_iterations=1, novisual=False, stride=2)
    out, logs = tmp_path / "res", []
    a = run_benchmark(tiny_data, out, cfg, workers=1, progress=False, log=logs.append)
    # dataset B: another config (4 keyframes per stage, not 6), the same sequence name
    b_root = tmp_path / "B"
    generate_dataset(b_root, preset_config("small", min_relocated=1, max_relocated=2, trajectory={"keyframes": 4},
                                           fsync=False, threads=1), seeds=[0], progress=False)
    seq_a, seq_b = DynThorDataset(tiny_data)["0000_FloorPlan1"], DynThorDataset(b_root)["0000_FloorPlan1"]
    assert seq_a.name == seq_b.name and seq_a.digest != seq_b.digest
    logs.clear()
    b = run_benchmark(b_root, out, cfg, workers=1, progress=False, log=logs.append)
    assert "0 cached, 1 to run" in logs[0]  # it said "1 cached" and printed A's numbers under B's manifest
    (ra,), (rb,) = a["records"], b["records"]
    assert ra["timing"]["keyframes"] == 6 and rb["timing"]["keyframes"] == 4  # every 2nd of both stages
    assert (ra["data_digest"], rb["data_digest"]) == (seq_a.digest, seq_b.digest)
    logs.clear()
    assert run_benchmark(b_root, out, cfg, workers=1, progress=False, log=logs.append)["records"][0]["timing"]["keyframes"] == 4
    assert "1 cached, 0 to run" in logs[0]
    assert load_cached(out, seq_a, "conceptgraphs", cfg) is None and load_cached(out, seq_b, "conceptgraphs", cfg)
    # entries that are not records, or lack the metrics: a miss (recomputed), not a crash
    p = out / "cache" / "0000_FloorPlan1" / "conceptgraphs.json"
    good = json.loads(p.read_text())
    for junk in ([], None, 3, "x", {k: v for k, v in good.items() if k != "nodes"}, {**good, "nodes": None},
                 {**good, "method": "dsg"}):
        p.write_text(json.dumps(junk))
        assert load_cached(out, seq_b, "conceptgraphs", cfg) is None, junk


def test_bad_inputs_name_the_problem(tiny_data, tmp_path):
    with pytest.raises(ValueError, match="unknown method"):
        run_benchmark(tiny_data, tmp_path, BenchConfig(methods=["dsg", "nope"]), progress=False)
    with pytest.raises(ValueError, match="not in"):
        run_benchmark(tiny_data, tmp_path, BenchConfig(sequences=["9999_FloorPlan9"]), progress=False)
    assert main(["bench", "dynthor", "--data", str(tmp_path / "absent"), "--out", str(tmp_path / "o")]) == 2


def test_corrupt_finished_sequence_stops_the_benchmark_before_it_runs(tiny_data, tmp_path, capsys):
    """A truncated depth PNG: one error line naming it, before any task runs (it used to die mid-run)."""
    import shutil

    data = tmp_path / "data"
    shutil.copytree(tiny_data, data)
    png = data / "0000_FloorPlan1" / "stage2" / "depth" / "000003.png"
    png.write_bytes(png.read_bytes()[:64])
    capsys.readouterr()
    assert main(["bench", "dynthor", "--data", str(data), "--out", str(tmp_path / "o"), "--methods", "dsg"]) == 2
    err = capsys.readouterr().err
    assert "error: " in err and "damaged" in err and "000003.png has 64 bytes" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o" / "cache").exists()


def test_cli_help_lists_the_options(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "dynthor", "--help"])
    text = capsys.readouterr().out
    for opt in ("--methods", "--perception", "--workers", "--executor", "--generate"):
        assert opt in text


@pytest.mark.slow
def test_process_workers_give_the_same_tables(tiny_data, tmp_path):
    a = run_benchmark(tiny_data, tmp_path / "a", _cfg(), workers=1, progress=False)
    # the default workers (one per core) with the keyframe progress queue
    b = run_benchmark(tiny_data, tmp_path / "b", _cfg(), progress=True)
    assert [r["nodes"]["tp"] for r in a["records"]] == [r["nodes"]["tp"] for r in b["records"]]
    assert b["workers"] == default_workers(2) and b["load_average"]["max"] >= 0


@pytest.mark.slow
def test_ray_executor_with_a_local_instance(tiny_data, tmp_path):
    pytest.importorskip("ray")
    res = run_benchmark(tiny_data, tmp_path / "r", _cfg(), workers=2, executor="ray", progress=False)
    assert len(res["records"]) == 2


def test_relocation_audit_traces_culled_objects_to_ground_truth():
    from collections import Counter
    from types import SimpleNamespace as NS

    from dsg_env.bench.runner import relocation_audit

    seq = NS(instance_ids={1: "Mug|a", 2: "Table|b", 3: "Chair|c"},
             relocations=[{"objectId": "Mug|a"}, {"objectId": "Book|d"}])
    objs = {10: NS(source_ids=Counter({"Table|b": 5}), stage_created=0, state="stable"),
            11: NS(source_ids=Counter({"Mug|a": 3}), stage_created=1, state="appeared"),  # the mug's new place
            12: NS(source_ids=Counter({3: 4, 1: 1}), stage_created=0, state="missing")}  # flagged, kept (no-remove)
    removed = [{"source_ids": {"Mug|a": 4}, "stage_created": 0},  # the mug's old instance: culled
               {"source_ids": {"Table|b": 2}, "stage_created": 0}]  # a table fragment; the table survives
    a = relocation_audit(NS(map=NS(objects_by_id=objs, removed=removed)), seq)
    assert a == {"relocated": 2, "relocated_mapped": 1, "relocated_culled": 1, "stable_mapped": 2,
                 "stable_culled": 2, "stable_lost": 0, "stable_culled_ids": ["Chair|c", "Table|b"]}
    objs.pop(12)  # the chair flagged Missing is gone too, with nothing left of it: lost
    removed.append({"source_ids": {"3": 4}, "stage_created": 0})
    assert relocation_audit(NS(map=NS(objects_by_id=objs, removed=removed)), seq)["stable_lost"] == 1
    # a fragment pruned while stage 1 was mapped (before any change) is neither mapped nor culled
    removed.append({"source_ids": {"Sofa|e": 3}, "stage_created": 0, "stage": 0})
    a = relocation_audit(NS(map=NS(objects_by_id=objs, removed=removed)), seq)
    assert a["stable_mapped"] == 2 and "Sofa|e" not in a["stable_culled_ids"]


def test_quiet_benchmark_workers_no_numba_tbb_warning():
    """A worker's thread setup starts numba's pool without the TBB warning (a fresh process, as spawn gives)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = ("from dsg_env.bench.workers import worker_threads; worker_threads(); import numba; "
            "print(numba.threading_layer())")
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING_LAYER")}
    env.update(DSG_BENCH_THREADS="1", PYTHONPATH=str(Path(__file__).resolve().parents[2]), PYTHONWARNINGS="default")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "TBB" not in p.stderr and "NumbaWarning" not in p.stderr, p.stderr
    assert p.stdout.strip() in ("omp", "workqueue")


def test_quiet_benchmark_one_summary_line_per_finished_task():
    from dsg_env.bench.runner import task_summary

    rec = {"sequence": "0000_FloorPlan1", "method": "dsg", "timing": {"keyframes": 12, "mapping_s": 30.2,
                                                                     "per_keyframe_s": 2.52},
           "nodes": {"precision": 0.5, "recall": 0.25, "f1": 1 / 3, "mrr": None}}
    line = task_summary(rec)
    assert "\n" not in line
    assert line.startswith("0000_FloorPlan1 dsg: 12 keyframes in 30 s (2.52 s/kf), nodes P 50.0 R 25.0 F1 33.3")
    assert "MRR n/a (Missing Residual Rate, lower is better)" in line


def test_workers_default_to_one_process_per_core_bounded_by_tasks_and_memory(monkeypatch):
    import dsg_env.bench.workers as workers

    monkeypatch.setattr(workers, "usable_cores", lambda: 4)
    assert default_workers(10) == 4 and default_workers(3) == 3 and default_workers(0) == 1
    monkeypatch.setattr(workers.os, "sysconf", lambda name: {"SC_PAGE_SIZE": 4096,
                                                            "SC_PHYS_PAGES": 5 * 2**30 // 4096}[name])
    assert default_workers(10) == 2  # 5 GB: two workers of WORKER_MEMORY_GB


def test_estimate_counts_keyframes_and_prefers_measured_times(tiny_data):
    seq = DynThorDataset(tiny_data)[0]
    cfg = _cfg(stride=2)
    n = task_keyframes(seq, cfg)
    assert n == sum(-(-seq.num_keyframes(st) // 2) for st in seq.stages) and n > 0
    scale = 96 * 72 / (160 * 120)
    tasks = [(seq, "dsg"), (seq, "conceptgraphs")]
    ref = REFERENCE_S_PER_KEYFRAME
    per = (ref["dsg"] + ref["conceptgraphs"]) * scale
    assert estimate_seconds(tasks, cfg, 1) == pytest.approx(n * per)
    assert estimate_seconds(tasks, cfg, 2) == pytest.approx(n * per / 2)
    assert estimate_seconds(tasks, cfg, 1, measured={"dsg": 9.0}) == pytest.approx(
        n * (9.0 + ref["conceptgraphs"] * scale))


def test_run_task_reports_every_keyframe(tiny_data):
    seq = DynThorDataset(tiny_data)[0]
    ticks = []
    rec = run_task(str(seq.root), "conceptgraphs", _cfg(novisual=False), on_keyframe=lambda: ticks.append(1))
    assert len(ticks) == rec["timing"]["keyframes"] == task_keyframes(seq, _cfg())


def test_every_method_and_the_ceiling_has_its_own_task_hash():
    from dsg_env.bench.runner import ALL_METHODS

    cfg = BenchConfig()
    hashes = {m: cfg.task_hash(m) for m in ALL_METHODS}  # the oracle-map ceiling included
    assert len(set(hashes.values())) == len(ALL_METHODS)
    assert BenchConfig(seed=1).task_hash("oracle-map") != hashes["oracle-map"]
