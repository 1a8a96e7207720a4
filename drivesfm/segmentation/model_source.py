"""Where a segmentation network's ONNX file comes from: a local path, or its publisher's URL.

``segment.onnx.path`` names a local file and wins when set. Otherwise
``segment.onnx.source`` (``url``, ``sha256``, ``format``) says where the publisher
keeps it; :func:`resolve` then

1. downloads it once into the user cache (:func:`cache_dir`) with the project's
   resumable, verified download code (:func:`drivesfm.datasets.download.fetch`: an
   interrupted transfer resumes, a file that does not match ``sha256`` is deleted);
2. checks that it is an ONNX model, and for ``format: qonnx`` converts it to standard
   operators with dynamic H and W (:mod:`.qonnx`);
3. records the converted file's sha256 beside it (``<name>.json``) and from then on
   uses the cache without any network access, verifying the file against that record.

The cache holds only files that verified; the download's ``.part`` file (what an
interrupted transfer resumes from) is the one exception and is never used as a model.
Without network, the error is one line with the URL, the expected sha256 and where to
put the file by hand.
"""
from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import ConfigError, choice, merge, string, to_dict
from ..io import InputError, atomic_path, sha256_of

log = logging.getLogger("drivesfm.segmentation")

#: ``segment.onnx.source``: the publisher's file.
default_conf: dict[str, Any] = {
    "url": None,        # http(s) URL of the file, pinned to a commit or release
    "sha256": None,     # SHA-256 of the file as published (checked after download)
    "format": "onnx",   # onnx (standard operators) | qonnx (Quant nodes: converted here)
}
rules = {
    "url": string(r"(https?|file)://\S+", "an http(s) URL"),
    "sha256": string(r"[0-9a-fA-F]{64}", "64 hexadecimal digits"),
    "format": choice("onnx", "qonnx"),
}
#: What the ``segment_model`` stage writes and ``segment`` depends on (the model to load).
RECORD = Path("data/segment_model.json")
#: Environment variable that overrides the cache folder.
CACHE_ENV = "DRIVESFM_MODEL_CACHE"
#: Bumped when the conversion changes its output: a cached conversion of another version is redone.
CONVERTER_VERSION = 1


