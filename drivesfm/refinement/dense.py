"""Dense features for featuremetric refinement, stored as sparse patches around keypoints.

Two backends behind one interface (:class:`DenseExtractor`):

- ``filters`` (default): a fixed filter bank, no learned weights, ~15 ms per KITTI
  frame on a CPU: at Gaussian scales ``sigmas`` the two scale-normalised first
  derivatives of the smoothed image, and the difference-of-Gaussians band between
  consecutive scales (8 channels for the default 1, 2, 4 px), L2-normalised per pixel.
- ``onnx``: learned dense descriptors from an ONNX model such as DISK
  (input ``image`` float32 (1,3,H,W) RGB in [0,1], H and W multiples of 16;
  output ``descriptors`` (1,C,H,W)). About 3 s per KITTI frame on 2 CPU threads.

Only ``patch_size`` x ``patch_size`` patches around the keypoints that are needed
are kept, in half precision, so memory grows with the number of keypoints and not
with the image area (:class:`FeaturePatches`). :meth:`FeaturePatches.interpolate`
evaluates features and their spatial derivatives at many sub-pixel positions at
once (bicubic Catmull-Rom, as Ceres' ``BiCubicInterpolator``, or bilinear).

Coordinates: every position passed in or out is in the COLMAP convention (the
top-left image corner is (0, 0), the centre of pixel (0, 0) is (0.5, 0.5)). The
one conversion to array indices happens inside this module.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import cv2
import numpy as np

from ..config import ConfigError, choice, integer, list_of, merge, number, optional, string, to_dict
from ..executor import Executor, Setup, in_process, lazy
from ..io import ImageFile, InputError, atomic_path

log = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "backend": "filters",        # filters | onnx
    "max_edge": 1600,            # images are downscaled so that max(H, W) <= max_edge
    "patch_size": 16,            # side of the stored patch around each keypoint (feature pixels)
    "dtype": "half",             # half | float: storage precision of the patches
    "l2_normalize": True,        # per-pixel L2 normalisation of the feature vector
    "interpolation": "bicubic",  # bicubic | bilinear
    "filters": {
        "sigmas": [1.0, 2.0, 4.0],  # Gaussian scales (pixels): 3n - 1 channels
    },
    "onnx": {
        "path": None,            # e.g. ../shared/models/disk_depth_dense_1248x384.onnx
        "input_name": "image",
        "output_name": "descriptors",
        "num_threads": 2,
    },
}

rules = {
    "backend": choice("filters", "onnx"),
    "max_edge": integer(min=16),
    "patch_size": integer(min=6),
    "dtype": choice("half", "float"),
    "interpolation": choice("bicubic", "bilinear"),
    "filters": {"sigmas": list_of(number(above=0), min_len=1)},
    "onnx": {"path": optional(string()), "input_name": string(), "output_name": string(),
             "num_threads": integer(min=1)},
}


def load_conf(conf: Mapping[str, Any] | None = None, where: str = "refine.dense_features") -> Any:
    """``default_conf`` merged with ``conf`` and checked (:func:`drivesfm.config.merge`)."""
    c = merge(default_conf, conf, where=where, rules=rules)
    if c.backend == "onnx" and not c.onnx.path:
        raise ConfigError(f"{where}.onnx.path: required for backend 'onnx'")
    return c


# --------------------------------------------------------------------------------------
# Dense feature maps
# --------------------------------------------------------------------------------------

def feature_channels(conf) -> int | None:
    """Channels of the feature map: known for the filter bank, None (the model's) for onnx."""
    return 3 * len(conf.filters.sigmas) - 1 if conf.backend == "filters" else None


class DenseExtractor:
    """Image (H, W) uint8 -> dense feature map (H', W', C) float32 and the scale (sx, sy).

    ``sx = W'/W`` and ``sy = H'/H`` map COLMAP image coordinates to COLMAP coordinates
    of the feature map.
    """

    def __init__(self, conf: Mapping[str, Any] | None = None):
        self.conf = load_conf(conf)
        self._session = None
        if self.conf.backend == "onnx":
            self._session = self._open_onnx()

    @property
    def channels(self) -> int | None:
        return feature_channels(self.conf)

    def _open_onnx(self):
        import onnxruntime as ort

        path = Path(self.conf.onnx.path)
        if not path.is_file():
            raise InputError(f"{path}: ONNX dense-feature model not found")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(self.conf.onnx.num_threads)
        opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(path), sess_options=opts,
                                    providers=["CPUExecutionProvider"])
        names_in = [i.name for i in sess.get_inputs()]
        names_out = [o.name for o in sess.get_outputs()]
        if self.conf.onnx.input_name not in names_in or self.conf.onnx.output_name not in names_out:
            raise ConfigError(f"refine.dense_features.onnx: model {path} has inputs {names_in} "
                              f"and outputs {names_out}")
        return sess

    def target_size(self, width: int, height: int) -> tuple[int, int]:
        """Feature-map size (W', H') for an image of the given size."""
        scale = min(1.0, float(self.conf.max_edge) / max(width, height))
        w, h = width * scale, height * scale
        if self.conf.backend == "onnx":  # the U-Net needs multiples of 16
            return max(16, int(round(w / 16)) * 16), max(16, int(round(h / 16)) * 16)
        return max(1, int(round(w))), max(1, int(round(h)))

    def planes(self, image: np.ndarray, work: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Feature map as (C, H', W') float32 planes, not normalised, and the scale (sx, sy).

        ``work``: a dict of scratch buffers reused between calls (the result then lives in
        it and is overwritten by the next call).
        """
        if image.ndim == 3:
            gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
            rgb = image
        else:
            gray, rgb = image, None
        h, w = gray.shape[:2]
        tw, th = self.target_size(w, h)
        scale = np.array([tw / w, th / h], np.float64)
        if self.conf.backend == "filters":
            img = gray if (tw, th) == (w, h) else cv2.resize(gray, (tw, th), interpolation=cv2.INTER_AREA)
            return filter_bank(img, self.conf.filters.sigmas, work), scale
        if rgb is None:
            rgb = np.repeat(gray[..., None], 3, axis=2)
        img = rgb if (tw, th) == (w, h) else cv2.resize(
            rgb, (tw, th), interpolation=cv2.INTER_AREA if tw < w else cv2.INTER_LINEAR)
        x = (img.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        out = self._session.run([self.conf.onnx.output_name], {self.conf.onnx.input_name: x})[0]
        return np.ascontiguousarray(out[0], dtype=np.float32), scale

    def __call__(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dense feature map (H', W', C) float32 (L2-normalised if configured) and scale."""
        planes, scale = self.planes(image)
        fmap = np.ascontiguousarray(planes.transpose(1, 2, 0))
        if self.conf.l2_normalize:
            fmap /= np.maximum(np.linalg.norm(fmap, axis=2, keepdims=True), 1e-12)
        return fmap, scale


def _buffer(work: dict | None, name: str, shape: tuple, dtype=np.float32) -> np.ndarray:
    """A scratch array from ``work`` (allocated once per shape), or a new one."""
    if work is None:
        return np.empty(shape, dtype)
    buf = work.get(name)
    if buf is None or buf.shape != shape or buf.dtype != dtype:
        buf = work[name] = np.empty(shape, dtype)
    return buf


def filter_bank(gray: np.ndarray, sigmas, work: dict | None = None) -> np.ndarray:
    """(3n - 1, H, W) float32 for n scales: Gaussian derivatives and DoG bands.

    With ``G_s`` the image smoothed at scale ``s`` (``sigmas`` in increasing order): per
    scale the scale-normalised derivatives ``s * dG_s/dx`` and ``s * dG_s/dy`` (central
    differences), and between consecutive scales the band-pass ``G_s - G_s'``.
    """
    sigmas = sorted(float(v) for v in sigmas)
    img = _buffer(work, "img", gray.shape)
    np.multiply(gray, np.float32(1.0 / 255.0), out=img, casting="unsafe")
    blurs = [cv2.GaussianBlur(img, (0, 0), v, dst=_buffer(work, f"blur{k}", img.shape),
                              borderType=cv2.BORDER_REFLECT) for k, v in enumerate(sigmas)]
    out = _buffer(work, "planes", (3 * len(sigmas) - 1,) + img.shape)
    ch = 0
    for k, v in enumerate(sigmas):
        g = blurs[k]
        cv2.Sobel(g, cv2.CV_32F, 1, 0, dst=out[ch], ksize=1, scale=0.5 * v,
                  borderType=cv2.BORDER_REFLECT)
        cv2.Sobel(g, cv2.CV_32F, 0, 1, dst=out[ch + 1], ksize=1, scale=0.5 * v,
                  borderType=cv2.BORDER_REFLECT)
        ch += 2
        if k + 1 < len(sigmas):
            np.subtract(g, blurs[k + 1], out=out[ch])
            ch += 1
    return out


# --------------------------------------------------------------------------------------
# Sparse patches
# --------------------------------------------------------------------------------------

@dataclass
class FeaturePatches:
    """Feature patches around keypoints of many images, in one array for vectorised lookups.

    ``patches[k]`` is a (P, P, C) patch whose pixel (0, 0) is feature-map pixel
    ``origins[k]`` (integer index, x then y) of an image whose feature map has
    ``scales[k]`` (sx, sy) feature pixels per image pixel. ``index[name][i]`` is the
    row of keypoint ``i`` of image ``name`` in ``patches``, or -1 if not stored.
    """

    patches: np.ndarray                 # (K, P, P, C) float16 or float32
    origins: np.ndarray                 # (K, 2) int32
    scales: np.ndarray                  # (K, 2) float32
    index: dict[str, np.ndarray]        # name -> (N,) int64
    interpolation: str = "bicubic"
    conf: dict = field(default_factory=dict)

    @property
    def patch_size(self) -> int:
        return int(self.patches.shape[1])

    @property
    def channels(self) -> int:
        return int(self.patches.shape[3])

    @property
    def nbytes(self) -> int:
        return int(self.patches.nbytes + self.origins.nbytes + self.scales.nbytes
                   + sum(v.nbytes for v in self.index.values()))

    def __len__(self) -> int:
        return int(self.patches.shape[0])

    def ids(self, name: str, kp_idx: np.ndarray | None = None) -> np.ndarray:
        """Patch rows of keypoints ``kp_idx`` of image ``name`` (-1 where none is stored)."""
        if name not in self.index:
            n = 0 if kp_idx is None else len(kp_idx)
            return np.full(n, -1, np.int64)
        idx = self.index[name]
        return idx if kp_idx is None else idx[np.asarray(kp_idx, np.int64)]

    def interpolate(self, ids: np.ndarray, xy: np.ndarray, grad: bool = True,
                    chunk: int | None = None, excess: bool = False):
        """Features at image positions ``xy`` (M, 2) (COLMAP coords) in patches ``ids`` (M,).

        Returns ``f`` (M, C) float32, ``df`` (M, C, 2) float32 (derivative with respect to
        the image x and y, or None when ``grad`` is False) and ``inside`` (M,) bool. A
        position outside the interpolable part of its patch is clamped to it (constant
        feature, zero derivative there) and has ``inside`` False. With ``excess``, also
        returns (M, 2) float64: how far (image pixels) each position lies beyond that part.
        """
        ids = np.asarray(ids, np.int64)
        xy = np.asarray(xy, np.float64)
        m, c = len(ids), self.channels
        if chunk is None:  # keep the gathered neighbourhoods to ~64 MB of float32
            chunk = max(1024, (16 << 20) // (16 * c))
        f = np.empty((m, c), np.float32)
        df = np.empty((m, c, 2), np.float32) if grad else None
        inside = np.empty(m, bool)
        out = np.empty((m, 2)) if excess else None
        for s in range(0, m, chunk):
            e = min(m, s + chunk)
            fi, dfi, ins, exc = _interp(self.patches, self.origins, self.scales, ids[s:e], xy[s:e],
                                        grad, self.interpolation)
            f[s:e] = fi
            if grad:
                df[s:e] = dfi
            inside[s:e] = ins
            if excess:
                out[s:e] = exc
        return (f, df, inside, out) if excess else (f, df, inside)

    def save(self, path: str | Path) -> None:
        """Write to HDF5 atomically (one dataset per array, one per image index)."""
        import h5py

        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as h5:
                h5.create_dataset("patches", data=self.patches)
                h5.create_dataset("origins", data=self.origins)
                h5.create_dataset("scales", data=self.scales)
                grp = h5.create_group("index")
                for name, v in self.index.items():
                    grp.create_dataset(name.replace("/", "\\"), data=v)
                h5.attrs["interpolation"] = self.interpolation
                import json
                h5.attrs["conf"] = json.dumps(self.conf)

    @classmethod
    def load(cls, path: str | Path) -> "FeaturePatches":
        import json

        import h5py

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: feature patches file not found")
        with h5py.File(path, "r") as h5:
            index = {k.replace("\\", "/"): v[()] for k, v in h5["index"].items()}
            return cls(h5["patches"][()], h5["origins"][()], h5["scales"][()], index,
                       str(h5.attrs["interpolation"]), json.loads(h5.attrs["conf"]))


def to_half(a: np.ndarray) -> np.ndarray:
    """float32 -> float16, with OpenCV's vectorised conversion (numpy's is ~10x slower)."""
    a = np.ascontiguousarray(a, np.float32)
    if a.size == 0 or a.ndim < 1:
        return a.astype(np.float16)
    flat = a.reshape(-1, a.shape[-1]) if a.ndim > 1 else a.reshape(-1, 1)
    if flat.shape[1] > 512:
        return a.astype(np.float16)
    return cv2.convertFp16(flat).view(np.float16).reshape(a.shape)


def to_float(a: np.ndarray) -> np.ndarray:
    """float16 -> float32 (OpenCV), other dtypes with numpy."""
    if a.dtype != np.float16 or a.size == 0:
        return np.asarray(a, np.float32)
    a = np.ascontiguousarray(a)
    flat = a.reshape(-1, a.shape[-1]) if a.ndim > 1 else a.reshape(-1, 1)
    if flat.shape[1] > 512:
        return a.astype(np.float32)
    return cv2.convertFp16(flat.view(np.int16)).reshape(a.shape)


def _cubic_weights(t: np.ndarray):
    """Catmull-Rom weights (and derivatives) for the 4 samples at -1, 0, 1, 2; t in [0, 1)."""
    t2, t3 = t * t, t * t * t
    w = np.stack([(-t3 + 2 * t2 - t), (3 * t3 - 5 * t2 + 2), (-3 * t3 + 4 * t2 + t), (t3 - t2)], -1) * 0.5
    dw = np.stack([(-3 * t2 + 4 * t - 1), (9 * t2 - 10 * t), (-9 * t2 + 8 * t + 1), (3 * t2 - 2 * t)], -1) * 0.5
    return w, dw


def _interp(patches, origins, scales, ids, xy, grad, mode):
    p = patches.shape[1]
    c = patches.shape[3]
    sc = scales[ids].astype(np.float64)
    # COLMAP image coords -> feature-map index coords -> patch-local index coords
    loc = xy * sc - 0.5 - origins[ids]
    if mode == "bicubic":
        lo, hi, taps, off = 1.0, p - 2.0, 4, -1
    else:
        lo, hi, taps, off = 0.0, p - 1.0, 2, 0
    inside = np.all((loc >= lo) & (loc <= hi), axis=1)
    clipped = np.clip(loc, lo, hi)
    i0 = np.minimum(np.floor(clipped), hi - 1).astype(np.int64)  # so that t in [0, 1]
    t = clipped - i0
    # zero derivative where the position was clamped (constant extension)
    moving = (loc >= lo) & (loc <= hi)
    if mode == "bicubic":
        wx, dwx = _cubic_weights(t[:, 0])
        wy, dwy = _cubic_weights(t[:, 1])
    else:
        wx = np.stack([1 - t[:, 0], t[:, 0]], -1)
        wy = np.stack([1 - t[:, 1], t[:, 1]], -1)
        dwx = np.broadcast_to(np.array([-1.0, 1.0]), wx.shape)
        dwy = dwx
    rng = np.arange(taps) + off
    rows = i0[:, 1, None] + rng          # (M, taps) y indices
    cols = i0[:, 0, None] + rng          # (M, taps) x indices
    flat = (ids[:, None, None] * p + rows[:, :, None]) * p + cols[:, None, :]
    v = to_float(np.take(patches.reshape(-1, c), flat.reshape(-1), axis=0))
    v = v.reshape(len(ids), taps * taps, c)
    # separable weights as one (M, k, taps*taps) matrix: value, d/dx, d/dy
    if not grad:
        wts = (wy[:, :, None] * wx[:, None, :]).reshape(len(ids), 1, taps * taps)
        # einsum, not `@`: BLAS's float32 products round per kernel (Determinism in docs/architecture.md)
        return np.einsum("mkt,mtc->mkc", wts.astype(np.float32), v)[:, 0], None, inside, (loc - clipped) / sc
    gx = sc[:, 0] * moving[:, 0]      # d/dx_image = d/dloc * scale; zero where clamped
    gy = sc[:, 1] * moving[:, 1]
    wts = np.stack([wy[:, :, None] * wx[:, None, :],
                    wy[:, :, None] * dwx[:, None, :] * gx[:, None, None],
                    dwy[:, :, None] * wx[:, None, :] * gy[:, None, None]], 1)
    out = np.einsum("mkt,mtc->mkc", wts.reshape(len(ids), 3, taps * taps).astype(np.float32), v)  # (M, 3, C)
    return out[:, 0], out[:, 1:].transpose(0, 2, 1), inside, (loc - clipped) / sc


def _patch_origins(xy: np.ndarray, scale: np.ndarray, p: int) -> np.ndarray:
    """Integer feature-map index of patch pixel (0, 0) so that the keypoint sits mid-patch."""
    u = xy * scale - 0.5
    return (np.floor(u) - (p // 2 - 1)).astype(np.int32)


def extract_patches_from_planes(planes: np.ndarray, scale: np.ndarray, xy: np.ndarray,
                                patch_size: int, dtype=np.float16, normalize: bool = True,
                                out: np.ndarray | None = None,
                                work: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Patches (N, P, P, C) around COLMAP positions ``xy`` (N, 2) of a (C, H, W) map.

    Outside the map the border value is repeated. With ``normalize`` every patch pixel's
    feature vector is scaled to unit L2 norm. Returns the patches (written into ``out``
    if given) and their origins (feature-map index of patch pixel (0, 0), x then y).
    """
    p = int(patch_size)
    c, h, w = planes.shape
    n = len(xy)
    origins = _patch_origins(np.asarray(xy, np.float64).reshape(-1, 2), scale, p)
    rng = np.arange(p)
    rows = np.clip(origins[:, 1, None] + rng, 0, h - 1)
    cols = np.clip(origins[:, 0, None] + rng, 0, w - 1)
    flat = (rows[:, :, None] * w + cols[:, None, :]).ravel()
    # normalised per pixel on the whole map (cheaper than per patch pixel once the
    # patches overlap), channels last, then gathered row by row
    if normalize:   # (OpenCV: multi-threaded, vectorised)
        ss = _buffer(work, "ss", (h, w))
        ss[:] = 0.0
        for k in range(c):
            cv2.accumulateSquare(planes[k], ss)
        cv2.sqrt(ss, ss)
        np.maximum(ss, 1e-12, out=ss)
        cv2.divide(1.0, ss, ss)
        normed = _buffer(work, "normed", planes.shape)
        for k in range(c):
            cv2.multiply(planes[k], ss, dst=normed[k])
        planes = normed
    hwc = _buffer(work, "hwc", (h, w, c))
    if c <= 512:
        cv2.merge(list(planes), dst=hwc)
    else:
        hwc[:] = planes.transpose(1, 2, 0)
    hwc = hwc.reshape(h * w, c)
    if dtype == np.float16:
        hwc = to_half(hwc)
    if out is None:
        out = np.empty((n, p, p, c), dtype)
    np.take(hwc, flat, axis=0, out=out.reshape(-1, c))
    return out, origins


def extract_patches_from_map(fmap: np.ndarray, scale: np.ndarray, xy: np.ndarray,
                             patch_size: int, dtype=np.float16) -> tuple[np.ndarray, np.ndarray]:
    """Patches (N, P, P, C) around ``xy`` of an (H, W, C) map (used as is, not normalised)."""
    return extract_patches_from_planes(np.ascontiguousarray(fmap.transpose(2, 0, 1)), scale, xy,
                                       patch_size, dtype, normalize=False)


ImageSource = Mapping[str, "np.ndarray | str | Path"]


def _image_input(images: ImageSource | Callable[[str], np.ndarray], name: str) -> np.ndarray | ImageFile:
    """What a task gets for image ``name``: the array, or the file's bytes for a path."""
    if callable(images) and not isinstance(images, Mapping):
        return images(name)
    if name not in images:
        raise InputError(f"refinement: no image given for {name!r}")
    img = images[name]
    if isinstance(img, (str, Path)):
        return ImageFile.read(img)
    return np.asarray(img)


def worker_extractor(conf: dict, threads: int | None = None) -> DenseExtractor:
    """An executor worker's extractor (:mod:`drivesfm.executor`): ``threads`` onnxruntime threads."""
    if threads is not None:
        conf = {**conf, "onnx": {**conf["onnx"], "num_threads": threads}}
    return DenseExtractor(conf)


def image_patches(extractor: DenseExtractor, items: list[tuple[Any, np.ndarray]]) -> list[tuple]:
    """Chunk function: (patches, origins, scale) of each (image, COLMAP positions (N, 2)).

    An image is a uint8 array or an :class:`~drivesfm.io.ImageFile` (decoded to grayscale).
    """
    c = extractor.conf
    dtype = np.float16 if c.dtype == "half" else np.float32
    work: dict = {}
    out = []
    for image, xy in items:
        planes, scale = extractor.planes(image.decode() if isinstance(image, ImageFile) else image, work)
        patches, origins = extract_patches_from_planes(planes, scale, xy, c.patch_size, dtype,
                                                       bool(c.l2_normalize), work=work)
        out.append((patches, origins, scale))
    return out


def extract_features(images: ImageSource | Callable[[str], np.ndarray],
                     keypoints: Mapping[str, np.ndarray],
                     conf: Mapping[str, Any] | None = None,
                     keep: Mapping[str, np.ndarray] | None = None,
                     extractor: DenseExtractor | None = None,
                     progress_desc: str | None = "dense features",
                     executor: Executor | None = None) -> FeaturePatches:
    """Dense features of every image, kept as patches around its (selected) keypoints.

    ``images``: name -> uint8 array (H, W) or (H, W, 3) RGB, or a path (read with
    :func:`drivesfm.io.read_image`), or a callable name -> array.
    ``keypoints``: name -> (N, 2) COLMAP coordinates. ``keep``: name -> keypoint
    indices (or a boolean mask) to store patches for; default all. The images are
    processed as tasks of ``executor`` (default: in this process); ``extractor``, if
    given, runs them in this process.
    """
    c = extractor.conf if extractor is not None else load_conf(conf)
    dtype = np.float16 if c.dtype == "half" else np.float32
    names = sorted(keypoints)
    sels, index, total = {}, {}, 0
    for name in names:
        n_kp = len(np.asarray(keypoints[name]).reshape(-1, 2))
        sel = np.arange(n_kp)
        if keep is not None:
            k = np.asarray(keep.get(name, np.zeros(0, np.int64)))
            sel = np.flatnonzero(k) if k.dtype == bool else np.unique(k.astype(np.int64))
        idx = np.full(n_kp, -1, np.int64)
        idx[sel] = total + np.arange(len(sel))
        sels[name], index[name] = sel, idx
        total += len(sel)
    used = [n for n in names if len(sels[n])]
    tasks = lazy(lambda n: (_image_input(images, n),
                            np.asarray(keypoints[n], np.float64).reshape(-1, 2)[sels[n]]), used)
    t0 = time.perf_counter()
    if extractor is not None:
        results = (image_patches(extractor, [task])[0] for task in tasks)
    else:
        ex = executor if executor is not None else in_process()
        results = ex.imap(image_patches, tasks, Setup(worker_extractor, to_dict(c)),
                          desc=progress_desc, unit="image")
    patches = origins = scales = None
    for name, (p, o, scale) in zip(used, results):
        if patches is None:
            patches = np.empty((total, c.patch_size, c.patch_size, p.shape[3]), dtype)
            origins = np.zeros((total, 2), np.int32)
            scales = np.zeros((total, 2), np.float32)
        rows = index[name][sels[name]]
        patches[rows[0]:rows[-1] + 1] = p
        origins[rows] = o
        scales[rows] = scale
    if patches is None:
        patches = np.zeros((0, c.patch_size, c.patch_size, feature_channels(c) or 1), dtype)
        origins = np.zeros((0, 2), np.int32)
        scales = np.zeros((0, 2), np.float32)
    fp = FeaturePatches(patches, origins, scales, index, str(c.interpolation), to_dict(c))
    log.info("dense features (%s): %d patches of %dx%dx%d from %d images, %.1f MB, %.1f s",
             c.backend, len(fp), c.patch_size, c.patch_size, fp.channels, len(names),
             fp.nbytes / 2**20, time.perf_counter() - t0)
    return fp
