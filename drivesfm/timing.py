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

import os
import resource
from pathlib import Path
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


def _proc_stats() -> dict[int, tuple[int, float]]:
    """pid -> (parent pid, utime + stime + cutime + cstime in seconds) of every process (Linux)."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            text = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = text[text.rfind(")") + 2:].split()
        # after the name: state ppid ... utime(14) stime(15) cutime(16) cstime(17) in stat(5)'s numbering
        out[int(entry)] = (int(fields[1]), sum(int(v) for v in fields[11:15]) / tick)
    return out


def cpu_time_s() -> float:
    """CPU seconds used so far by this process (all its threads), its reaped children and every
    live descendant with what it reaped. The executor's pool workers are children of a
    forkserver that outlives them, so they count through the forkserver, not through us."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    total = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
    if not os.path.isdir("/proc"):
        return total
    stats = _proc_stats()
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    todo = list(children.get(os.getpid(), []))
    while todo:
        pid = todo.pop()
        total += stats[pid][1]
        todo.extend(children.get(pid, []))
    return total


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
