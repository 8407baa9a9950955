"""Task success of an agent against the accuracy of the scene graph it was given.

For each graph source, ``episodes`` episodes (seeds ``seed .. seed + episodes - 1``, the same for
every source, so scenes, relocations and goals match) are run with the chosen agent. Per episode:
success, SPL, episode length, and the accuracy of the graph the agent saw at the end of the episode
(node precision / recall / F1 and MRR, :meth:`dsg_env.envs.DynamicSceneEnv.graph_accuracy`:
``evaluate_nodes`` against the simulator's ground truth, boxes, exact labels). Means per source go
into a JSON report and a PNG plot of success (and SPL) against node F1.
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

__all__ = ["AGENTS", "evaluate_sources", "make_agent", "plot_results", "run_episodes"]

AGENTS = ("planner", "random", "ppo")


def make_agent(name: str, env, seed: int = 0, model_path: str | None = None):
    """``planner`` | ``random`` | ``ppo`` (needs ``model_path``; see :func:`agents.ppo.load_policy`: a
    model without its ``.policy.pt`` loads through ``PPO.load``, which runs pickled code)."""
    if name == "planner":
        from agents.planner import GraphPlannerAgent

        return GraphPlannerAgent(env)
    if name == "random":
        from agents.random_agent import RandomAgent

        return RandomAgent(env.action_space, seed=seed)
    if name == "ppo":
        if not model_path:
            raise ValueError("agent 'ppo' needs model_path (a model.zip saved by agents.ppo.train)")
        from agents.ppo import PPOAgent, load_policy

        # the weights-only state dict beside the zip when there is one; PPO.load (unpickling) otherwise
        return PPOAgent(load_policy(model_path, env))
    raise ValueError(f"unknown agent {name!r}; choose one of {AGENTS}")


def run_episodes(task: str, graph_source: str, seeds, agent: str = "planner", model_path: str | None = None,
                 env_kwargs: dict | None = None, progress: bool = False) -> list[dict]:
    """One record per seed: success, spl, length, graph accuracy, timing."""
    import gymnasium as gym

    import tasks  # noqa: F401  (registers the ids, also in worker processes)

    env = gym.make(task, graph_source=graph_source, **(env_kwargs or {}))
    ag = make_agent(agent, env, model_path=model_path)
    out = []
    for seed in tqdm(list(seeds), desc=graph_source, disable=None if progress else True):
        t0 = time.perf_counter()
        obs, info = env.reset(seed=int(seed))
        if hasattr(ag, "rng"):
            ag.rng = np.random.default_rng(int(seed))
        ag.reset(obs, info)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(ag.act(obs, info))
            done = term or trunc
        acc = env.unwrapped.graph_accuracy()
        out.append({"seed": int(seed), "scene": info["scene"], "success": float(info.get("success", False)),
                    "spl": float(info.get("spl", 0.0)), "length": int(info["step"]),
                    "goal": info.get("goal_category"), "answer_f1": info.get("answer_f1"),
                    "node_precision": acc["precision"], "node_recall": acc["recall"], "node_f1": acc["f1"],
                    "mrr": acc["mrr"], "seconds": time.perf_counter() - t0})
    env.close()
    return out


def _nanmean(xs) -> float:
    v = [float(x) for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(v)) if v else math.nan


def _summary(records: list[dict]) -> dict:
    keys = ("success", "spl", "length", "node_precision", "node_recall", "node_f1", "mrr", "seconds")
    s = {k: _nanmean(r[k] for r in records) for k in keys}
    if any(r.get("answer_f1") is not None for r in records):
        s["answer_f1"] = _nanmean(r.get("answer_f1") for r in records)
    s["episodes"] = len(records)
    return s


def evaluate_sources(task: str, graph_sources, episodes: int, agent: str = "planner", seed: int = 0,
                     workers: int = 1, model_path: str | None = None, env_kwargs: dict | None = None,
                     progress: bool = True) -> dict:
    """Run every source on the same seeds; ``workers`` > 1 runs (source, seed chunk) jobs in processes."""
    sources = list(graph_sources)
    seeds = list(range(int(seed), int(seed) + int(episodes)))
    records: dict[str, list[dict]] = {s: [] for s in sources}
    if int(workers) <= 1:
        for s in sources:
            records[s] = run_episodes(task, s, seeds, agent, model_path, env_kwargs, progress)
    else:
        chunks = [seeds[i::int(workers)] for i in range(int(workers))]
        jobs = [(s, c) for s in sources for c in chunks if c]
        with ProcessPoolExecutor(max_workers=int(workers)) as ex:
            futs = {ex.submit(run_episodes, task, s, c, agent, model_path, env_kwargs, False): s for s, c in jobs}
            for f in tqdm(futs, desc="jobs", disable=None if progress else True):
                records[futs[f]].extend(f.result())
        for s in sources:
            records[s].sort(key=lambda r: r["seed"])
    return {"task": task, "agent": agent, "episodes": int(episodes), "seed": int(seed),
            "env_kwargs": dict(env_kwargs or {}),
            "summary": {s: _summary(records[s]) for s in sources}, "episodes_detail": records}


def format_table(report: dict) -> str:
    """The summary as an aligned text table."""
    head = f"{'graph source':<14} {'success':>8} {'SPL':>6} {'length':>7} {'node F1':>8} {'node P':>7} " \
           f"{'node R':>7} {'MRR':>6} {'s/ep':>6}"
    lines = [f"{report['task']}  agent={report['agent']}  episodes={report['episodes']}", head, "-" * len(head)]
    for s, m in report["summary"].items():
        lines.append(f"{s:<14} {m['success']:>8.3f} {m['spl']:>6.3f} {m['length']:>7.1f} {m['node_f1']:>8.3f} "
                     f"{m['node_precision']:>7.3f} {m['node_recall']:>7.3f} {m['mrr']:>6.3f} {m['seconds']:>6.2f}")
    from dsg_env.eval.tables import MRR_NOTE

    return "\n".join(lines + [MRR_NOTE])


def plot_results(report: dict, path: str | Path) -> Path:
    """PNG: success and SPL per source against node F1 of the graph the agent saw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=120)
    for s, m in report["summary"].items():
        f1 = 0.0 if math.isnan(m["node_f1"]) else m["node_f1"]
        ax.scatter([f1], [m["success"]], marker="o", s=45)
        ax.scatter([f1], [m["spl"]], marker="x", s=35, color=ax.collections[-1].get_facecolor()[0])
        ax.annotate(s, (f1, m["success"]), textcoords="offset points", xytext=(5, 4), fontsize=8)
    ax.set_xlabel("node F1 of the agent's scene graph (episode end)")
    ax.set_ylabel("success (o) / SPL (x)")
    ax.set_xlim(-0.05, 1.05)
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.set_title(f"{report['task']} ({report['agent']}, {report['episodes']} episodes)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_report(report: dict, out_dir: str | Path) -> tuple[Path, Path]:
    """``<out_dir>/agents_eval.json`` and ``agents_eval.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js = out / "agents_eval.json"
    js.write_text(json.dumps(report, indent=2, default=float))
    return js, plot_results(report, out / "agents_eval.png")
