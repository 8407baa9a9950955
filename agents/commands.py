"""``dsg agents ...``: evaluate and train agents (loaded by ``dsg_env.cli`` through the
``dsg_env.commands`` entry-point group, so ``dsg_env`` never imports ``agents``).

::

    dsg agents eval --task DSG/MovedObjectSearch-v0 --graph-sources oracle,dsg,dynamicgsg,stale,none \\
        --episodes 30 [--agent planner|random|ppo --model runs/ppo/model.zip] [--workers 2] [--out results/agents]
    dsg agents eval --task DSG/MovedObjectSearch-Kitchen-v0 --graph-sources oracle,dsg,stale \
        --noise bench_out/results.json --noise-sweep 0,0.5,1,2 --episodes 10
    dsg agents train --task DSG/ObjectSearch-Kitchen-v0 --graph-source oracle --steps 100000 --log-dir runs/ppo
"""

from __future__ import annotations

import argparse
import json

from dsg_env.cli.args import (
    input_file,
    key_values,
    non_negative_float,
    non_negative_int,
    output_dir,
    positive_float,
    positive_int,
)

__all__ = ["add_parser"]

_DEFAULT_SCALES = (0, 0.25, 0.5, 1, 1.5, 2)  # agents.evaluate.DEFAULT_SCALES (not imported: `dsg --help` stays fast)


def _task_id(value: str) -> str:
    """``type=`` of ``--task``: a registered ``DSG/...-v0`` id."""
    from tasks import ENV_IDS

    if value not in ENV_IDS:
        raise argparse.ArgumentTypeError(f"unknown task {value!r}; choose from {', '.join(ENV_IDS)}")
    return value


def _graph_source(value: str) -> str:
    from dsg_env.envs.graph_sources import GRAPH_SOURCES

    if value not in GRAPH_SOURCES:
        raise argparse.ArgumentTypeError(f"unknown graph source {value!r}; choose from {list(GRAPH_SOURCES)}")
    return value


def _env_options(task: str, items) -> dict:
    """``--env KEY=VALUE`` items as keyword arguments of ``task``'s env, unknown keys refused up front."""
    import inspect
    from dataclasses import fields

    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    from dsg_env.envs import EnvConfig

    kw = key_values(items)
    creator = load_env_creator(gym.spec(task).entry_point)
    named = {n for n, p in inspect.signature(creator.__init__).parameters.items()
             if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)} - {"self", "config", "render_mode"}
    known = named | {f.name for f in fields(EnvConfig)}
    bad = sorted(set(kw) - known)
    if bad:
        raise SystemExit(f"--env: unknown option(s) {bad} of {task}; known: {', '.join(sorted(known))}")
    return kw


def _noise(value, method: str = "dsg"):
    """The noisy-oracle's NoiseModel from ``--noise`` (a ``dsg bench`` results.json path or a JSON object)
    or ``--env graph_noise=...``; errors are one line."""
    from dsg_env.envs.noisy_graph import NoiseModel

    if isinstance(value, str) and value.strip().startswith("{"):
        try:
            value = json.loads(value)
        except json.JSONDecodeError as e:
            raise SystemExit(f"--noise: not a JSON object: {e}") from None
    try:
        if isinstance(value, str):
            return NoiseModel.load(value, method=method)
        return NoiseModel.coerce(value)
    except (ValueError, OSError) as e:
        raise SystemExit(f"--noise: {e}") from None


