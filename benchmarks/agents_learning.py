"""Does PPO learn from the scene graph? PPO with the graph vs the same PPO without it.

    .venv/bin/python benchmarks/agents_learning.py --returns                       # why the recipe
    .venv/bin/python benchmarks/agents_learning.py --moved-cues --seed 300         # MovedObjectSearch's cues
    .venv/bin/python benchmarks/agents_learning.py --steps 100000 --seeds 0,1,2    # the study
    .venv/bin/python benchmarks/agents_learning.py --tasks DSG/ObjectSearch-Kitchen-v0,DSG/MovedObjectSearch-Kitchen-v0

Part 1 (``--returns``): mean episode return of three scripted policies on ``DSG/ObjectSearch-Kitchen-v0``
(oracle graph) under the old reward (success 1.0, no failed-Stop penalty, shaping on) and the
task's default reward (the training recipe: success 2.5, failed Stop -1.0): ``stop-at-once``
(``Stop`` at step 1, what PPO collapsed to), ``random`` (uniform over the 6 actions: PPO's initial
policy) and ``planner`` (:class:`agents.planner.GraphPlannerAgent`, a policy that succeeds). Both
returns come from the same episodes (the old reward is the new one minus the success bonus
difference plus the failed-Stop penalty). The recipe is right when ``stop-at-once`` is no longer
the best of the policies PPO starts from.

Part 1b (``--moved-cues``): what ``DSG/MovedObjectSearch-Kitchen-v0``'s observation can carry and what
its reward prefers. A scripted ``cue`` policy that reads only what PPO reads (``goal_path``, else
``explore_path``; ``Stop`` at the end of ``goal_path`` facing its box; walking at a 30-degree pitch),
``cue-fresh`` (the same, but at the end of ``goal_path`` it stops only when ``graph_fresh`` is 1 and
otherwise turns to and fro), ``goal-only`` (``goal_path``, turning in place without it) and
``random``: success and SPL per graph source under the task's rules, and the mean return (plain and
discounted at PPO's 0.95) under the training envs' rules (``agents.ppo.training_env_kwargs``: 150
steps, a failed ``Stop`` goes on at 0.1) with the task's ``explore_shaping`` and with it at 0.

Part 2 (the study): for each task, each arm (``graph``: ``graph_source=oracle``; ``nograph``:
``graph_source=none``, the same network, whose node slots are then all empty) and each seed,
``agents.ppo.train`` with the defaults of ``dsg agents train`` (2 ``SubprocVecEnv`` workers), an
evaluation every ``--eval-every`` env steps on the same ``--eval-episodes`` held-out episodes
(seeds from ``agents.ppo.EVAL_SEED``; training envs draw theirs from the seeds ``seed + rank``),
and a final evaluation on ``--final-episodes`` further held-out episodes (seeds from
``FINAL_SEED``, never looked at while choosing the recipe). Writes ``curves.csv`` (task, arm,
seed, timesteps, success, spl, reward, length, train_return and train_length: the mean return and
length of the last 100 training episodes, wall_s), ``final.csv``, ``results.json`` and
``curves.png`` (success, SPL and training return vs env steps, mean and min/max over seeds) into ``--out``, and
prints the final table with the graph - nograph difference and the targets of issue 17
(graph success >= 0.5 and >= 0.3 above nograph at 100k steps).

Each finished arm is saved as ``--out``/runs/<task>_<arm>_s<seed>/arm.json with the settings it ran under;
a later run with the same settings reads it back instead of training it again (an interrupted study
resumes; ``--fresh`` trains every arm again).

Not a test: minutes to hours of CPU (a 100k-step run with its curve points took 5-9 min, the 12 runs of
both tasks x 2 arms x 3 seeds 95 min, at load 1.5-5 on 2 cores).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one thread per library: the 2 cores are the env workers'

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import tasks  # noqa: E402,F401
from dsg_env.io import write_json_atomic, write_text_atomic  # noqa: E402

ARMS = {"graph": "oracle", "nograph": "none"}
#: seeds of the final held-out evaluation (the curves use agents.ppo.EVAL_SEED onwards).
FINAL_SEED = 20_000
OLD = {"success_reward": 1.0, "failed_stop_penalty": 0.0}


# -- part 1: returns of scripted policies --------------------------------------------------------
def scripted_returns(episodes: int, seed: int = 0, max_steps: int = 200) -> list[dict]:
    from agents.planner import GraphPlannerAgent
    from dsg_env.envs.dynamic_scene import STOP

    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="oracle", graph_every=1, max_steps=max_steps,
                   max_episode_steps=max_steps)
    base = env.unwrapped
    rng = np.random.default_rng(seed)
    rows = []
    for name in ("stop-at-once", "random", "planner"):
        planner = GraphPlannerAgent(env) if name == "planner" else None
        new, old, succ, lens = [], [], [], []
        for ep in range(episodes):
            obs, info = env.reset(seed=seed + ep)
            if planner:
                planner.reset(obs, info)
            ret, done, term = 0.0, False, False
            while not done:
                a = STOP if name == "stop-at-once" else (int(rng.integers(6)) if name == "random"
                                                         else planner.act(obs, info))
                obs, r, term, trunc, info = env.step(a)
                ret += r
                done = term or trunc
            s = bool(info["success"])
            failed_stop = term and not s
            new.append(ret)
            old.append(ret - s * (base.success_reward - OLD["success_reward"])
                       + failed_stop * (base.failed_stop_penalty - OLD["failed_stop_penalty"]))
            succ.append(s)
            lens.append(info["step"])
        rows.append({"policy": name, "episodes": episodes, "success": float(np.mean(succ)),
                     "length": float(np.mean(lens)), "return_old": float(np.mean(old)),
                     "return_new": float(np.mean(new))})
        print(f"  {name}: {rows[-1]}", flush=True)
    env.close()
    return rows


def print_returns(rows: list[dict]) -> None:
    print(f"\nMean return per policy, DSG/ObjectSearch-Kitchen-v0 (oracle), {rows[0]['episodes']} episodes each")
    head = f"{'policy':<14} {'success':>7} {'length':>7} {'old reward':>10} {'new (default)':>13}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['policy']:<14} {r['success']:>7.2f} {r['length']:>7.1f} {r['return_old']:>10.2f} "
              f"{r['return_new']:>13.2f}")
    best_old = max(rows[:2], key=lambda r: r["return_old"])["policy"]
    best_new = max(rows[:2], key=lambda r: r["return_new"])["policy"]
    print(f"of the policies PPO starts from, the old reward prefers {best_old}, the new one {best_new}")


# -- part 1b: MovedObjectSearch's cues ------------------------------------------------------------
class CuePolicy:
    """A policy on MovedObjectSearch's cues alone (``goal_path``, ``explore_path``, ``graph_fresh``, the pitch
    of ``pose``); ``kind``: ``cue``, ``cue-fresh``, ``goal-only`` or ``random`` (part 1b of the docstring)."""

    def __init__(self, kind: str, seed: int = 0):
        self.kind, self.rng, self.flip = kind, np.random.default_rng(seed), False

    def reset(self, obs=None, info=None) -> None:
        self.flip = False

    @staticmethod
    def _steer(cos: float, sin: float) -> int:
        from dsg_env.envs.dynamic_scene import ACTIONS

        if cos < np.cos(np.deg2rad(20)):
            return ACTIONS.index("RotateLeft" if sin > 0 else "RotateRight")
        return ACTIONS.index("MoveAhead")

    def act(self, obs, info=None) -> int:
        from dsg_env.envs.dynamic_scene import ACTIONS, STOP

        if self.kind == "random":
            return int(self.rng.integers(len(ACTIONS)))
        pitch = float(np.rad2deg(obs["pose"][5]))
        if not 15 <= pitch <= 45:
            return ACTIONS.index("LookDown" if pitch < 15 else "LookUp")
        gp, ep = obs["goal_path"], obs["explore_path"]
        if gp[3] > 0.5:
            if gp[0] > 1e-6:
                return self._steer(gp[1], gp[2])
            if gp[1] < np.cos(np.deg2rad(20)):
                return self._steer(gp[1], gp[2])
            if self.kind == "cue-fresh" and obs["graph_fresh"][0] < 0.5:
                self.flip = not self.flip  # wait for the graph to take a frame from here
                return ACTIONS.index("RotateLeft" if self.flip else "RotateRight")
            return STOP
        if self.kind != "goal-only" and ep[3] > 0.5:
            return self._steer(ep[1], ep[2])
        return ACTIONS.index("RotateLeft")


def moved_cues(seed: int, episodes: int, sources=("noisy-oracle", "stale", "oracle"),
               kinds=("cue", "cue-fresh", "goal-only", "random")) -> list[dict]:
    """Part 1b: one row per (kind, source) with success / SPL under the task's rules and, on the first
    source, the training-rule returns with the task's ``explore_shaping`` and with 0."""
    from agents.ppo import training_env_kwargs

    task = "DSG/MovedObjectSearch-Kitchen-v0"
    rows = []
    for src in sources:
        train_kw, _ = training_env_kwargs(task, src)
        train_kw.pop("simulator_settings", None)
        envs = {"eval": gym.make(task, graph_source=src)}
        if src == sources[0]:
            envs["train"] = gym.make(task, graph_source=src, **train_kw)
            envs["train, explore_shaping 0"] = gym.make(task, graph_source=src, explore_shaping=0.0, **train_kw)
        for kind in kinds:
            row = {"policy": kind, "graph_source": src, "episodes": episodes}
            for name, env in envs.items():
                pol = CuePolicy(kind, seed)
                ret, disc, succ, spl_, lens = [], [], [], [], []
                for ep in range(episodes):
                    obs, info = env.reset(seed=seed + ep)
                    pol.reset(obs, info)
                    rs, done = [], False
                    while not done:
                        obs, r, term, trunc, info = env.step(pol.act(obs, info))
                        rs.append(r)
                        done = term or trunc
                    ret.append(sum(rs))
                    disc.append(sum(r * 0.95 ** t for t, r in enumerate(rs)))
                    succ.append(float(info["success"]))
                    spl_.append(float(info["spl"]))
                    lens.append(len(rs))
                if name == "eval":
                    row.update(success=float(np.mean(succ)), spl=float(np.mean(spl_)), length=float(np.mean(lens)))
                else:
                    row[f"return ({name})"] = float(np.mean(ret))
                    row[f"discounted ({name})"] = float(np.mean(disc))
            rows.append(row)
            print(f"  {row}", flush=True)
        for env in envs.values():
            env.close()
    return rows


