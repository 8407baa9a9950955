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
(``progress.csv``) always; training shows a tqdm bar. Training envs drop ``rgb`` (the extractor
reads depth) and leave the SceneGraph out of ``info`` (cheap to ship between processes); reward
shaping is on by default for training (see ``tasks.object_search``).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from tqdm.auto import tqdm

from agents.extractors import SceneGraphExtractor
from dsg_env.envs.wrappers import DropKeys

__all__ = ["PPOAgent", "TqdmCallback", "evaluate_model", "load_policy", "make_env_fn", "make_ppo", "make_vec_env",
           "save_model", "train"]


def make_env_fn(task: str, seed: int = 0, drop_rgb: bool = True, **env_kwargs):
    """A picklable thunk building one monitored env (for DummyVecEnv / SubprocVecEnv)."""

    def _thunk():
        import tasks  # noqa: F401  (registers the ids in a fresh worker process)

        env = gym.make(task, **env_kwargs)
        if drop_rgb:
            env = DropKeys(env, ("rgb",))
        env = Monitor(env)
        env.reset(seed=seed)
        return env

    return _thunk


def make_vec_env(task: str, n_envs: int = 1, seed: int = 0, vec: str = "dummy", **env_kwargs):
    """``n_envs`` copies (seeds ``seed + i``) in a ``DummyVecEnv`` or ``SubprocVecEnv`` (``vec="subproc"``)."""
    if vec not in ("dummy", "subproc"):
        raise ValueError(f"vec must be 'dummy' or 'subproc', got {vec!r}")
    env_kwargs.setdefault("info_graph", False)
    fns = [make_env_fn(task, seed + i, **env_kwargs) for i in range(int(n_envs))]
    return SubprocVecEnv(fns, start_method="spawn") if vec == "subproc" else DummyVecEnv(fns)


def make_ppo(env, seed: int = 0, features_dim: int = 256, log_dir: str | None = None, torch_threads: int | None = 1,
             **ppo_kwargs) -> PPO:
    """PPO(MultiInputPolicy) with the scene-graph extractor; logger to ``log_dir`` (TensorBoard if
    installed, CSV).

    ``torch_threads`` (default 1): the networks are small and batches short, so intra-op threads
    only contend with the renderer and other processes (on a loaded 2-core machine, 2 threads made
    a forward pass 100x slower); None leaves torch's setting.
    """
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    policy_kwargs = {"features_extractor_class": SceneGraphExtractor,
                     "features_extractor_kwargs": {"features_dim": int(features_dim)},
                     **ppo_kwargs.pop("policy_kwargs", {})}
    defaults = {"n_steps": 256, "batch_size": 64, "n_epochs": 4, "learning_rate": 3e-4, "gamma": 0.99,
                "ent_coef": 0.01}
    model = PPO("MultiInputPolicy", env, seed=seed, policy_kwargs=policy_kwargs, verbose=0,
                device="cpu", **{**defaults, **ppo_kwargs})
    if log_dir is not None:
        formats = ["csv"] + (["tensorboard"] if importlib.util.find_spec("tensorboard") else [])
        model.set_logger(configure(str(log_dir), formats))
    return model


class TqdmCallback(BaseCallback):
    """A tqdm bar over the training timesteps."""

    def __init__(self, total: int):
        super().__init__()
        self.total = int(total)
        self.bar = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total, desc="ppo", unit="step", disable=None)  # none in a log file

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def train(task: str, total_timesteps: int, graph_source: str = "oracle", n_envs: int = 1, seed: int = 0,
          log_dir: str | None = None, vec: str = "dummy", progress: bool = True, ppo_kwargs: dict | None = None,
          **env_kwargs) -> PPO:
    """Train PPO on ``task``; saves ``model.zip`` into ``log_dir`` when given."""
    if "ObjectSearch" in task:
        env_kwargs.setdefault("reward_shaping", True)
    venv = make_vec_env(task, n_envs, seed, vec, graph_source=graph_source, **env_kwargs)
    model = make_ppo(venv, seed=seed, log_dir=log_dir, **(ppo_kwargs or {}))
    model.learn(total_timesteps=int(total_timesteps), callback=TqdmCallback(total_timesteps) if progress else None)
    if log_dir is not None:
        save_model(model, Path(log_dir) / "model.zip")
    venv.close()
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


def evaluate_model(model: PPO, task: str, episodes: int = 10, seed: int = 10_000, **env_kwargs) -> dict:
    """Mean success, SPL and episode length of ``model`` over seeds ``seed .. seed + episodes - 1``."""
    env = gym.make(task, **env_kwargs)
    agent = PPOAgent(model)
    succ, spls, lens = [], [], []
    for ep in range(int(episodes)):
        obs, info = env.reset(seed=seed + ep)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(agent.act(obs, info))
            done = term or trunc
        succ.append(float(info.get("success", False)))
        spls.append(float(info.get("spl", 0.0)))
        lens.append(int(info["step"]))
    env.close()
    return {"episodes": int(episodes), "success": float(np.mean(succ)), "spl": float(np.mean(spls)),
            "episode_length": float(np.mean(lens))}
