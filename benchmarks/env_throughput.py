"""Environment throughput per graph source, and the planner's success / SPL per graph source.

    .venv/bin/python benchmarks/env_throughput.py                       # throughput + planner table
    .venv/bin/python benchmarks/env_throughput.py --episodes 30 --planner-sources oracle,stale,none,dsg

Part 1 (throughput): one env per source on ``DSG/ObjectSearch-Kitchen-v0`` (96x96, defaults), with
a walkthrough map cache in a fresh folder (``--cache-dir``, default a temporary one, never the
user's): a cold reset (DSG-family sources map the walkthrough and fill the cache), the median of five warm resets of
the same seed (the map loaded from the cache), then ``--steps`` random non-Stop actions; steps/s
with the ratio to the oracle in the same run, and the targets of issue 16 (oracle >= 500 steps/s,
DSG-family with graph_every=5 >= 20 steps/s, warm reset <= 1.0 s). The load average is printed
beside the table (the machine is shared: compare ratios, not seconds, across runs).

Part 2 (planner): :class:`agents.planner.GraphPlannerAgent` on ``--task`` (default
``DSG/MovedObjectSearch-v0``) over ``--episodes`` seeds per source (the same seeds for every
source); success, SPL, episode length and node F1 / MRR of the graph at the episode end.

``--train-mix`` (instead of parts 1 and 2): the env as ``dsg agents train`` runs it, aggregate
steps/s of ``--train-envs`` (2) ``SubprocVecEnv`` workers built by ``agents.ppo.make_vec_env`` with
the training options (``agents.ppo.training_env_kwargs``: ``failed_stop_ends=False``, the training
Stop penalty, the keys the policy does not read dropped, no shading), resets included, under the training's episode lengths: uniformly random
actions (Stop included) with episodes truncated at ``--episode-steps`` (default 35, about the mean
training-episode length of the 100k recipe, ``results/agents_learning/progress_cli_pathcue100k.csv``)
for ``--mix-steps`` steps per round, oracle source. The wall steps/s and the CPU seconds per 1000
steps (main process + workers) are printed; with ``--ref PATH`` (another checkout, e.g. ``main``)
the same measurement of that tree runs in alternate rounds (``--rounds``) in the same run, and the
table gives the ratio (the machine is shared: compare the ratio and the CPU seconds).

    .venv/bin/python benchmarks/env_throughput.py --train-mix --ref /path/to/main --rounds 2

``--ref PATH`` without ``--train-mix`` does the same for part 1: alternate rounds of the reference
checkout and this one, each in a fresh process on the same map cache, every row with its tree and round
and a last line per source with this / ref steps/s.

    .venv/bin/python benchmarks/env_throughput.py --sources oracle,dsg --episodes 0 --ref /path/to/main
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

# DSG_BENCH_ROOT: the tree to measure (--train-mix --ref runs this script on another checkout)
sys.path.insert(0, os.environ.get("DSG_BENCH_ROOT") or str(Path(__file__).resolve().parents[1]))

import tasks  # noqa: E402,F401
from agents.evaluate import evaluate_sources, format_table  # noqa: E402

# issue 16 targets (2 cores, 96x96): steps/s per source; warm-cache reset seconds of the DSG-family sources
TARGETS = {"oracle": 500.0, "dsg": 20.0, "dsg-single": 20.0, "dynamicgsg": 20.0, "conceptgraphs": 20.0}
WARM_RESET_TARGET_S = 1.0
WARM_RESETS = 5  # warm resets per source; the table gives their median


def throughput(source: str, steps: int, graph_every: int, cache_dir: str, seed: int = 0, threads="default") -> dict:
    """One source's resets and steps; ``threads`` (DSG-family sources): ``DSGSourceConfig.threads``
    (an int, None: the process's pools, "default": the env's default)."""
    kw = {} if threads == "default" else {"dsg": {"threads": threads}}
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source=source, graph_every=graph_every, cache_dir=cache_dir,
                   **kw)
    t0 = time.perf_counter()
    env.reset(seed=seed)
    t_cold = time.perf_counter() - t0
    warm = []
    for _ in range(WARM_RESETS):  # the median of a few: one reset is a single noisy sample on a shared machine
        t0 = time.perf_counter()
        env.reset(seed=seed)
        warm.append(time.perf_counter() - t0)
    t_reset = float(np.median(warm))
    status = getattr(env.unwrapped.source, "cache_status", "")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    n = 0
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(5)))
        n += 1
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t0
    env.close()
    threads = getattr(getattr(env.unwrapped.source, "config", None), "threads", "-")
    return {"source": source, "graph_every": graph_every, "cold_reset_s": t_cold, "reset_s": t_reset,
            "cache": status, "steps": n, "steps_per_s": n / dt, "threads": threads}


#: target of issue 17: env steps/s aggregate with 2 processes during training (oracle source)
TRAIN_TARGET = 300.0


def _cpu_of(pids) -> float:
    """CPU seconds (user + system) of the processes ``pids`` so far (Linux ``/proc``; nan elsewhere)."""
    try:
        tick = os.sysconf("SC_CLK_TCK")
        return sum(sum(int(x) for x in Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[11:13]) / tick
                   for p in pids)
    except (OSError, ValueError):
        return float("nan")


def train_mix(steps: int, episode_steps: int, n_envs: int = 2, seed: int = 0, source: str = "oracle") -> dict:
    """Steps/s of the training envs (see the module docstring) of the tree first on ``sys.path``."""
    import agents.ppo as ppo

    task = "DSG/ObjectSearch-Kitchen-v0"
    if hasattr(ppo, "training_env_kwargs"):  # train()'s own options
        kw, drop = ppo.training_env_kwargs(task, source, int(episode_steps))
        venv = ppo.make_vec_env(task, n_envs, seed, "subproc", drop, graph_source=source, **kw)
    else:  # a reference tree that predates it: the options train() passed there
        kw = {"failed_stop_ends": False, "failed_stop_penalty": ppo.TRAIN_FAILED_STOP_PENALTY,
              "max_steps": int(episode_steps), "max_episode_steps": int(episode_steps)}
        venv = ppo.make_vec_env(task, n_envs, seed, "subproc", graph_source=source, **kw)
    rng = np.random.default_rng(seed)
    pids = [pr.pid for pr in venv.processes]
    venv.reset()
    c0, w0 = time.process_time(), _cpu_of(pids)
    t0 = time.perf_counter()
    n = episodes = 0
    while n < steps:
        _, _, dones, _ = venv.step(rng.integers(0, 6, size=n_envs))
        n += n_envs
        episodes += int(np.sum(dones))
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0 + _cpu_of(pids) - w0
    venv.close()
    return {"steps": n, "episodes": episodes, "wall_s": dt, "steps_per_s": n / dt, "cpu_s_per_1000": 1000 * cpu / n}


def train_mix_table(args) -> list[dict]:
    """Alternate rounds of ``args.ref`` (this script run in a subprocess with that tree first on the
    path) and this tree; prints the table."""
    rows = []
    load0 = os.getloadavg()
    for r in range(int(args.rounds)):
        for tree in ([args.ref] if args.ref else []) + [None]:
            flags = ["--train-mix", "--mix-steps", str(args.mix_steps), "--episode-steps", str(args.episode_steps),
                     "--train-envs", str(args.train_envs), "--seed", str(args.seed + r)]
            res = _tree_run(tree, flags)  # each round a fresh process: caches start cold
            res.update(tree="this" if tree is None else str(tree), round=r)
            rows.append(res)
            print(f"  round {r} {res['tree']}: {res['steps_per_s']:.1f} steps/s, {res['cpu_s_per_1000']:.1f} CPU s "
                  f"per 1000 steps, {res['episodes']} episodes", flush=True)
    load1 = os.getloadavg()
    print(f"\nTraining-env throughput, DSG/ObjectSearch-Kitchen-v0 oracle, {args.train_envs} subprocess envs, random "
          f"actions, episodes truncated at {args.episode_steps} steps, {args.mix_steps} steps a round (load average "
          f"{load0[0]:.2f} at start, {load1[0]:.2f} at end, {os.cpu_count()} CPUs)")
    head = f"{'tree':<40} {'steps/s':>8} {'CPU s/1000 steps':>16} {'vs ref':>7} {'target':>7} {'ok':>3}"
    print(head)
    print("-" * len(head))
    trees = list(dict.fromkeys(r["tree"] for r in rows))
    mean = {t: float(np.mean([r["steps_per_s"] for r in rows if r["tree"] == t])) for t in trees}
    cpu = {t: float(np.mean([r["cpu_s_per_1000"] for r in rows if r["tree"] == t])) for t in trees}
    ref = next((t for t in trees if t != "this"), None)
    for t in trees:
        ratio = mean[t] / mean[ref] if ref else float("nan")
        print(f"{t[-40:]:<40} {mean[t]:>8.1f} {cpu[t]:>16.1f} {ratio:>7.2f} {TRAIN_TARGET:>7.0f} "
              f"{'yes' if mean[t] >= TRAIN_TARGET else 'NO':>3}")
    return rows


def measure_sources(args, cache: str, quiet: bool = False) -> list[dict]:
    """Part 1 of the tree first on ``sys.path``: :func:`throughput` of every ``--sources`` entry (DSG-family
    sources once per ``--dsg-threads`` value)."""
    rows = []
    thread_list = [None if t == "none" else t if t == "default" else int(t) for t in args.dsg_threads.split(",") if t]
    for s in [x for x in args.sources.split(",") if x]:
        live = s in TARGETS and s != "oracle"
        for t in thread_list if live else ["default"]:
            rows.append(throughput(s, args.dsg_steps if live else args.steps, 5 if live else 1, cache, args.seed, t))
            if not quiet:
                print(f"  measured {s} (threads {rows[-1]['threads']}): cold reset {rows[-1]['cold_reset_s']:.2f} "
                      f"s, warm reset {rows[-1]['reset_s']:.2f} s, {rows[-1]['steps_per_s']:.1f} steps/s", flush=True)
    return rows


def _tree_run(tree: str | None, flags: list[str]) -> dict | list:
    """This script with ``flags`` and ``--json-only`` in a fresh process on ``tree`` (None: this checkout)."""
    import subprocess

    root = Path(tree).resolve() if tree is not None else Path(__file__).resolve().parents[1]
    env = {**os.environ, "DSG_BENCH_ROOT": str(root), "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, __file__, *flags, "--json-only"], env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"the run on {root} failed: {(out.stderr.strip().splitlines() or ['?'])[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def throughput_rows(args, cache: str) -> list[dict]:
    """Part 1 with ``--ref``: alternate rounds of the reference checkout and this one, each a fresh process on
    the same map cache (a first round fills it); one row per tree, source and round, with ``tree`` and
    ``round``, then each tree's mean steps/s and its ratio to the reference's."""
    flags = ["--sources", args.sources, "--steps", str(args.steps), "--dsg-steps", str(args.dsg_steps),
             "--dsg-threads", args.dsg_threads, "--seed", str(args.seed), "--cache-dir", cache]
    rows = []
    for r in range(int(args.rounds)):
        for tree in (args.ref, None):
            for row in _tree_run(tree, flags):
                row.update(tree="this" if tree is None else str(tree), round=r)
                rows.append(row)
                print(f"  round {r} {row['tree'][-30:]}: {row['source']} (threads {row['threads']}) "
                      f"{row['steps_per_s']:.1f} steps/s, warm reset {row['reset_s']:.2f} s (load "
                      f"{os.getloadavg()[0]:.2f})", flush=True)
    print(f"\nsteps/s, mean of {args.rounds} rounds, interleaved:")
    keys = list(dict.fromkeys((r["source"], str(r["threads"])) for r in rows))
    for src, th in keys:
        mean = {t: float(np.mean([r["steps_per_s"] for r in rows if (r["source"], str(r["threads"])) == (src, th)
                                  and r["tree"] == t])) for t in ("this", str(args.ref))}
        print(f"  {src:<14} threads {th:>4}: this {mean['this']:.1f}, ref {mean[str(args.ref)]:.1f}, this / ref "
              f"{mean['this'] / mean[str(args.ref)]:.2f}")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sources", default="oracle,stale,none,dsg,dsg-single,dynamicgsg")
    p.add_argument("--steps", type=int, default=400, help="steps for the cheap sources")
    # 300: later in an episode the map holds more keyframes and more objects are uncertain; over the first 40
    # steps the same tree ran 38.7 steps/s, over 300 18.7 (2026-12-24)
    p.add_argument("--dsg-steps", type=int, default=300, help="steps for DSG-family sources")
    p.add_argument("--task", default="DSG/MovedObjectSearch-v0")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--planner-sources", default="oracle,stale,none")
    p.add_argument("--dsg-episodes", type=int, default=None, help="episodes for DSG-family planner sources")
    p.add_argument("--skip-throughput", action="store_true")
    p.add_argument("--out", default=None, help="write the numbers as JSON here")
    p.add_argument("--threads", type=int, default=None,
                   help="torch intra-op threads of this process (default: torch's own; the DSG-family sources "
                        "size their map work with --dsg-threads)")
    p.add_argument("--dsg-threads", default="default",
                   help="DSG-family sources: comma list of DSGSourceConfig.threads to measure, each its own row "
                        "(an int, 'none': the process's pools; default: the env's default, 1)")
    p.add_argument("--cache-dir", default=None,
                   help="walkthrough map cache folder (default: a fresh temporary folder, so the first reset is cold)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-mix", action="store_true", help="only the training-env throughput (module docstring)")
    p.add_argument("--mix-steps", type=int, default=2000, help="--train-mix: env steps per round (all envs)")
    p.add_argument("--episode-steps", type=int, default=35, help="--train-mix: episode truncation")
    p.add_argument("--train-envs", type=int, default=2, help="--train-mix: subprocess envs")
    p.add_argument("--rounds", type=int, default=2, help="with --ref: rounds (each tree once a round)")
    p.add_argument("--ref", default=None, help="a reference checkout (e.g. main) measured in alternate rounds, "
                   "each tree in a fresh process: the throughput table (or --train-mix) per tree with the ratio")
    p.add_argument("--json-only", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    results: dict = {"argv": sys.argv[1:]}
    if args.train_mix:
        if args.json_only:
            print(json.dumps(train_mix(args.mix_steps, args.episode_steps, args.train_envs, args.seed)))
            return 0
        results["train_mix"] = train_mix_table(args)
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(results, indent=2, default=float))
        return 0
    if args.json_only:  # one tree's part-1 rows, for throughput_rows' --ref rounds
        print(json.dumps(measure_sources(args, args.cache_dir, quiet=True), default=float))
        return 0
    if not args.skip_throughput:
        import tempfile

        load0 = os.getloadavg()
        with tempfile.TemporaryDirectory(prefix="dsg-bench-cache-") as tmp:
            cache = args.cache_dir or tmp
            rows = throughput_rows(args, cache) if args.ref else measure_sources(args, cache)
        load1 = os.getloadavg()
        # the oracle of the same tree and round (with --ref), else of this run
        oracle = {(r.get("tree"), r.get("round")): r["steps_per_s"] for r in rows if r["source"] == "oracle"}
        print("\nEnv throughput, DSG/ObjectSearch-Kitchen-v0, 96x96, random actions "
              f"(seed {args.seed}; load average {load0[0]:.2f} at start, {load1[0]:.2f} at end, "
              f"{os.cpu_count()} CPUs)")
        head = f"{'source':<14} {'tree':>12} {'threads':>7} {'graph_every':>11} {'cold reset s':>12} {'warm reset s':>12} {'cold/warm':>9} " \
               f"{'cache':>5} {'steps':>6} {'steps/s':>8} {'vs oracle':>9} {'target':>7} {'ok':>3}"
        print(head)
        print("-" * len(head))
        for r in rows:
            tgt = TARGETS.get(r["source"])
            base = oracle.get((r.get("tree"), r.get("round")))
            ratio = r["steps_per_s"] / base if base else float("nan")
            tree = "" if "tree" not in r else f"{Path(r['tree']).name[-9:]} r{r['round']}"
            ok = tgt is None or r["steps_per_s"] >= tgt
            if r["cache"] in ("hit", "miss"):
                ok = ok and r["reset_s"] <= WARM_RESET_TARGET_S
            print(f"{r['source']:<14} {tree:>12} {str(r['threads']):>7} {r['graph_every']:>11} {r['cold_reset_s']:>12.2f} {r['reset_s']:>12.2f} "
                  f"{r['cold_reset_s'] / max(r['reset_s'], 1e-9):>9.1f} {r['cache']:>5} {r['steps']:>6} "
                  f"{r['steps_per_s']:>8.1f} {ratio:>9.3f} {'' if tgt is None else tgt:>7} "
                  f"{'yes' if ok else 'NO':>3}")
        print(f"targets: steps/s as listed; warm reset of a cached walkthrough map <= {WARM_RESET_TARGET_S} s")
        results["throughput"] = rows
        results["load_average"] = {"start": load0, "end": load1}
    srcs = [x for x in args.planner_sources.split(",") if x] if args.episodes > 0 else []  # --episodes 0: no part 2
    cheap = [s for s in srcs if s not in TARGETS or s == "oracle"]
    live = [s for s in srcs if s not in cheap]
    reports = []
    if cheap:
        reports.append(evaluate_sources(args.task, cheap, args.episodes, env_kwargs={"graph_every": 1}))
    for s in live:
        reports.append(evaluate_sources(args.task, [s], args.dsg_episodes or args.episodes,
                                        env_kwargs={"graph_every": 5}))
    for rep in reports:
        print()
        print(format_table(rep))
    results["planner"] = [{k: v for k, v in r.items() if k != "episodes_detail"} for r in reports]
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
