"""SB3 PPO on the DSG tasks with :class:`agents.extractors.SceneGraphExtractor`.

::

    model = train("DSG/ObjectSearch-Kitchen-v0", total_timesteps=100_000, graph_source="oracle",
                  log_dir="runs/ppo")
    save_model(model, "runs/ppo/model.zip")     # model.zip + model.policy.pt (weights) + model.policy.json
    env = gym.make("DSG/ObjectSearch-Kitchen-v0")
    agent = PPOAgent(load_policy("runs/ppo/model.zip", env))  # torch.load(weights_only=True), no pickle

Loading a model: ``PPO.load`` of a ``.zip`` unpickles Python objects from it, i.e. runs code the
file's author chose; load only files you trust. :func:`save_model` also writes the policy's state
dict (``<name>.policy.pt``) and its JSON constructor settings (``<name>.policy.json``);
:func:`load_policy` prefers them (``torch.load(weights_only=True)``: tensors only) and falls back
to ``PPO.load`` only for a model without them.

Logs go to ``log_dir`` as TensorBoard event files when ``tensorboard`` is installed, and as CSV
(``progress.csv``) always; training shows SB3's progress bar (``progress_bar=True``). Vector envs
come from SB3's ``make_vec_env`` (``SubprocVecEnv`` with 2 spawned workers by default); periodic
evaluation on held-out episode seeds is :class:`TaskEvalCallback` (an ``EvalCallback``),
checkpoints SB3's ``CheckpointCallback``. Training envs drop the observation keys the policy does not read (``rgb``, and with :data:`POLICY_DEFAULTS` ``depth`` and the edge arrays: :func:`unused_keys`) and
leave the SceneGraph out of ``info`` (cheap to ship between processes). The reward is the task's
default (shaping with the heading term, success reward 2.5, failed-Stop penalty 1.0: the recipe, see
``tasks.object_search``); the built-in simulator of training envs on a source that reads no colours skips shading the agent's frames (``frame_rgb=False``: the same depth, episodes and updates); training envs alone set ``failed_stop_ends=False`` (a failed Stop costs
the penalty and the episode goes on: far fewer resets), a failed-Stop penalty of
:data:`TRAIN_FAILED_STOP_PENALTY` and a truncation at :data:`TRAIN_MAX_STEPS`; evaluation keeps the
task's rules. The extractor adds the goal summary and the task's ``goal_path`` cue (:data:`POLICY_DEFAULTS`).
"""

from __future__ import annotations

import functools
import importlib.util
import json
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common import env_util
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnvWrapper

import tasks
from agents.extractors import READABLE_KEYS, SceneGraphExtractor
from dsg_env.envs.graph_sources import DSG_SOURCES
from dsg_env.envs.wrappers import DropKeys

gym.register_envs(tasks)  # the parent process makes ids too (evaluation), not only the workers

__all__ = ["PPO_DEFAULTS", "PPOAgent", "TaskEvalCallback", "evaluate_model", "load_policy", "make_ppo",
           "make_vec_env", "save_model", "train", "training_env_kwargs",
           "unused_keys"]

#: PPO hyperparameters of the training recipe (``dsg agents train`` flags override them).
#: ``n_steps`` is per env (2 envs: 256 steps a rollout, 4 minibatches of 64, 10 epochs). Measured
#: reasons (ObjectSearch-Kitchen, oracle, the POLICY_DEFAULTS network, 2 envs, nice 5 on 2 shared
#: cores; README "Train an agent"): the old 256 steps x 4 epochs (40 updates in 20k steps) left a
#: policy that turned in place; 128 steps x 10 epochs (more gradient steps per sample, cheap with
#: the small network) took the stochastic policy's training-episode success (failed Stops go on)
#: from 0.14 to 0.72 in 12k steps. gamma 0.99 -> 0.95: with 0.99 a Stop at a success position was
#: worth ~0.035 more than turning and stopping a step later; with 0.95 (a ~20-step horizon, the
#: longest shortest paths) training success reached 0.86 at 8k steps (0.60 with 0.99). ent_coef
#: 0.01 -> 0.0 (SB3's default): training return per 150-step episode at 22k steps +0.34 vs +0.26
#: (one run each, noisy). Not yet enough: the deterministic policy's held-out success is 0.20 at 30k steps.
PPO_DEFAULTS: dict = {"n_steps": 128, "batch_size": 64, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.95,
                      "gae_lambda": 0.95, "ent_coef": 0.0, "clip_range": 0.2}

