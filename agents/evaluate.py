"""Task success of an agent against the accuracy of the scene graph it was given.

For each graph source, ``episodes`` episodes (seeds ``seed .. seed + episodes - 1``, the same for
every source, so scenes, relocations and goals match) are run with the chosen agent. Per episode:
success, SPL, episode length, and the accuracy of the graph the agent saw at the end of the episode
(node precision / recall / F1 and MRR, :meth:`dsg_env.envs.DynamicSceneEnv.graph_accuracy`:
``evaluate_nodes`` against the simulator's ground truth, boxes, exact labels). Means per source go
into a JSON report and a PNG plot of success (and SPL) against node F1.

:func:`noise_sweep` runs the agent on the ``noisy-oracle`` source at several scales of one noise
model (:meth:`dsg_env.envs.noisy_graph.NoiseModel.scaled`, the same seeds at every scale): the
curve of task success against the node F1 of the graph, written as JSON, CSV and PNG.
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

__all__ = ["AGENTS", "DEFAULT_SCALES", "calibrate_noise", "evaluate_sources", "format_sweep", "make_agent", "noise_sweep",
           "play_episodes", "plot_results", "run_episodes", "write_sweep"]

AGENTS = ("planner", "random", "ppo")
#: Noise scales of a sweep: the oracle, fractions and multiples of the calibrated model.
DEFAULT_SCALES = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0)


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


def play_episodes(env, agent, seeds, accuracy: bool = True, progress: bool = False, desc: str | None = None):
    """Run ``agent`` (``reset`` / ``act``) on ``env`` for one episode per seed: one record each
    (success, spl, length, goal, answer F1, timing, and with ``accuracy`` the episode-end graph's
    node precision / recall / F1 and MRR, :meth:`~dsg_env.envs.DynamicSceneEnv.graph_accuracy`)."""
    out = []
    for seed in tqdm(list(seeds), desc=desc, disable=None if progress else True):
        t0 = time.perf_counter()
        obs, info = env.reset(seed=int(seed))
        if hasattr(agent, "rng"):
            agent.rng = np.random.default_rng(int(seed))
        agent.reset(obs, info)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(agent.act(obs, info))
            done = term or trunc
        rec = {"seed": int(seed), "scene": info["scene"], "success": float(info.get("success", False)),
               "spl": float(info.get("spl", 0.0)), "length": int(info["step"]), "goal": info.get("goal_category"),
               "answer_f1": info.get("answer_f1")}
        if accuracy:
            acc = env.unwrapped.graph_accuracy()
            rec.update(node_precision=acc["precision"], node_recall=acc["recall"], node_f1=acc["f1"], mrr=acc["mrr"])
        rec["seconds"] = time.perf_counter() - t0
        out.append(rec)
    return out


def run_episodes(task: str, graph_source: str, seeds, agent: str = "planner", model_path: str | None = None,
                 env_kwargs: dict | None = None, progress: bool = False) -> list[dict]:
    """One record per seed (:func:`play_episodes`) of ``agent`` on a new env of ``task``."""
    import gymnasium as gym

    import tasks  # noqa: F401  (registers the ids, also in worker processes)

    env = gym.make(task, graph_source=graph_source, **(env_kwargs or {}))
    try:
        return play_episodes(env, make_agent(agent, env, model_path=model_path), seeds, progress=progress,
                             desc=graph_source)
    finally:
        env.close()


def _shown(frame, old: dict, ids: dict, px: int, looked: set, seen: set) -> None:
    """Add what a graph-update frame shows, as the ``noisy-oracle`` reads it: the old places of ``old``
    (id -> box) to ``looked``, the objects (instance id -> object id) with ``px`` pixels to ``seen``."""
    from dsg_env.envs.noisy_graph import frame_shows, place_seen

    looked.update(k for k, b in old.items() if k not in looked and place_seen(b, frame, px))
    seen |= frame_shows(frame, ids, px)


def calibrate_noise(task: str, seeds, graph_source: str = "dsg", agent: str = "planner",
                    model_path: str | None = None, env_kwargs: dict | None = None, progress: bool = False):
    """A :class:`~dsg_env.envs.noisy_graph.NoiseModel` measured on the env's own ``graph_source``
    graphs: the agent's episodes on ``seeds`` (use seeds you do not report on), each episode-end
    graph against the ground truth of then (:meth:`NoiseModel.from_episodes`); the ghost rate counts
    only the moved objects whose old place one of the agent's graph-update frames showed
    (:func:`~dsg_env.envs.noisy_graph.place_seen`), and the misses of the objects those frames or the
    walkthrough's showed give ``seen_miss_rate``, as the ``noisy-oracle`` applies them."""
    import gymnasium as gym

    import tasks  # noqa: F401
    from dsg_env.envs.noisy_graph import NoiseModel

    env = gym.make(task, graph_source=graph_source, **(env_kwargs or {}))
    # the same seeds on the noisy-oracle: the objects its walkthrough shows (the seen_miss_rate's frames)
    probe = gym.make(task, graph_source="noisy-oracle",
                     **{**(env_kwargs or {}), "graph_noise": {"seen_miss_rate": 0.0}})
    base = env.unwrapped
    ag = make_agent(agent, env, model_path=model_path)
    eps = []
    px = NoiseModel().seen_pixels
    for seed in tqdm(list(seeds), desc=f"calibrate {graph_source}", disable=None if progress else True):
        obs, info = env.reset(seed=int(seed))
        probe.reset(seed=int(seed))
        ag.reset(obs, info)
        moved = set(base.moved_ids)
        old = {f"{o.object_id}#old": o.aabb for o in base.prior_objects if o.object_id in moved}
        ids = {o.instance_id: o.object_id for o in base.sim.objects() if not o.structural}
        looked, seen = set(), set(probe.unwrapped.source.walkthrough_shown) - moved
        _shown(base._frame, old, ids, px, looked, seen)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(ag.act(obs, info))
            done = term or trunc
            if base.step_count % base.config.graph_every == 0:
                _shown(base._frame, old, ids, px, looked, seen)
        eps.append({"graph": base.scene_graph, "gt": base.ground_truth_objects(), "looked": looked, "seen": seen,
                    "skip": moved - seen})  # a move no frame showed: the noisy-oracle withholds it (track_changes)
    env.close()
    probe.close()
    return NoiseModel.from_episodes(eps, {"task": task, "graph_source": graph_source, "agent": agent,
                                          "seeds": [int(s) for s in seeds], "env_kwargs": dict(env_kwargs or {})})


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
    return {"task": task, "agent": agent, "model": None if model_path is None else str(model_path),
            "episodes": int(episodes), "seed": int(seed), "env_kwargs": _jsonable_kwargs(env_kwargs),
            "summary": {s: _summary(records[s]) for s in sources}, "episodes_detail": records}


