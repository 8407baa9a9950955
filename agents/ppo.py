"""SB3 PPO on the DSG tasks with :class:`agents.extractors.SceneGraphExtractor`.

::

    model = train("DSG/ObjectSearch-Kitchen-v0", total_timesteps=100_000, graph_source="oracle",
                  log_dir="runs/ppo")
    model.save("runs/ppo/model.zip")
    stats = evaluate_model(PPO.load("runs/ppo/model.zip"), "DSG/ObjectSearch-Kitchen-v0", episodes=20)

Logs go to ``log_dir`` as TensorBoard event files when ``tensorboard`` is installed, and as CSV
(``progress.csv``) always; training shows a tqdm bar. Training envs drop ``rgb`` (the extractor
reads depth) and leave the SceneGraph out of ``info`` (cheap to ship between processes); reward
shaping is on by default for training (see ``tasks.object_search``).
"""

from __future__ import annotations

import importlib.util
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

__all__ = ["PPOAgent", "TqdmCallback", "evaluate_model", "make_env_fn", "make_ppo", "make_vec_env", "train"]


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
        model.save(str(Path(log_dir) / "model.zip"))
    venv.close()
    return model


class PPOAgent:
    """A trained model behind the agents' ``reset`` / ``act`` interface (drops ``rgb`` itself)."""

    def __init__(self, model: PPO, deterministic: bool = True, torch_threads: int | None = 1):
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