#: SceneGraphExtractor settings of the recipe (``make_ppo`` passes them; ``policy_kwargs`` overrides).
#: Measured reasons (1 torch thread, batch 64 forward + backward, load ~9): the full extractor 650 ms,
#: without depth 447 ms, without message passing 139 ms, the goal summary + goal + pose alone 5 ms;
#: PPO with the full extractor trained at 12.8 env steps/s (load 8.6) and had not learnt by 2k steps,
#: the summary network at 26-50 steps/s learnt (see PPO_DEFAULTS). The graph reaches the policy
#: through the goal summary (the nearest goal-flagged node's egocentric distance, bearing, height)
#: and the object-search tasks' ``goal_path`` cue (``use_path``: the path on the static grid to the
#: graph's goal nodes; with the summary alone PPO stayed a biased random walk, 0.20 held-out success
#: at 30k and 50k steps, and a scripted policy on the summary pushed into furniture in 5 of its 6
#: failures out of 12; on the cue 11 of 12 succeeded: ``tasks.object_search.ObjectSearchEnv``);
#: ``use_graph=True`` / ``use_depth=True`` give the message passing and the depth CNN back.
POLICY_DEFAULTS: dict = {"goal_summary": True, "use_graph": False, "use_depth": False, "use_path": True}

#: truncation of training episodes (evaluation keeps the task's 500). Measured reason: shortest paths
#: in the kitchens are 0-4 m (<= 20 steps); a 500-step episode of a policy that has not learnt to
#: stop yields one start per 500 steps, 150 steps give 3x the starts in the same budget.
TRAIN_MAX_STEPS = 150

#: failed-Stop penalty of the training envs (the task's 1.0 stays for evaluation; the episode goes on
#: after a failed Stop in training). Measured reason: with 1.0 and the goal summary, the 10k-step
#: checkpoint had P(Stop) 0.0007 at a success position and elsewhere alike (4 episodes): Stop died
#: out before it succeeded often enough to be learnt; 0.1 keeps trying it cheap.
TRAIN_FAILED_STOP_PENALTY = 0.1

#: evaluation episodes use seeds from here on, training envs ``seed + rank`` (a different stream).
EVAL_SEED = 10_000


def _make_task_env(task: str, **env_kwargs) -> gym.Env:
    """One env of ``task`` (top level, so that a ``SubprocVecEnv`` worker can unpickle it; importing
    this module registers the ids in that worker)."""
    return gym.make(task, **env_kwargs)


def _drop_keys(env: gym.Env, keys: tuple[str, ...] = ("rgb",)) -> gym.Env:
    """:class:`DropKeys` of those of ``keys`` the env's observation has (top level: picklable)."""
    present = tuple(k for k in keys if k in env.observation_space.spaces)
    return DropKeys(env, present) if present else env


def unused_keys(features_extractor_kwargs: dict | None = None) -> tuple[str, ...]:
    """``rgb`` and the observation keys :class:`SceneGraphExtractor` with :data:`POLICY_DEFAULTS`
    updated by ``features_extractor_kwargs`` does not read (:meth:`SceneGraphExtractor.keys_read`)."""
    read = SceneGraphExtractor.keys_read(**{**POLICY_DEFAULTS, **(features_extractor_kwargs or {})})
    return ("rgb", *(k for k in READABLE_KEYS if k not in read))


def make_vec_env(task: str, n_envs: int = 1, seed: int = 0, vec: str = "dummy", drop_keys: tuple[str, ...] = ("rgb",),
                 **env_kwargs):
    """SB3's ``make_vec_env``: ``n_envs`` monitored copies of ``task`` (seeds ``seed + i``) in a
    ``DummyVecEnv`` or a ``SubprocVecEnv`` (``vec="subproc"``, spawned workers); the observation
    keys ``drop_keys`` dropped (default ``rgb``: the extractor never reads it; :func:`train` drops
    every key the policy does not read, :func:`unused_keys`) and the SceneGraph left out of
    ``info`` (cheap to ship)."""
    if vec not in ("dummy", "subproc"):
        raise ValueError(f"vec must be 'dummy' or 'subproc', got {vec!r}")
    env_kwargs.setdefault("info_graph", False)
    cls, cls_kw = (SubprocVecEnv, {"start_method": "spawn"}) if vec == "subproc" else (DummyVecEnv, None)
    keys = tuple(drop_keys or ())
    return env_util.make_vec_env(functools.partial(_make_task_env, task), n_envs=int(n_envs), seed=int(seed),
                                 env_kwargs=env_kwargs, vec_env_cls=cls, vec_env_kwargs=cls_kw,
                                 wrapper_class=_drop_keys if keys else None,
                                 wrapper_kwargs={"keys": keys} if keys else None)