def _scales(value: str) -> list[float]:
    """``type=`` of ``--noise-sweep``: comma-separated scales >= 0."""
    try:
        out = [float(x) for x in value.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {value!r}") from None
    if not out or any(not (x >= 0 and x < float("inf")) for x in out):
        raise argparse.ArgumentTypeError(f"expected comma-separated finite scales >= 0, got {value!r}")
    return out


def _eval(args) -> int:
    from agents.evaluate import (
        evaluate_sources,
        format_sweep,
        format_table,
        noise_sweep,
        write_report,
        write_sweep,
    )
    from dsg_env.envs.graph_sources import GRAPH_SOURCES

    sources = [s.strip() for s in args.graph_sources.split(",") if s.strip()]
    bad = [s for s in sources if s not in GRAPH_SOURCES]
    if bad:
        raise SystemExit(f"--graph-sources: unknown graph source(s) {bad}; choose from {list(GRAPH_SOURCES)}")
    if not sources and args.noise_sweep is None:
        raise SystemExit("--graph-sources is empty and there is no --noise-sweep: nothing to evaluate")
    if args.agent == "ppo" and args.model is None:
        raise SystemExit("--agent ppo needs --model (a model.zip saved by `dsg agents train`)")
    env_kwargs = _env_options(args.task, args.env)
    if args.graph_every is not None:
        env_kwargs["graph_every"] = args.graph_every
    if args.noise is not None:
        env_kwargs["graph_noise"] = _noise(args.noise, args.noise_method).to_dict()
    elif "noisy-oracle" in sources or args.noise_sweep is not None:
        env_kwargs["graph_noise"] = _noise(env_kwargs.get("graph_noise"), args.noise_method).to_dict()
    rep = None
    if sources:
        rep = evaluate_sources(args.task, sources, args.episodes, agent=args.agent, seed=args.seed,
                               workers=args.workers, model_path=args.model, env_kwargs=env_kwargs)
        print(format_table(rep))
        js, png = write_report(rep, args.out)
        print(f"wrote {js} and {png}")
    if args.noise_sweep is not None:
        sw = noise_sweep(args.task, args.episodes, args.noise_sweep, agent=args.agent, seed=args.seed,
                         workers=args.workers, model_path=args.model, env_kwargs=env_kwargs,
                         noise=env_kwargs["graph_noise"])
        print(format_sweep(sw))
        print("wrote " + ", ".join(str(p) for p in write_sweep(sw, args.out, rep)))
    return 0


def _train(args) -> int:
    import time

    from agents.ppo import evaluate_model, train

    env_kwargs = _env_options(args.task, args.env)
    ppo = {"learning_rate": args.lr, "n_steps": args.n_steps, "batch_size": args.batch_size,
           "n_epochs": args.n_epochs, "gamma": args.gamma, "ent_coef": args.ent_coef}
    t0 = time.perf_counter()
    model = train(args.task, args.steps, graph_source=args.graph_source, n_envs=args.n_envs, seed=args.seed,
                  log_dir=args.log_dir, vec=args.vec, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                  checkpoint_every=args.checkpoint_every, device=args.device, torch_threads=args.torch_threads,
                  progress=not args.no_progress, ppo_kwargs={k: v for k, v in ppo.items() if v is not None},
                  **env_kwargs)
    dt = time.perf_counter() - t0
    print(f"saved {args.log_dir}/model.zip ({model.num_timesteps} env steps in {dt:.0f} s, "
          f"{model.num_timesteps / dt:.1f} steps/s)")
    if args.eval_episodes > 0:
        print(json.dumps(evaluate_model(model, args.task, args.eval_episodes, graph_source=args.graph_source,
                                        **env_kwargs), indent=2))
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("agents", help="evaluate / train agents on the DSG tasks")
    sub = p.add_subparsers(dest="agents_command", metavar="SUBCOMMAND")
    e = sub.add_parser("eval", help="success / SPL per graph source beside graph accuracy (JSON + PNG)")
    e.add_argument("--task", default="DSG/MovedObjectSearch-v0", type=_task_id)
    e.add_argument("--graph-sources", default="oracle,stale,none")
    e.add_argument("--episodes", type=positive_int, default=10)
    e.add_argument("--agent", default="planner", choices=["planner", "random", "ppo"])
    e.add_argument("--model", default=None, type=input_file,
                   help="model.zip for --agent ppo; its weights-only model.policy.pt is used when present, "
                        "otherwise the zip is loaded with PPO.load, which runs pickled code: load only files "
                        "you trust")
    e.add_argument("--workers", type=positive_int, default=1)
    e.add_argument("--seed", type=non_negative_int, default=0)
    e.add_argument("--graph-every", type=positive_int, default=None)
    e.add_argument("--env", nargs="*", default=[], metavar="KEY=VALUE", help="extra env options (JSON values)")
    e.add_argument("--noise", default=None, metavar="RESULTS_JSON|JSON",
                   help="the noisy-oracle's noise model: a `dsg bench dynthor` results.json (calibrated from "
                        "--noise-method's records), a saved NoiseModel JSON file, or a JSON object of NoiseModel "
                        "fields; default: NoiseModel()")
    e.add_argument("--noise-method", default="dsg", help="the bench method --noise is calibrated from")
    e.add_argument("--noise-sweep", nargs="?", type=_scales, default=None, const=",".join(map(str, _DEFAULT_SCALES)),
                   metavar="SCALES",
                   help="also run the agent on noisy-oracle at these multiples of the noise model (default "
                        f"{','.join(map(str, _DEFAULT_SCALES))}): agents_sweep.json/.csv/.png, success vs node F1")
    e.add_argument("--out", default="results/agents", type=output_dir)
    e.set_defaults(func=_eval)
    t = sub.add_parser("train", help="train SB3 PPO with the scene-graph extractor")
    t.add_argument("--task", default="DSG/ObjectSearch-Kitchen-v0", type=_task_id)
    t.add_argument("--graph-source", default="oracle", type=_graph_source)
    t.add_argument("--steps", type=positive_int, default=100_000)
    t.add_argument("--n-envs", type=positive_int, default=2, help="parallel envs (default 2, one per core)")
    t.add_argument("--vec", default="subproc", choices=["dummy", "subproc"],
                   help="SubprocVecEnv (default: envs in worker processes) or DummyVecEnv (in this process)")
    t.add_argument("--seed", type=non_negative_int, default=0)
    t.add_argument("--log-dir", default="runs/ppo", type=output_dir)
    t.add_argument("--eval-every", type=non_negative_int, default=25_000,
                   help="env steps between evaluations on held-out episodes (0: none); best model to LOG_DIR/best")
    t.add_argument("--eval-episodes", type=non_negative_int, default=5,
                   help="episodes of each periodic evaluation and of the final one (0: none)")
    t.add_argument("--checkpoint-every", type=non_negative_int, default=25_000,
                   help="env steps between checkpoints in LOG_DIR/checkpoints (0: none)")
    t.add_argument("--device", default="cpu", help="torch device of the policy (cpu, cuda, auto)")
    t.add_argument("--torch-threads", type=positive_int, default=1,
                   help="torch intra-op threads (1: more only contend with the envs on few cores)")
    t.add_argument("--lr", type=positive_float, default=None, help="learning rate (default 3e-4)")
    t.add_argument("--n-steps", type=positive_int, default=None, help="rollout steps per env (default 128)")
    t.add_argument("--batch-size", type=positive_int, default=None, help="minibatch size (default 64)")
    t.add_argument("--n-epochs", type=positive_int, default=None, help="epochs per rollout (default 10)")
    t.add_argument("--gamma", type=positive_float, default=None, help="discount (default 0.95)")
    t.add_argument("--ent-coef", type=non_negative_float, default=None, help="entropy bonus (default 0.0)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--env", nargs="*", default=[], metavar="KEY=VALUE")
    t.set_defaults(func=_train)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])
