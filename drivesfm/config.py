"""Strict configuration merging with per-key rules, in the style of pixsfm's ``default_conf``.

Every component keeps its defaults in code (a ``default_conf`` dict) and, beside
it, a ``rules`` dict with what a value must be beyond the type of its default
(ranges, choices): one line per key. User configuration (from ``params.yaml``) is
merged on top by :func:`merge`:

- a key the defaults do not have is an error naming the section and its keys;
- every value is checked: by its rule if it has one, else by the type of its
  default (an ``int`` default takes integers only, a ``float`` default any number,
  a ``bool`` default ``true``/``false``, a ``str`` default a string, a list default
  a list of the type of its first element). A ``None`` default without a rule, or an
  empty dict, is free-form (any value);
- an error names the full key and the value: ``temporal.k: expected an integer >= 1,
  got 2.7 (float)``.

Adding a key is a line in ``default_conf`` (and, where its type is not enough, a line
in ``rules``). :mod:`drivesfm.params` runs every group's merge on the whole
``params.yaml`` before a stage does any work. This module imports nothing of the
package (every group's owner imports it), so nothing here can import back in a circle.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Callable, Mapping

from omegaconf import DictConfig, ListConfig, OmegaConf


class ConfigError(ValueError):
    """A configuration value or key is invalid."""


# --------------------------------------------------------------------------- rules

def _show(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


class Rule:
    """A check of one value: ``rule(value, key)`` returns the (normalised) value or raises."""

    def __init__(self, what: str, test: Callable[[Any], bool],
                 normalise: Callable[[Any], Any] | None = None):
        self.what, self._test, self._normalise = what, test, normalise

    def __call__(self, value: Any, key: str) -> Any:
        if self._normalise is not None:
            try:
                value = self._normalise(value)
            except (TypeError, ValueError):
                pass  # reported by the test below
        if not self._test(value):
            raise ConfigError(f"{key}: expected {self.what}, got {_show(value)}")
        return value


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def _bounds(lo, hi, above) -> tuple[str, Callable[[Any], bool]]:
    parts, tests = [], []
    if above is not None:
        parts.append(f"> {above}")
        tests.append(lambda v: v > above)
    if lo is not None:
        parts.append(f">= {lo}")
        tests.append(lambda v: v >= lo)
    if hi is not None:
        parts.append(f"<= {hi}")
        tests.append(lambda v: v <= hi)
    return (" " + " and ".join(parts) if parts else ""), (lambda v: all(t(v) for t in tests))


def integer(min: int | None = None, max: int | None = None) -> Rule:  # noqa: A002
    """An integer (not a bool, not 2.0) within the bounds."""
    text, ok = _bounds(min, max, None)
    return Rule(f"an integer{text}", lambda v: _is_int(v) and ok(v))


def number(min: float | None = None, max: float | None = None,  # noqa: A002
           above: float | None = None) -> Rule:
    """A finite int or float within the bounds (``above``: strictly greater)."""
    text, ok = _bounds(min, max, above)
    return Rule(f"a number{text}", lambda v: _is_number(v) and ok(v))


def boolean() -> Rule:
    return Rule("true or false", lambda v: isinstance(v, bool))


def string(pattern: str | None = None, what: str = "a string") -> Rule:
    """A string (non-empty), optionally matching a regular expression."""
    rx = re.compile(pattern) if pattern else None
    return Rule(what, lambda v: isinstance(v, str) and v != "" and (rx is None or bool(rx.fullmatch(v))))


def choice(*options: Any) -> Rule:
    """One of ``options`` (of the same type: ``True`` is not ``1``)."""
    return Rule("one of " + ", ".join(map(str, options)),
                lambda v: any(v == o and type(v) is type(o) for o in options))


def optional(rule: Rule) -> Rule:
    """``rule`` or null."""
    return Rule(f"{rule.what} or null", lambda v: v is None or _passes(rule, v))


def list_of(rule: Rule | None = None, min_len: int = 0) -> Rule:
    what = "a list" + (f" of {min_len}+" if min_len else "") + (f" ({rule.what} each)" if rule else "")
    return Rule(what, lambda v: isinstance(v, (list, tuple)) and len(v) >= min_len
                and (rule is None or all(_passes(rule, x) for x in v)))


def _passes(rule: Rule, value: Any) -> bool:
    try:
        rule(value, "")
        return True
    except ConfigError:
        return False


class Section:
    """A free-form (``None``-default) key that, when given, is a mapping with its own defaults."""

    def __init__(self, default_conf: Mapping[str, Any], rules: Mapping[str, Any] | None = None):
        self.default_conf, self.rules = default_conf, rules or {}

    def __call__(self, value: Any, key: str) -> Any:
        if value is None:
            return None
        return _merge(self.default_conf, value, self.rules, key, fill=False)


ANY = Rule("anything", lambda v: True)


def _inferred(default: Any) -> Rule:
    if isinstance(default, bool):
        return boolean()
    if _is_int(default):
        return integer()
    if isinstance(default, float):
        return number()
    if isinstance(default, str):
        return Rule("a string", lambda v: isinstance(v, str))
    if isinstance(default, (list, tuple)):
        return list_of(_inferred(default[0]) if len(default) else None)
    return ANY


# --------------------------------------------------------------------------- merging

def _plain(conf: Any) -> Any:
    if isinstance(conf, (DictConfig, ListConfig)):
        return OmegaConf.to_container(conf, resolve=True)
    return conf


def _merge(default_conf: Mapping[str, Any], conf: Any, rules: Mapping[str, Any], where: str,
           fill: bool = True) -> dict:
    """``default_conf`` updated with ``conf`` (plain containers), every value checked."""
    conf = _plain(conf)
    if conf is None:
        conf = {}
    if not isinstance(conf, Mapping):
        raise ConfigError(f"{where}: expected a mapping of keys to values, got {_show(conf)}")
    unknown = [str(k) for k in conf if k not in default_conf]
    if unknown:
        allowed = ", ".join(sorted(str(k) for k in default_conf))
        raise ConfigError(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} "
                          f"{', '.join(repr(k) for k in unknown)} (allowed keys: {allowed})")
    out = {}
    for key, default in default_conf.items():
        if key not in conf and not fill:
            continue
        full = f"{where}.{key}" if where else str(key)
        value = _plain(conf[key]) if key in conf else default
        rule = rules.get(key)
        if isinstance(default, Mapping) and default and (rule is None or isinstance(rule, Mapping)):
            out[key] = _merge(default, value, rule or {}, full)
        elif isinstance(rule, Mapping):
            raise TypeError(f"{full}: nested rules for a key whose default is not a mapping")
        elif rule is None and default is None:
            out[key] = value
        else:
            out[key] = (rule or _inferred(default))(value, full)
    return out


def merge(default_conf: Mapping[str, Any], conf: Mapping[str, Any] | None = None,
          where: str = "config", rules: Mapping[str, Any] | None = None) -> DictConfig:
    """Return ``default_conf`` updated with ``conf``, checked against ``rules`` (see the module doc).

    The result is an OmegaConf ``DictConfig`` in struct mode (attribute access; setting
    an unknown key is an error).
    """
    merged = OmegaConf.create(_merge(default_conf, conf, rules or {}, where))
    OmegaConf.set_struct(merged, True)
    return merged


def to_dict(conf: DictConfig | Mapping[str, Any]) -> dict:
    """Plain, resolved Python containers (for JSON artifacts and logging)."""
    if isinstance(conf, DictConfig):
        return OmegaConf.to_container(conf, resolve=True)
    return dict(conf)


def compose_yaml(overrides: list[str] | None = None, config_dir: str | Path = "conf",
                 config_name: str = "config") -> str:
    """The params.yaml text that ``dvc exp run`` writes from ``conf/`` (same compose, resolve, dump).

    A :class:`ConfigError` of the resolver that checks the composed config
    (:mod:`drivesfm.composition`) is raised as itself, not wrapped in OmegaConf's error.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from omegaconf.errors import InterpolationResolutionError

    config_dir = Path(config_dir).resolve()
    with initialize_config_dir(config_dir=str(config_dir), version_base=None):
        cfg = hydra_compose(config_name=config_name, overrides=list(overrides or []))
    try:
        OmegaConf.resolve(cfg)
    except InterpolationResolutionError as err:
        inner = err.__cause__ or err.__context__
        if isinstance(inner, ConfigError):
            raise inner from None
        raise
    return OmegaConf.to_yaml(cfg)


if __name__ == "__main__":
    raise SystemExit("error: params.yaml is written by `python -m drivesfm.params` (make params)")
