"""What every DVC stage script shares: validated params, timing, clean failure, no debris.

A stage script is ``python -m stages.<name> [variant]``. It calls :func:`run`,
which

- validates the whole ``params.yaml`` first (:func:`drivesfm.params.validate_params`),
  so a bad value fails before any work, naming its key;
- turns SIGTERM (``kill``, an OOM killer's warning, a cluster pre-emption) into an
  exception like Ctrl-C, so that temporary outputs (:func:`drivesfm.io.atomic_path`)
  are removed on the way out;
- times the stage into ``timings/<stage>.json`` (:mod:`drivesfm.timing`);
- reports bad input or config as a one-line ``error:`` message and exit status 2
  instead of a traceback.
"""
from __future__ import annotations

import importlib.abc
import importlib.util
import logging
import os
import signal
import sys
import time
from typing import Callable

from omegaconf import DictConfig

from . import timing
from .artifacts import ARTIFACT_ROOTS
from .config import ConfigError
from .io import InputError, remove_debris
from .params import load_params, validate_params

log = logging.getLogger("drivesfm")

#: Errors that are the user's input or configuration, reported without a traceback.
USER_ERRORS = (InputError, ConfigError, FileNotFoundError)


class Terminated(SystemExit):
    """Raised in the main thread when the process receives SIGTERM."""


#: The signal number once SIGTERM arrived: an exception raised from the handler inside a
#: pybind11 call (pycolmap's) can reach us as another type (a TypeError of the binding).
_received: list[int] = []


def _terminate(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    _received.append(signum)
    raise Terminated(128 + signum)


class _KeepSigtermHandler(importlib.abc.MetaPathFinder):
    """Re-installs the SIGTERM handler right after ``pycolmap`` is imported.

    pycolmap's import installs glog's failure-signal handler in C, which replaces ours: a
    SIGTERM during mapping then printed a C++ stack trace and killed the process before
    the temporary outputs could be removed. Stages import pycolmap lazily (0.5 s), so the
    handler is put back at that moment instead of importing it in every stage.
    """

    def find_spec(self, name, path, target=None):
        if name != "pycolmap":
            return None
        sys.meta_path.remove(self)
        try:
            spec = importlib.util.find_spec(name)
        finally:
            sys.meta_path.insert(0, self)
        if spec is None or spec.loader is None:
            return spec
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_and_reinstall(module):
            exec_module(module)
            if signal.getsignal(signal.SIGTERM) is _terminate:
                signal.signal(signal.SIGTERM, _terminate)
            sys.meta_path[:] = [f for f in sys.meta_path if f is not self]

        loader.exec_module = exec_and_reinstall
        return spec


def run(main: Callable[[DictConfig, list[str]], dict | None], stage: str,
        argv: list[str] | None = None) -> None:
    """Run ``main(params, args)`` as the stage ``stage``; exit 2 with a clear message on user errors.

    ``main`` may return step times (``{"dense_time_s": ...}``) for the timing file. A
    stage with a variant argument is timed as ``<stage>@<variant>``.
    """
    logging.basicConfig(level=os.environ.get("DRIVESFM_LOG", "INFO"),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    args = list(sys.argv[1:] if argv is None else argv)
    name = f"{stage}@{args[0]}" if args else stage
    previous = signal.signal(signal.SIGTERM, _terminate)
    if "pycolmap" not in sys.modules:
        sys.meta_path.insert(0, _KeepSigtermHandler())
    try:
        params = validate_params(load_params())
        for debris in remove_debris(ARTIFACT_ROOTS):
            log.info("removed %s, left by a stage that was killed", debris)
        start, cpu = time.perf_counter(), timing.cpu_time_s()
        steps = main(params, args)
        timing.write(name, time.perf_counter() - start, steps, cpu_time_s=timing.cpu_time_s() - cpu)
    except BaseException as err:
        if isinstance(err, Terminated) or _received:
            print(f"error: {name}: terminated by SIGTERM; its temporary outputs were removed",
                  file=sys.stderr)
            # an object the signal interrupted half-built (a progress bar) fails in its __del__
            # at exit: after the one line above that is noise, not a second error
            sys.unraisablehook = lambda unraisable: None
            raise Terminated(128 + (_received or [signal.SIGTERM])[0]) from None
        if isinstance(err, USER_ERRORS):
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


def variant_arg(params: DictConfig, args: list[str]) -> tuple[str, DictConfig]:
    """The variant named on the command line and its config from ``params.variants``."""
    if len(args) != 1:
        raise ConfigError("expected exactly one argument: the variant name")
    name = args[0]
    if name not in params.variants:
        raise ConfigError(f"unknown variant {name!r}; params.yaml defines {list(params.variants)}")
    return name, params.variants[name]
