"""The benchmark runner (above the pipeline): Dyn-THOR tasks, caching, Tables I and III."""

from dsg_env.bench.report import build_report, write_report
from dsg_env.bench.runner import ALL_METHODS, BenchConfig, run_benchmark, run_task

__all__ = ["ALL_METHODS", "BenchConfig", "build_report", "run_benchmark", "run_task", "write_report"]