def _jsonable_kwargs(env_kwargs: dict | None) -> dict:
    kw = dict(env_kwargs or {})
    if "graph_noise" in kw and hasattr(kw["graph_noise"], "to_dict"):
        kw["graph_noise"] = kw["graph_noise"].to_dict()
    return kw


def noise_sweep(task: str, episodes: int, scales=DEFAULT_SCALES, agent: str = "planner", seed: int = 0,
                workers: int = 1, model_path: str | None = None, env_kwargs: dict | None = None,
                noise=None, progress: bool = True) -> dict:
    """The agent on ``noisy-oracle`` at ``noise.scaled(k)`` for every ``k`` in ``scales`` (same seeds).

    ``noise``: what :meth:`~dsg_env.envs.noisy_graph.NoiseModel.coerce` accepts (a ``dsg bench``
    ``results.json``, a dict, None for the defaults). One row per scale: the summary of
    :func:`evaluate_sources` (success, SPL, node P/R/F1, MRR) beside the rates used.
    """
    from dsg_env.envs.noisy_graph import NoiseModel

    base = NoiseModel.coerce(noise)
    kw = {k: v for k, v in (env_kwargs or {}).items() if k != "graph_noise"}
    rows, detail = [], {}
    for k in scales:
        model = base.scaled(float(k))
        rep = evaluate_sources(task, ["noisy-oracle"], episodes, agent=agent, seed=seed, workers=workers,
                               model_path=model_path, env_kwargs={**kw, "graph_noise": model.to_dict()},
                               progress=progress)
        rows.append({"scale": float(k), **rep["summary"]["noisy-oracle"],
                     "noise": {n: getattr(model, n) for n in _RATES}})
        detail[f"{float(k):g}"] = rep["episodes_detail"]["noisy-oracle"]
    return {"task": task, "agent": agent, "model": None if model_path is None else str(model_path),
            "episodes": int(episodes), "seed": int(seed), "scales": [float(k) for k in scales],
            "env_kwargs": kw, "base_noise": base.to_dict(), "rows": rows, "episodes_detail": detail}