# -- part 2: learning curves ---------------------------------------------------------------------
def _arm_key(task: str, arm: str, seed: int, args) -> dict:
    """What a finished arm's results depend on: a saved arm is reused only when all of it matches."""
    return {"task": task, "arm": arm, "seed": seed, "steps": args.steps, "n_envs": args.n_envs,
            "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
            "final_episodes": args.final_episodes, "max_steps": args.max_steps}


def _nan_to_none(rows: list[dict]) -> list[dict]:
    return [{k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()} for r in rows]


def load_arm(path: Path, key: dict) -> tuple[list[dict], dict] | None:
    """A finished arm saved by an earlier run of the same settings (``--fresh`` ignores it), else None."""
    if not path.exists():
        return None
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if saved.get("key") != key:
        print(f"  {path}: saved with other settings; running the arm again", flush=True)
        return None
    curve = [{k: (float("nan") if v is None else v) for k, v in r.items()} for r in saved["curve"]]
    return curve, saved["final"]


def run_arm(task: str, arm: str, seed: int, args) -> tuple[list[dict], dict]:
    """Train and evaluate one (task, arm, seed); a finished arm of the same settings is read back instead."""
    log_dir = Path(args.out) / "runs" / f"{task.replace('/', '_')}_{arm}_s{seed}"
    key = _arm_key(task, arm, seed, args)
    done = None if args.fresh else load_arm(log_dir / "arm.json", key)
    if done is not None:
        print(f"  {task} {arm} seed {seed}: resumed from {log_dir / 'arm.json'}", flush=True)
        return done
    curve, final = _train_arm(task, arm, seed, args, log_dir)
    write_json_atomic(log_dir / "arm.json", {"key": key, "curve": _nan_to_none(curve), "final": final},
                      sort_keys=False)  # the csv columns keep their order
    return curve, final


