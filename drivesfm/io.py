"""File I/O shared by all stages: atomic outputs, JSON, images, SHA-256.

Every artifact is written to a temporary sibling path (``.<name>.<random>.tmp``)
and renamed into place only when complete, so a failing stage never leaves a
half-written output that DVC (or a user) could mistake for a result. A run killed
before it could clean up (SIGKILL, power loss) leaves that sibling behind; the next
write of the same output removes it.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import shutil
import secrets
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np


class InputError(RuntimeError):
    """Bad or missing input data; the message names the file and the problem."""


@contextlib.contextmanager
def atomic_path(path: str | Path, is_dir: bool = False) -> Iterator[Path]:
    """Yield a temporary path that replaces ``path`` only if the block succeeds.

    For directories the temporary directory is created empty; on success any old
    ``path`` is removed and the new one renamed into place.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    # the temporary's name is known before it exists, so an exception at any point after its
    # creation (SIGTERM's handler runs between any two bytecodes: seen under load right after
    # mkdir, inside tempfile) finds it to remove; holding the signals back is not enough, as a
    # process signal can reach one of the stage's other threads
    tmp = None
    try:
        while True:
            tmp = path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp{'' if is_dir else path.suffix}"
            try:
                if is_dir:
                    os.mkdir(tmp, 0o700)
                else:
                    os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
                break
            except FileExistsError:
                continue
        yield tmp
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
        os.replace(tmp, path)
    except BaseException:  # an error, Ctrl-C or SIGTERM (drivesfm.stage): no debris
        if tmp is not None:
            _remove(tmp)
        raise


def _remove(path: Path, attempts: int = 5) -> None:
    """Remove a temporary output; a folder that a dying worker still wrote into is tried again."""
    for attempt in range(attempts):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        elif path.exists() or path.is_symlink():
            path.unlink(missing_ok=True)
        if not (path.exists() or path.is_symlink()) or attempt == attempts - 1:
            return
        time.sleep(0.1)


def remove_stale_temporaries(path: str | Path) -> list[Path]:
    """Remove the temporary siblings (``.<name>.*.tmp*``) that killed writes of ``path`` left."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[A-Za-z0-9_]+\.tmp({re.escape(path.suffix)})?")
    stale = [p for p in path.parent.iterdir() if pattern.fullmatch(p.name)]
    for p in stale:
        _remove(p)
    return stale


_TEMPORARY = re.compile(r"\.[^/]+\.[A-Za-z0-9_]+\.tmp(\.[A-Za-z0-9]+)?")


def remove_debris(roots, max_depth: int = 4) -> list[Path]:
    """Remove every temporary output (``.<name>.<random>.tmp*``) below ``roots``: what a killed stage left.

    A stage's own writes remove their stale siblings (:func:`atomic_path`), but a stage that is
    restored from DVC's run cache runs no code, so each stage sweeps the artifact folders first
    (DVC runs one stage at a time in a workspace).
    """
    found = []
    for root in map(Path, roots):
        if not root.is_dir():
            continue
        stack = [(root, 0)]
        while stack:
            folder, depth = stack.pop()
            for entry in folder.iterdir():
                if _TEMPORARY.fullmatch(entry.name):
                    found.append(entry)
                elif entry.is_dir() and not entry.is_symlink() and depth < max_depth:
                    stack.append((entry, depth + 1))
    for path in found:
        _remove(path)
    return found


def remove_output(path: str | Path) -> None:
    """Delete a stale output so that a failed stage leaves nothing behind."""
    _remove(Path(path))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return _finite_or_none(float(obj))
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _sanitize(obj: Any) -> Any:
    """Replace NaN/inf by None: strict JSON has no NaN and DVC metrics must parse."""
    if isinstance(obj, float):
        return _finite_or_none(obj)
    if isinstance(obj, dict):
        return {k: _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_sanitize(v) for v in obj]
    return obj


def write_json(path: str | Path, data: Any) -> None:
    """Write JSON atomically (NaN becomes null)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_sanitize(data), indent=2, default=_json_default,
                                  allow_nan=False) + "\n")


def read_json(path: str | Path) -> Any:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not valid JSON ({err})") from None


@dataclass(frozen=True)
class ImageFile:
    """An image file's bytes and the path they were read from (for messages).

    What the executor's workers get instead of a path (:mod:`drivesfm.executor`): a worker
    decodes it, so it needs no access to the stage's files.
    """

    path: str
    data: bytes

    @classmethod
    def read(cls, path: str | Path, what: str = "image") -> "ImageFile":
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: {what} file not found")
        return cls(str(path), path.read_bytes())

    def decode(self, grayscale: bool = True) -> np.ndarray:
        """An 8-bit image (grayscale, or RGB order); InputError names the file on failure."""
        flag = cv2.IMREAD_GRAYSCALE if grayscale else cv2.IMREAD_COLOR
        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), flag) if self.data else None
        if img is None:
            raise InputError(f"{self.path}: cannot decode image (corrupt or unsupported format)")
        if not grayscale:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return img

    def decode_labels(self) -> np.ndarray:
        """A single-channel 8-bit label PNG, unchanged."""
        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_UNCHANGED) if self.data else None
        if img is None:
            raise InputError(f"{self.path}: cannot decode label image")
        if img.ndim != 2:
            raise InputError(f"{self.path}: label image must have one channel, found shape {img.shape}")
        return img


def read_image(path: str | Path, grayscale: bool = True) -> np.ndarray:
    """Read an 8-bit image (grayscale, or RGB order); InputError names the file on failure."""
    return ImageFile.read(path).decode(grayscale)


def read_label_image(path: str | Path) -> np.ndarray:
    """Read a single-channel 8-bit label PNG unchanged."""
    return ImageFile.read(path, "label").decode_labels()


def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes of an image (RGB arrays are given in RGB order), as :func:`write_png` writes them."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"could not encode a {img.dtype} {img.shape} image as PNG")
    return buf.tobytes()


def write_png(path: str | Path, img: np.ndarray) -> None:
    """Write a PNG (RGB arrays are given in RGB order). Not atomic: use inside an atomic dir."""
    Path(path).write_bytes(encode_png(img))


def sha256_of(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def png_header(data: bytes, where: str | Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) of PNG bytes (or their first 33 bytes)."""
    if len(data) < 33 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise InputError(f"{where}: not a PNG file")
    width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
    return width, height, depth, colour


def check_png_complete(data: bytes, where: str | Path) -> None:
    if not data.endswith(_PNG_IEND):
        raise InputError(f"{where}: PNG file is truncated (no IEND chunk at the end)")


def png_size(path: str | Path, where: str | Path | None = None) -> tuple[int, int]:
    """(width, height) of a PNG file from its header, without decoding it."""
    with open(path, "rb") as f:
        return png_header(f.read(33), where or path)[:2]
