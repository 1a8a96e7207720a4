"""What every DVC stage script shares: reading params.yaml, timing, and clean failure.

A stage script is ``python -m stages.<name> [variant]``. It calls :func:`run`,
which loads ``params.yaml``, times the work, and turns bad input or bad config
into a one-line ``error:`` message and exit status 2 instead of a traceback.
"""
from __future__ import annotations

import logging
import os
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

from omegaconf import DictConfig

from .config import ConfigError, load_params
from .io import InputError

log = logging.getLogger("drivesfm")

#: Errors that are the user's input or configuration, reported without a traceback.
USER_ERRORS = (InputError, ConfigError, FileNotFoundError)


def run(main: Callable[[DictConfig, list[str]], None], argv: list[str] | None = None) -> None:
    """Run ``main(params, args)`` as a stage; exit 2 with a clear message on user errors."""
    logging.basicConfig(level=os.environ.get("DRIVESFM_LOG", "INFO"),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        main(load_params(os.environ.get("DRIVESFM_PARAMS", "params.yaml")), args)
    except USER_ERRORS as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def variant_arg(params: DictConfig, args: list[str]) -> tuple[str, DictConfig]:
    """The variant named on the command line and its config from ``params.variants``."""
    if len(args) != 1:
        raise ConfigError("expected exactly one argument: the variant name")
    name = args[0]
    if name not in params.variants:
        raise ConfigError(f"unknown variant {name!r}; params.yaml defines {list(params.variants)}")
    return name, params.variants[name]


@contextmanager
def timed() -> Iterator[dict]:
    """Measure wall time of a block into ``result['wall_time_s']``."""
    result: dict = {}
    start = time.perf_counter()
    try:
        yield result
    finally:
        result["wall_time_s"] = time.perf_counter() - start


def progress(iterable, **kwargs):
    """tqdm progress bar on stderr, quiet when DRIVESFM_PROGRESS=0 (tests, CI logs)."""
    from tqdm import tqdm

    disable = os.environ.get("DRIVESFM_PROGRESS", "1") == "0"
    return tqdm(iterable, disable=disable, dynamic_ncols=True, **kwargs)


def stage_times(*upstream: dict, **this: float) -> dict[str, float]:
    """Wall times of every method stage an artifact depends on (upstream summaries + this one).

    Each stage's ``summary.json`` carries the ``stage_times`` of its inputs plus its
    own, so a variant's total time counts every stage it needs, shared ones included.
    """
    times: dict[str, float] = {}
    for summary in upstream:
        times.update(summary.get("stage_times", {}))
    times.update(this)
    return times