def make_ppo(env, seed: int = 0, features_dim: int = 256, log_dir: str | None = None, torch_threads: int | None = 1,
             device: str = "cpu", **ppo_kwargs) -> PPO:
    """PPO(MultiInputPolicy) with the scene-graph extractor and :data:`PPO_DEFAULTS`; logger to
    ``log_dir`` (TensorBoard if installed, CSV).

    ``torch_threads`` (default 1): the networks are small and batches short, so intra-op threads
    only contend with the renderer and other processes (on a loaded 2-core machine, 2 threads made
    a forward pass 100x slower); None leaves torch's setting.
    """
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    extra = dict(ppo_kwargs.pop("policy_kwargs", {}))
    fx = {"features_dim": int(features_dim), **POLICY_DEFAULTS, **extra.pop("features_extractor_kwargs", {})}
    if fx.get("goal_summary") and "feature_names" not in fx:
        fx["feature_names"] = list(env.get_attr("node_feature_names", [0])[0])
    policy_kwargs = {"features_extractor_class": SceneGraphExtractor, "features_extractor_kwargs": fx, **extra}
    model = PPO("MultiInputPolicy", env, seed=seed, policy_kwargs=policy_kwargs, verbose=0,
                device=device, **{**PPO_DEFAULTS, **ppo_kwargs})
    if log_dir is not None:
        formats = ["csv"] + (["tensorboard"] if importlib.util.find_spec("tensorboard") else [])
        model.set_logger(configure(str(log_dir), formats))
    return model


class TaskEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` on the same held-out episodes every time (the eval env is re-seeded
    with ``eval_seed`` before each evaluation), logging the task's ``info["success"]`` as
    ``eval/success_rate`` and its SPL as ``eval/spl``; ``history`` keeps
    ``(timesteps, success, spl, mean reward, mean length)`` per evaluation."""

    def __init__(self, eval_env, eval_seed: int = EVAL_SEED, **kwargs):
        super().__init__(eval_env, **kwargs)
        self.eval_seed = int(eval_seed)
        self._spl: list[float] = []
        self._len: list[int] = []
        self.history: list[dict] = []

    def _init_callback(self) -> None:
        # SB3 warns when the two VecEnv classes differ, to catch a VecNormalize / VecFrameStack on one
        # side only. Evaluating in a DummyVecEnv in this process while training runs in SubprocVecEnv
        # workers is deliberate (no idle worker); with no VecEnvWrapper on either side there is nothing
        # to catch, so only then is the warning left out.
        with warnings.catch_warnings():
            if not isinstance(self.training_env, VecEnvWrapper) and not isinstance(self.eval_env, VecEnvWrapper):
                warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
            super()._init_callback()

    def _on_step(self) -> bool:
        due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if due:
            self.eval_env.seed(self.eval_seed)
            self._spl, self._len = [], []
        ok = super()._on_step()
        if due:
            self.history.append({"timesteps": int(self.num_timesteps),
                                 "success": float(np.mean(self._is_success_buffer)) if self._is_success_buffer
                                 else 0.0, "spl": float(np.mean(self._spl)) if self._spl else 0.0,
                                 "reward": float(self.last_mean_reward),
                                 "length": float(np.mean(self._len)) if self._len else 0.0})
        return ok

    def _log_success_callback(self, locals_: dict, globals_: dict) -> None:
        if locals_["done"]:
            info = locals_["info"]
            self._is_success_buffer.append(bool(info.get("success", False)))
            self._spl.append(float(info.get("spl", 0.0)))
            self._len.append(int(info.get("step", 0)))
            self.logger.record("eval/spl", float(np.mean(self._spl)))


def training_env_kwargs(task: str, graph_source: str = "oracle", train_max_steps: int | None = TRAIN_MAX_STEPS,
                        features_extractor_kwargs: dict | None = None, **env_kwargs) -> tuple[dict, tuple[str, ...]]:
    """``(env kwargs, dropped keys)`` of :func:`train`'s training envs: object-search envs get
    ``failed_stop_ends=False`` and :data:`TRAIN_FAILED_STOP_PENALTY` unless ``env_kwargs`` says
    otherwise, ``train_max_steps`` truncates (unless ``env_kwargs`` sets ``max_steps``), the keys
    the policy does not read are dropped (:func:`unused_keys`), and when nothing reads the agent's
    colours (``rgb`` dropped, a source other than the DSG family, the built-in simulator) its frames
    are not shaded (``frame_rgb=False``: the same depth, episodes and updates)."""
    kw = dict(env_kwargs)
    if "ObjectSearch" in task:  # a failed Stop goes on in training only (see ObjectSearchEnv.failed_stop_ends)
        kw.setdefault("failed_stop_ends", False)
        kw.setdefault("failed_stop_penalty", TRAIN_FAILED_STOP_PENALTY)
    if train_max_steps is not None and "max_steps" not in env_kwargs:
        kw.update(max_steps=int(train_max_steps), max_episode_steps=int(train_max_steps))
    # keys the policy never reads stay in the workers (not shipped, stored or converted: the same updates)
    drop = unused_keys(features_extractor_kwargs)
    if "rgb" in drop and graph_source not in DSG_SOURCES and env_kwargs.get("simulator", "builtin") == "builtin":
        kw["simulator_settings"] = {"frame_rgb": False, **dict(env_kwargs.get("simulator_settings") or {})}
    return kw, drop


def train(task: str, total_timesteps: int, graph_source: str = "oracle", n_envs: int = 2, seed: int = 0,
          log_dir: str | None = None, vec: str = "subproc", progress: bool = True, ppo_kwargs: dict | None = None,
          eval_every: int = 0, eval_episodes: int = 10, checkpoint_every: int = 0, device: str = "cpu",
          torch_threads: int | None = 1, callbacks=(), train_max_steps: int | None = TRAIN_MAX_STEPS,
          **env_kwargs) -> PPO:
    """Train PPO on ``task`` with the env's default reward (the recipe, see ``tasks.object_search``);
    object-search training envs get ``failed_stop_ends=False`` unless ``env_kwargs`` says otherwise,
    the evaluation env keeps the task's rule.

    Args:
        eval_every: env steps between evaluations (:class:`TaskEvalCallback`, ``eval_episodes``
            held-out episodes from seed :data:`EVAL_SEED`, best model to ``log_dir/best``); 0: none.
        checkpoint_every: env steps between ``CheckpointCallback`` saves to ``log_dir/checkpoints``; 0: none.
        callbacks: further SB3 callbacks.
        train_max_steps: truncation of the training envs (evaluation keeps the task's); None: the
            task's; ignored when ``env_kwargs`` sets ``max_steps``.

    Saves ``model.zip`` (and the weights-only copy, :func:`save_model`) into ``log_dir`` when given.
    """
    train_kwargs, drop = training_env_kwargs(task, graph_source, train_max_steps, (ppo_kwargs or {}).get(
        "policy_kwargs", {}).get("features_extractor_kwargs"), **env_kwargs)
    venv = make_vec_env(task, n_envs, seed, vec, drop, graph_source=graph_source, **train_kwargs)
    model = make_ppo(venv, seed=seed, log_dir=log_dir, device=device, torch_threads=torch_threads,
                     **(ppo_kwargs or {}))
    cbs = list(callbacks)
    per_call = max(int(n_envs), 1)  # callbacks count vec-env steps (n_envs env steps each)
    if eval_every > 0:
        eval_env = make_vec_env(task, 1, EVAL_SEED, "dummy", drop, graph_source=graph_source, **env_kwargs)
        cbs.append(TaskEvalCallback(eval_env, n_eval_episodes=int(eval_episodes),
                                    eval_freq=max(int(eval_every) // per_call, 1),
                                    best_model_save_path=None if log_dir is None else str(Path(log_dir) / "best"),
                                    log_path=None if log_dir is None else str(log_dir), deterministic=True))
    if checkpoint_every > 0 and log_dir is not None:
        cbs.append(CheckpointCallback(max(int(checkpoint_every) // per_call, 1), str(Path(log_dir) / "checkpoints"),
                                      name_prefix="ppo"))
    try:
        model.learn(total_timesteps=int(total_timesteps), callback=CallbackList(cbs) if cbs else None,
                    progress_bar=bool(progress))
    finally:
        venv.close()
    if log_dir is not None:
        save_model(model, Path(log_dir) / "model.zip")
    return model


#: JSON-able constructor settings of the policy that :func:`save_model` records.
_POLICY_SETTINGS = ("net_arch", "ortho_init", "use_sde", "log_std_init", "full_std", "use_expln", "squash_output",
                    "share_features_extractor", "normalize_images", "features_extractor_kwargs")


def _policy_files(path: str | Path) -> tuple[Path, Path, Path]:
    """``(model.zip, model.policy.pt, model.policy.json)`` for a path naming any of the three."""
    p = Path(path)
    name = p.name
    for suffix in (".policy.pt", ".policy.json", ".zip"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    return p.with_name(name + ".zip"), p.with_name(name + ".policy.pt"), p.with_name(name + ".policy.json")


def save_model(model: PPO, path: str | Path) -> Path:
    """``model.save(path)`` plus the policy's weights (``<name>.policy.pt``, a state dict of tensors)
    and its settings (``<name>.policy.json``), so that :func:`load_policy` needs no unpickling.

    The weights are skipped when the policy's settings are not plain JSON (a custom activation or
    extractor): such a model loads through ``PPO.load`` only.
    """
    zip_path, pt, js = _policy_files(path)
    zip_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(zip_path))
    params = model.policy._get_constructor_parameters()
    act = params.get("activation_fn")
    meta = {"format": 1, "obs_keys": list(model.observation_space.spaces),
            "n_actions": int(model.action_space.n), "activation_fn": getattr(act, "__name__", None),
            **{k: params.get(k) for k in _POLICY_SETTINGS}}
    ok = (params.get("features_extractor_class") is SceneGraphExtractor
          and getattr(torch.nn, str(meta["activation_fn"]), None) is act)
    try:
        text = json.dumps(meta, indent=2)
    except TypeError:
        ok = False
    if ok:
        torch.save(model.policy.state_dict(), pt)
        js.write_text(text)
    else:
        for f in (pt, js):
            f.unlink(missing_ok=True)
    return zip_path


def load_policy(path: str | Path, env):
    """The trained policy for ``env`` (it has ``predict`` and ``observation_space``, like a PPO model).

    Prefers the weights :func:`save_model` wrote beside ``path`` (``torch.load(weights_only=True)``:
    no code runs); without them falls back to ``PPO.load(path)``, which unpickles the file: load only
    models you trust.
    """
    from stable_baselines3.common.policies import MultiInputActorCriticPolicy

    zip_path, pt, js = _policy_files(path)
    if not (pt.exists() and js.exists()):
        if not zip_path.exists():
            raise FileNotFoundError(f"no model at {zip_path} (nor {pt.name})")
        return PPO.load(str(zip_path), device="cpu").policy
    meta = json.loads(js.read_text())
    keys = list(meta["obs_keys"])
    missing = [k for k in keys if k not in env.observation_space.spaces]
    if missing or env.action_space.n != meta["n_actions"]:
        raise ValueError(f"{pt} was trained on observation keys {keys} and {meta['n_actions']} actions; this env "
                         f"has {list(env.observation_space.spaces)} and {env.action_space.n}")
    policy = MultiInputActorCriticPolicy(
        gym.spaces.Dict({k: env.observation_space[k] for k in keys}), env.action_space, lambda _: 0.0,
        activation_fn=getattr(torch.nn, meta["activation_fn"]), features_extractor_class=SceneGraphExtractor,
        **{k: meta[k] for k in _POLICY_SETTINGS})
    policy.load_state_dict(torch.load(pt, map_location="cpu", weights_only=True))
    policy.set_training_mode(False)
    return policy


class PPOAgent:
    """A trained model (a PPO model or its policy, :func:`load_policy`) behind the agents' ``reset`` /
    ``act`` interface (keeps only the observation keys the model was trained on)."""

    def __init__(self, model, deterministic: bool = True, torch_threads: int | None = 1):
        if torch_threads is not None:
            torch.set_num_threads(int(torch_threads))
        self.model = model
        self.deterministic = deterministic
        self.keys = tuple(model.observation_space.spaces)

    def reset(self, obs=None, info=None) -> None:
        pass

    def act(self, obs, info=None) -> int:
        a, _ = self.model.predict({k: obs[k] for k in self.keys}, deterministic=self.deterministic)
        return int(a)


def evaluate_model(model: PPO, task: str, episodes: int = 10, seed: int = EVAL_SEED, **env_kwargs) -> dict:
    """Mean success, SPL and episode length of ``model`` over seeds ``seed .. seed + episodes - 1``
    (:func:`agents.evaluate.play_episodes`)."""
    from agents.evaluate import play_episodes

    env = gym.make(task, **env_kwargs)
    try:
        recs = play_episodes(env, PPOAgent(model), range(int(seed), int(seed) + int(episodes)), accuracy=False)
    finally:
        env.close()
    return {"episodes": int(episodes), "success": float(np.mean([r["success"] for r in recs])),
            "spl": float(np.mean([r["spl"] for r in recs])),
            "episode_length": float(np.mean([r["length"] for r in recs]))}