def _train_arm(task: str, arm: str, seed: int, args, log_dir: Path) -> tuple[list[dict], dict]:
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.ppo import EVAL_SEED, TaskEvalCallback, evaluate_model, make_vec_env, train, unused_keys

    source = ARMS[arm]
    kw = {} if args.max_steps is None else {"max_steps": args.max_steps, "max_episode_steps": args.max_steps}
    t0 = time.perf_counter()
    # the keys train() drops from its envs (the policy's observation space has only the others)
    eval_env = make_vec_env(task, 1, EVAL_SEED, "dummy", unused_keys(), graph_source=source, **kw)
    # --eval-every 0: no curve points (eval_freq 0 never evaluates), only the final evaluation
    cb = TaskEvalCallback(eval_env, n_eval_episodes=args.eval_episodes,
                          eval_freq=max(args.eval_every // args.n_envs, 1) if args.eval_every > 0 else 0,
                          deterministic=True, verbose=0)

    class Clock(BaseCallback):  # wall time and the training episodes' return / length at each evaluation point
        def __init__(self):
            super().__init__()
            self.walls: list[float] = []
            self.train: list[dict] = []

        def _on_step(self) -> bool:
            if len(cb.history) > len(self.walls):
                self.walls.append(time.perf_counter() - t0)
                eps = list(self.model.ep_info_buffer)  # SB3's Monitor records, last 100 training episodes
                self.train.append({"train_return": float(np.mean([e["r"] for e in eps])) if eps else float("nan"),
                                   "train_length": float(np.mean([e["l"] for e in eps])) if eps else float("nan")})
            return True

    clock = Clock()
    model = train(task, args.steps, graph_source=source, n_envs=args.n_envs, seed=seed, log_dir=str(log_dir),
                  progress=args.progress, callbacks=[cb, clock], **kw)
    train_s = time.perf_counter() - t0
    eval_env.close()
    nan = {"train_return": float("nan"), "train_length": float("nan")}
    pad = len(cb.history) - len(clock.walls)
    curve = [{"task": task, "arm": arm, "seed": seed, **h, **tr, "wall_s": w}
             for h, tr, w in zip(cb.history, clock.train + [nan] * pad, clock.walls + [train_s] * pad)]
    fin = evaluate_model(model, task, args.final_episodes, seed=FINAL_SEED, graph_source=source, **kw)
    final = {"task": task, "arm": arm, "seed": seed, "steps": int(model.num_timesteps), "train_s": train_s,
             "steps_per_s": model.num_timesteps / train_s, **fin}
    print(f"  {task} {arm} seed {seed}: {final}", flush=True)
    return curve, final


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def plot_curves(curves: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task_list = list(dict.fromkeys(r["task"] for r in curves))
    fig, axes = plt.subplots(len(task_list), 3, figsize=(15, 3.6 * len(task_list)), squeeze=False)
    for i, task in enumerate(task_list):
        for j, metric in enumerate(("success", "spl", "train_return")):
            ax = axes[i, j]
            for arm, colour in (("graph", "tab:blue"), ("nograph", "tab:orange")):
                rows = [r for r in curves if r["task"] == task and r["arm"] == arm]
                if not rows:
                    continue
                steps = sorted({r["timesteps"] for r in rows})
                vals = [[r[metric] for r in rows if r["timesteps"] == s] for s in steps]
                mean = [float(np.mean(v)) for v in vals]
                ax.plot(steps, mean, color=colour, marker="o", label=f"{arm} ({ARMS[arm]})")
                ax.fill_between(steps, [min(v) for v in vals], [max(v) for v in vals], color=colour, alpha=0.2)
            ax.set_title(f"{task}: {metric}")
            ax.set_xlabel("env steps")
            if metric != "train_return":  # the training episodes' mean return has no fixed range
                ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def print_final(finals: list[dict]) -> None:
    print("\nFinal held-out evaluation (deterministic policy), mean over seeds")
    head = f"{'task':<32} {'arm':<8} {'seeds':>5} {'steps':>7} {'success':>7} {'SPL':>6} {'length':>7} " \
           f"{'train s':>8} {'steps/s':>7}"
    print(head)
    print("-" * len(head))
    for task in dict.fromkeys(f["task"] for f in finals):
        means = {}
        for arm in ARMS:
            rows = [f for f in finals if f["task"] == task and f["arm"] == arm]
            if not rows:
                continue
            m = {k: float(np.mean([r[k] for r in rows])) for k in ("steps", "success", "spl", "episode_length",
                                                                    "train_s", "steps_per_s")}
            means[arm] = m
            print(f"{task:<32} {arm:<8} {len(rows):>5} {m['steps']:>7.0f} {m['success']:>7.2f} {m['spl']:>6.2f} "
                  f"{m['episode_length']:>7.1f} {m['train_s']:>8.0f} {m['steps_per_s']:>7.1f}")
        if len(means) == 2:
            d = means["graph"]["success"] - means["nograph"]["success"]
            ok = means["graph"]["success"] >= 0.5 and d >= 0.3
            print(f"{task:<32} graph - nograph success: {d:+.2f} (target: graph >= 0.5 and >= +0.3: "
                  f"{'yes' if ok else 'NO'})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--returns", action="store_true", help="part 1 only: returns of scripted policies")
    p.add_argument("--returns-episodes", type=int, default=10)
    p.add_argument("--moved-cues", action="store_true", help="part 1b only: MovedObjectSearch's cue policies")
    p.add_argument("--seed", type=int, default=300, help="first episode seed of --moved-cues")
    p.add_argument("--cue-episodes", type=int, default=40)
    p.add_argument("--tasks", default="DSG/ObjectSearch-Kitchen-v0")
    p.add_argument("--arms", default="graph,nograph")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--n-envs", type=int, default=2)
    p.add_argument("--eval-every", type=int, default=10_000, help="env steps between curve points (0: none)")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--final-episodes", type=int, default=30)
    p.add_argument("--max-steps", type=int, default=None, help="episode limit (default: the task's, 500); "
                   "a smaller one only for a quick check of the script")
    p.add_argument("--progress", action="store_true")
    p.add_argument("--out", default="results/agents_learning")
    p.add_argument("--fresh", action="store_true", help="train every arm again, even those finished in --out "
                   "with the same settings (by default they are read back: an interrupted study resumes)")
    args = p.parse_args(argv)
    out = Path(args.out)
    results: dict = {"argv": sys.argv[1:] if argv is None else list(argv)}
    if args.returns:
        rows = scripted_returns(args.returns_episodes)
        print_returns(rows)
        write_json_atomic(out / "returns.json", {**results, "returns": rows})
        return 0
    if args.moved_cues:
        rows = moved_cues(args.seed, args.cue_episodes)
        write_json_atomic(out / f"moved_cues_seed{args.seed}.json", {**results, "moved_cues": rows})
        return 0
    arms = [a for a in args.arms.split(",") if a]
    bad = [a for a in arms if a not in ARMS]
    if bad:
        p.error(f"--arms: unknown {bad}; choose from {list(ARMS)}")
    curves, finals = [], []
    t0 = time.perf_counter()
    for task in [t for t in args.tasks.split(",") if t]:
        for seed in [int(s) for s in args.seeds.split(",") if s]:
            for arm in arms:
                c, f = run_arm(task, arm, seed, args)
                curves += c
                finals.append(f)
                write_text_atomic(out / "curves.csv", _csv(curves))  # partial results survive an interrupt
                write_text_atomic(out / "final.csv", _csv(finals))
    results.update({"curves": curves, "final": finals, "wall_s": time.perf_counter() - t0,
                    "load_average": os.getloadavg()})
    write_json_atomic(out / "results.json", results)
    png = plot_curves(curves, out / "curves.png") if curves else None  # --eval-every 0: no curve points
    print_final(finals)
    print(f"\nwall time {results['wall_s']:.0f} s, load average {results['load_average']}; wrote {out}/curves.csv, "
          f"final.csv, results.json{', ' + png.name if png else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