_RATES = ("miss_rate", "seen_miss_rate", "label_rate", "box_error_rate", "box_jitter", "duplicate_rate", "ghost_rate",
          "spurious_rate")
_SWEEP_COLUMNS = ("scale", "success", "spl", "length", "node_f1", "node_precision", "node_recall", "mrr",
                  "episodes", "seconds")


def format_sweep(sweep: dict) -> str:
    """The sweep as an aligned text table (one row per noise scale)."""
    head = f"{'scale':>6} {'success':>8} {'SPL':>6} {'length':>7} {'node F1':>8} {'node P':>7} {'node R':>7} " \
           f"{'MRR':>6} {'miss':>5} {'ghost':>5}"
    lines = [f"{sweep['task']}  agent={sweep['agent']}  noisy-oracle sweep, {sweep['episodes']} episodes per scale",
             head, "-" * len(head)]
    for r in sweep["rows"]:
        lines.append(f"{r['scale']:>6.2f} {r['success']:>8.3f} {r['spl']:>6.3f} {r['length']:>7.1f} "
                     f"{r['node_f1']:>8.3f} {r['node_precision']:>7.3f} {r['node_recall']:>7.3f} {r['mrr']:>6.3f} "
                     f"{r['noise']['miss_rate']:>5.2f} {r['noise']['ghost_rate']:>5.2f}")
    from dsg_env.eval.tables import MRR_NOTE

    return "\n".join(lines + [MRR_NOTE])


def write_sweep(sweep: dict, out_dir: str | Path, sources: dict | None = None) -> tuple[Path, Path, Path]:
    """``<out_dir>/agents_sweep.json`` (everything, with the config), ``agents_sweep.csv`` (one row per
    scale) and ``agents_sweep.png`` (success against node F1; ``sources``: an :func:`evaluate_sources`
    report whose graph sources are drawn beside the curve)."""
    import csv
    import io

    from dsg_env.io import write_text_atomic
    from dsg_env.viz.common import save_figure
    from dsg_env.viz.plots import success_vs_accuracy_figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    full = {**sweep, "sources": None if sources is None else
            {k: sources[k] for k in ("summary", "env_kwargs", "episodes", "seed")}}
    js = write_text_atomic(out / "agents_sweep.json", json.dumps(full, indent=2, default=float))
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*_SWEEP_COLUMNS, *_RATES])
    for r in sweep["rows"]:
        w.writerow([r[c] for c in _SWEEP_COLUMNS] + [r["noise"][n] for n in _RATES])
    cs = write_text_atomic(out / "agents_sweep.csv", buf.getvalue())
    pts = [(r["node_f1"], r["success"], f"x{r['scale']:g}") for r in sweep["rows"]
           if math.isfinite(r["node_f1"]) and math.isfinite(r["success"])]
    fig = success_vs_accuracy_figure([p[0] for p in pts], [p[1] for p in pts], labels=[p[2] for p in pts],
                                     groups=["noisy-oracle, noise scale xk"] * len(pts),
                                     xlabel="node F1 of the agent's graph (episode end)",
                                     title=f"{sweep['task']} ({sweep['agent']}, {sweep['episodes']} episodes per point)")
    ax = fig.axes[0]
    ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", color="#1f77b4", alpha=0.4, zorder=1)
    for name, m in ((sources or {}).get("summary") or {}).items():  # beside the curve, not in its fit
        if math.isfinite(m["node_f1"]) and math.isfinite(m["success"]):
            ax.scatter([m["node_f1"]], [m["success"]], marker="s", s=46, color="#ff7f0e", edgecolors="black",
                       linewidths=0.6, zorder=3, label="graph sources" if name == next(iter(sources["summary"])) else None)
            ax.annotate(name, (m["node_f1"], m["success"]), textcoords="offset points", xytext=(4, -10), fontsize=7)
    ax.set_xlim(-0.05, 1.05)
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=8, loc="lower right")
    png = save_figure(fig, out / "agents_sweep.png", close=True)
    return Path(js), Path(cs), Path(png)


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
    from dsg_env.io import write_text_atomic

    write_text_atomic(js, json.dumps(report, indent=2, default=float))
    return js, plot_results(report, out / "agents_eval.png")
