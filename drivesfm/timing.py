"""Wall times: run facts, kept out of the cached outputs.

A stage's cached outputs depend only on its inputs, so two runs of the same
inputs give byte-identical outputs and DVC stops re-running downstream stages
where the data did not change. What does change from run to run, the wall
times, goes to ``timings/<stage>.json`` (one per stage, e.g.
``timings/match@temporal.json``), which ``dvc.yaml`` declares as an uncached
metric of that stage and which no stage declares as a dependency.

The one reader is ``evaluate``: it adds the times of the stages a variant needs
(:func:`drivesfm.variants.method_stages`) into the variant's metrics, for the
report's Time column. That read is deliberately undeclared (timings are run
facts, not data): re-running a stage by hand updates its timing file but leaves
everything downstream up to date, and the times shown are those recorded when
``evaluate`` last ran.
"""
from __future__ import annotations

import resource
from typing import Any

from .artifacts import timing_path
from .io import read_json, write_json


def is_time(key: str) -> bool:
    """Statistics keys that hold wall times (``time_s``, ``dense_time_s``, ...)."""
    return key == "time_s" or key.endswith("_time_s")


def split(stats: dict) -> tuple[dict, dict]:
    """(``stats`` without its wall times, the wall times), nested dicts included."""
    kept, times = {}, {}
    for key, value in stats.items():
        if is_time(key):
            times[key] = value
        elif isinstance(value, dict):
            kept[key], sub = split(value)
            times.update({f"{key}.{k}": v for k, v in sub.items()})
        else:
            kept[key] = value
    return kept, times


def cpu_time_s() -> float:
    """CPU seconds of this process (all its threads) and of its children reaped so far: a
    stage's executor pool is joined before the stage returns, so its workers count."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def write(stage: str, wall_time_s: float, steps: dict[str, Any] | None = None,
          cpu_time_s: float | None = None) -> None:
    """``timings/<stage>.json``: the stage's wall time, its CPU time (for the core utilisation
    CPU / (cores x wall) that ``benchmarks/repro_speed.py`` prints) and the library's step times."""
    cpu = {} if cpu_time_s is None else {"cpu_time_s": cpu_time_s}
    write_json(timing_path(stage), {"stage": stage, "wall_time_s": wall_time_s, **cpu, **(steps or {})})


def stage_times(stages: list[str]) -> dict[str, float | None]:
    """Wall time of each stage from its timing file (None when the file is missing)."""
    out: dict[str, float | None] = {}
    for stage in stages:
        path = timing_path(stage)
        out[stage] = read_json(path).get("wall_time_s") if path.is_file() else None
    return out
