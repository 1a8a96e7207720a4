"""Strict configuration merging, in the style of pixsfm's ``default_conf``.

Every component keeps its defaults in code (a ``default_conf`` dict). User
configuration (from ``params.yaml``) is merged on top with OmegaConf in struct
mode, so a misspelt or unknown key is an error that names the key instead of
being silently ignored.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, ValidationError


class ConfigError(ValueError):
    """A configuration value or key is invalid."""


def merge(default_conf: Mapping[str, Any], conf: Mapping[str, Any] | None = None,
          where: str = "config") -> DictConfig:
    """Return ``default_conf`` updated with ``conf``; unknown keys raise ConfigError.

    Keys whose default is ``None`` or an empty dict accept any value (free-form
    sub-configs such as a model description).
    """
    base = OmegaConf.create(dict(default_conf))
    OmegaConf.set_struct(base, True)
    if conf is None:
        return base
    if isinstance(conf, DictConfig):
        conf = OmegaConf.to_container(conf, resolve=True)
    try:
        return OmegaConf.merge(base, OmegaConf.create(dict(conf)))
    except (ConfigKeyError, ValidationError) as err:
        allowed = ", ".join(sorted(str(k) for k in default_conf))
        raise ConfigError(f"{where}: {err.msg.splitlines()[0]} (allowed keys: {allowed})") from None


def to_dict(conf: DictConfig | Mapping[str, Any]) -> dict:
    """Plain, resolved Python containers (for JSON artifacts and logging)."""
    if isinstance(conf, DictConfig):
        return OmegaConf.to_container(conf, resolve=True)
    return dict(conf)


def load_params(path: str | Path = "params.yaml") -> DictConfig:
    """Read the DVC parameters file that the stages are driven by."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: parameters file not found (run from the repository root)")
    return OmegaConf.load(path)


def compose_yaml(overrides: list[str] | None = None, config_dir: str | Path = "conf",
                 config_name: str = "config") -> str:
    """The params.yaml text that ``dvc exp run`` writes from ``conf/`` (same compose, resolve, dump)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    config_dir = Path(config_dir).resolve()
    with initialize_config_dir(config_dir=str(config_dir), version_base=None):
        cfg = hydra_compose(config_name=config_name, overrides=list(overrides or []))
    OmegaConf.resolve(cfg)
    return OmegaConf.to_yaml(cfg)


def main() -> None:
    """``python -m drivesfm.config [overrides...]``: write params.yaml from conf/ (as dvc exp run)."""
    import sys

    Path("params.yaml").write_text(compose_yaml(sys.argv[1:]))
    print("params.yaml written from conf/" + (f" with {sys.argv[1:]}" if sys.argv[1:] else ""))


if __name__ == "__main__":
    main()