def cache_dir() -> Path:
    """``$DRIVESFM_MODEL_CACHE``, else ``$XDG_CACHE_HOME/drivesfm/models`` (``~/.cache`` by default)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "drivesfm" / "models"


@dataclass(frozen=True)
class Resolved:
    """The model file to load, its sha256, and where it came from (for the stage's record)."""

    path: Path
    sha256: str
    origin: dict


def local_input(segment_conf: Any, variants: Any) -> dict[str, str]:
    """``{"segment_model": path}`` when the masks are needed from a local ONNX file, else ``{}``
    (a tracked input of the run: :mod:`drivesfm.inputs`)."""
    from . import load_conf, network_needed

    seg = load_conf(segment_conf)
    needed, _ = network_needed(seg, variants)
    if needed and seg.backend == "onnx" and seg.onnx.get("path"):
        return {"segment_model": str(seg.onnx.path)}
    return {}


def load_source(conf: Any) -> Any:
    """``segment.onnx.source`` checked: url and sha256 are required."""
    c = merge(default_conf, conf, where="segment.onnx.source", rules=rules)
    for key in ("url", "sha256"):
        if c[key] is None:
            raise ConfigError(f"segment.onnx.source.{key}: required (or set segment.onnx.path)")
    return c


def files(source: Any) -> tuple[Path, Path, Path]:
    """(downloaded file, converted file, its record) of a source in the cache."""
    from ..datasets.download import url_filename

    name = url_filename(source.url)
    folder = cache_dir() / source.sha256.lower()
    stem = name[:-5] if name.endswith(".onnx") else name
    return folder / name, folder / f"{stem}.plain.onnx", folder / f"{stem}.plain.json"


def resolve(onnx_conf: Any, offline: bool = False, progress: bool = True,
            retries: int = 3, retry_wait: float = 2.0) -> Resolved:
    """The ONNX file ``segment.onnx`` names: its ``path``, else its ``source`` (see module doc).

    ``offline``: never download (the cache or the path must have it).
    """
    conf = to_dict(onnx_conf) if onnx_conf is not None else {}
    if conf.get("path"):
        path = Path(str(conf["path"]))
        if not path.is_file():
            raise InputError(f"{path}: ONNX model file not found (segment.onnx.path, relative to {Path.cwd()})")
        actual = sha256_of(path)
        expected = conf.get("sha256")
        if expected and actual != str(expected).strip().lower():
            raise InputError(f"{path}: SHA-256 mismatch (expected {expected}, actual {actual}): "
                             "wrong or corrupt model file")
        return Resolved(path, actual, {"path": str(path)})
    if not conf.get("source"):
        raise ConfigError("segment.onnx: no model: set segment.onnx.path (a local file) or "
                          "segment.onnx.source (url, sha256, format)")
    source = load_source(conf["source"])
    origin = {"url": source.url, "sha256": source.sha256.lower(), "format": source.format}
    download, converted, record = files(source)
    names = {"input_name": conf.get("input_name") or "image", "output_name": conf.get("output_name") or "logits"}
    want = {"source_sha256": source.sha256.lower(), "format": source.format,
            "converter_version": CONVERTER_VERSION, **names}

    if source.format == "qonnx":
        cached = _cached(converted, record, want)
        if cached is not None:
            return Resolved(converted, cached, origin)
    elif download.is_file() and sha256_of(download) == origin["sha256"]:
        return Resolved(download, origin["sha256"], origin)

    _fetch(source, download, offline, progress, retries, retry_wait)
    model = _load_onnx(download, source)
    if source.format == "onnx":
        return Resolved(download, origin["sha256"], origin)

    from . import qonnx

    try:
        plain = qonnx.convert(model, **names)
    except qonnx.ConversionError as err:
        raise InputError(f"{source.url}: cannot convert the QONNX model ({err})") from None
    with atomic_path(converted) as tmp:
        tmp.write_bytes(plain.SerializeToString())
        digest = sha256_of(tmp)
    with atomic_path(record) as tmp:
        tmp.write_text(json.dumps({**want, "url": source.url, "sha256": digest}, indent=2) + "\n")
    log.info("%s: converted from %s (sha256 %s)", converted, source.format, digest)
    return Resolved(converted, digest, origin)


def _cached(converted: Path, record: Path, want: dict) -> str | None:
    """The converted file's sha256 when the cache has it for ``want`` and it verifies, else None."""
    if not (converted.is_file() and record.is_file()):
        return None
    try:
        meta = json.loads(record.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if any(meta.get(k) != v for k, v in want.items()):
        return None
    if sha256_of(converted) != meta.get("sha256"):
        log.warning("%s: does not match its recorded sha256; converting again", converted)
        return None
    return meta["sha256"]


def _fetch(source, download: Path, offline: bool, progress: bool, retries: int, retry_wait: float) -> None:
    """The published file in the cache, verified (downloaded unless it is there already)."""
    from ..datasets.download import DownloadError, fetch, part_path

    by_hand = (f"put the file (sha256 {source.sha256.lower()}) at {download} by hand, "
               "or set segment.onnx.path to a local copy")
    if download.is_file() and sha256_of(download) == source.sha256.lower():
        return
    if offline:
        raise InputError(f"{source.url}: not in the model cache and downloads are off; {by_hand}")
    try:
        fetch(source.url, download, source.sha256, progress=progress, retries=retries,
              retry_wait=retry_wait)
    except DownloadError as err:
        kept = part_path(download)
        resume = f" ({kept.stat().st_size} bytes kept, the next run resumes)" if kept.is_file() else ""
        reason = str(err).removeprefix(f"{source.url}: ").split("; ")[0]
        raise InputError(f"{source.url}: cannot download the segmentation model ({reason}){resume}; "
                         f"{by_hand}") from None


def _load_onnx(path: Path, source) -> Any:
    """The ONNX model in ``path``; a file that is none is removed from the cache."""
    import onnx

    try:
        model = onnx.load(str(path))
        if not model.graph.node:
            raise ValueError("no nodes in the graph")
    except Exception as err:  # noqa: BLE001 - any parse failure means: not an ONNX file
        path.unlink(missing_ok=True)
        raise InputError(f"{source.url}: the downloaded file is not an ONNX model "
                         f"({type(err).__name__}: {err}); removed from the cache ({path})") from None
    from . import qonnx

    if source.format == "onnx" and qonnx.is_qonnx(model):
        raise InputError(f"{source.url}: the model has QONNX Quant nodes; set "
                         "segment.onnx.source.format: qonnx")
    return model
