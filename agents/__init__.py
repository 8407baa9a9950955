"""Agents for the DSG tasks: a random baseline, a graph-guided planner and SB3 PPO with a
scene-graph features extractor (``agents.extractors``, ``agents.ppo``; need stable-baselines3)."""

from agents.planner import GraphPlannerAgent
from agents.random_agent import RandomAgent

__all__ = ["GraphPlannerAgent", "RandomAgent"]
