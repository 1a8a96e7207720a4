"""Whether the report and the metrics are from the current ``params.yaml``.

A run that fails (a bad frame, a kill) leaves ``reports/report.md`` and ``metrics/`` of
the run before it in place, as DVC leaves every output of a stage that did not run.
So the report records what it was made from, in its first line (an HTML comment) and
in its Provenance section: the md5 of the params it prints (every key but
:data:`UNPRINTED_PARAMS`, the params its stage declares, so any change of them
re-runs it) and the md5 of each ``metrics/<variant>.json`` it read.
``python -m drivesfm.provenance`` compares that with the workspace: it exits 0 when
the report and every metrics file are from the current params.yaml, else 1 with one
line per stale file and the keys whose values differ (``dvc status`` says which
stages would run). ``dvc repro`` makes them current again. A metrics file is checked
against the report: one the report was not made from (a run that stopped between
``evaluate`` and ``report``) is named; the report's own params cover every metrics
file's, since every stage's params are among those it declares.
"""
from __future__ import annotations

import hashlib
import json
import re
import sys
from pathlib import Path

import yaml

from . import artifacts

#: Top-level params the report neither prints nor declares: where the work ran changes no result.
UNPRINTED_PARAMS = ("executor",)

STAMP = re.compile(r"<!-- drivesfm provenance: (\{.*\}) -->")


def printed_params(params: dict) -> dict:
    """The params the report prints (and declares in dvc.yaml): all but :data:`UNPRINTED_PARAMS`."""
    return {k: v for k, v in params.items() if k not in UNPRINTED_PARAMS}


def params_digest(params: dict) -> str:
    """md5 of the printed params, independent of key order and YAML formatting."""
    blob = json.dumps(printed_params(params), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.md5(blob.encode()).hexdigest()


def file_md5(path: Path) -> str | None:
    return hashlib.md5(path.read_bytes()).hexdigest() if path.is_file() else None


def stamp(params: dict, variants: list[str]) -> dict:
    """What a report made now is made from: the params digest and each variant's metrics file md5."""
    return {"params_md5": params_digest(params),
            "metrics_md5": {v: file_md5(artifacts.metrics_path(v)) for v in variants}}


def stamp_line(record: dict) -> str:
    return f"<!-- drivesfm provenance: {json.dumps(record, sort_keys=True)} -->"


def read_stamp(report: Path) -> tuple[dict | None, dict | None]:
    """(the stamp, the params printed in the report) of a report; None where it has none."""
    text = report.read_text()
    found = STAMP.search(text)
    block = re.search(r"```yaml\n(.*?)\n```", text, re.S)
    return (json.loads(found.group(1)) if found else None,
            yaml.safe_load(block.group(1)) if block else None)


def differing_keys(old, new, where: str = "") -> list[str]:
    """Dotted keys whose values differ between two params trees (added or removed ones too)."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [k for key in sorted(set(old) | set(new), key=str)
                for k in differing_keys(old.get(key), new.get(key), f"{where}.{key}" if where else str(key))]
    return [] if old == new else [where]


def stale_results(params: dict, report: Path = artifacts.REPORT) -> list[str]:
    """One line per result that is not from ``params`` (the current params.yaml); empty when all are."""
    variants = list(params.get("variants") or {})
    if not report.is_file():
        return [f"{report}: not made yet (dvc repro makes it)"]
    record, old = read_stamp(report)
    if record is None:
        return [f"{report}: records no provenance (made by an earlier version): dvc repro -f report"]
    problems = []
    current = params_digest(params)
    if record["params_md5"] != current:
        keys = differing_keys(printed_params(old or {}), printed_params(params)) if old is not None else []
        problems.append(f"{report} and the metrics it shows: made from other params (md5 {record['params_md5'][:8]}, params.yaml "
                        f"{current[:8]})" + (f"; differing keys: {', '.join(keys[:12])}"
                                             + (f" and {len(keys) - 12} more" if len(keys) > 12 else "")
                                             if keys else ""))
    for v in variants:
        made = record["metrics_md5"].get(v)
        now = file_md5(artifacts.metrics_path(v))
        if now is None:
            problems.append(f"{artifacts.metrics_path(v)}: missing")
        elif made != now:
            problems.append(f"{artifacts.metrics_path(v)}: not the one the report was made from "
                            "(a run stopped between evaluate and report)")
    for path in sorted(artifacts.METRICS.glob("*.json")):
        if path.stem not in variants:
            problems.append(f"{path}: no variant {path.stem!r} in params.yaml (left by an earlier run)")
    return problems


def main() -> None:
    """``python -m drivesfm.provenance``: exit 0 if the report and metrics are from the current
    params.yaml, else 1, one line per stale file."""
    from .params import params_path

    path = params_path()
    if not path.is_file():
        sys.exit(f"error: {path}: parameters file not found (run from the repository root)")
    problems = stale_results(yaml.safe_load(path.read_text()) or {})
    for line in problems:
        print(f"stale: {line}")
    if problems:
        print("dvc status says which stages would run; dvc repro makes the results current")
        sys.exit(1)
    print(f"{artifacts.REPORT} and {artifacts.METRICS}/ are from the current {path}")


if __name__ == "__main__":
    main()
