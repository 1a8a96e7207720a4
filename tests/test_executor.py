"""The executor (drivesfm.executor): order, chunking, errors, worker state, and stage artifacts
that do not depend on where the work ran (in the stage's process, a local pool, a Dask cluster).
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from omegaconf import OmegaConf

from drivesfm import executor, features
from drivesfm.config import ConfigError, compose_yaml
from drivesfm.io import ImageFile, InputError, encode_png
from drivesfm.report import printed_params
from drivesfm.params import validate_params

REPO = Path(__file__).resolve().parents[1]
TINY = ["dataset.num_frames=6", "+dataset.width=352", "+dataset.height=94"]


# --------------------------------------------------------------------------- chunk functions

def _square_plus(state, chunk):
    """Chunk function: x*x + state."""
    return [x * x + (state or 0) for x in chunk]


def _shared_events(offset, events, finished, threads=None):
    """Worker state of :func:`_first_chunk_last`: an offset and the test's shared Event and list."""
    return offset, events, finished


def _first_chunk_last(state, chunk):
    """x*x + offset, the first chunk held until the second has finished (a shared Event): the
    results come back out of order on any machine, however loaded."""
    offset, second_done, finished = state
    if chunk[0] == 0 and not second_done.wait(timeout=120):
        raise RuntimeError("the second chunk never finished: the executor ran the chunks one at a time")
    out = [x * x + offset for x in chunk]
    finished.append(chunk[0])
    if chunk[0] != 0 and len(finished) == 1:
        second_done.set()
    return out


def _chunk_lengths(state, chunk):
    return [len(chunk)] * len(chunk)


def _fail_on_seven(state, chunk):
    for x in chunk:
        if x == 7:
            raise InputError(f"frames/{x:06d}.png: cannot decode image (corrupt or unsupported format)")
    return list(chunk)


def _one_result_short(state, chunk):
    return list(chunk)[:-1]


BUILT: list = []


def _offset(value, threads=None):
    BUILT.append((value, threads))
    return value


# --------------------------------------------------------------------------- unit tests

LOCAL_BACKENDS = {"in-process": {"workers": 1}, "pool": {"workers": 2, "chunk_size": 3}}


@pytest.mark.parametrize("conf", LOCAL_BACKENDS.values(), ids=LOCAL_BACKENDS.keys())
def test_results_come_back_in_input_order(conf):
    items = list(range(40))
    with executor.start(conf) as ex:
        got = ex.map(_square_plus, items, executor.Setup(_offset, 3))
        lazy = list(ex.imap(_square_plus, (x for x in items)))  # a generator: no length
    assert got == [x * x + 3 for x in items]
    assert lazy == [x * x for x in items]


def _out_of_order(ex, items: list[int], offset: int) -> tuple[list, list]:
    """``_first_chunk_last`` over ``items``: (the results, the first item of each chunk as it finished)."""
    import multiprocessing

    with multiprocessing.Manager() as manager:
        second_done, finished = manager.Event(), manager.list()
        got = ex.map(_first_chunk_last, items, executor.Setup(_shared_events, offset, second_done, finished))
        return got, list(finished)


def test_chunks_finished_out_of_order_come_back_in_input_order():
    with executor.start({"workers": 2, "chunk_size": 3}) as ex:
        got, finished = _out_of_order(ex, list(range(40)), 3)
    assert finished[0] != 0 and 0 in finished, finished  # the reordering did happen
    assert got == [x * x + 3 for x in range(40)]


def test_dask_local_cluster_started_by_the_executor_keeps_order():
    """No address: the executor starts a LocalCluster (of threads here: quicker to start)."""
    pytest.importorskip("distributed")
    with executor.start({"backend": "dask", "n_workers": 2, "processes": False, "chunk_size": 2}) as ex:
        got, finished = _out_of_order(ex, list(range(20)), 1)
        assert ex.parallelism == 2
    assert finished[0] != 0 and 0 in finished, finished
    assert got == [x * x + 1 for x in range(20)]


def test_chunk_size_automatic_and_configured():
    ex = executor.Executor({"workers": 2})
    assert [ex.chunk_size(n) for n in (1, 3, 100, 10_000)] == [1, 1, 13, 16]
    assert ex.chunk_size(None) == executor.AUTO_MAX_CHUNK
    assert executor.Executor({"workers": 2, "chunk_size": 5}).chunk_size(100) == 5
    with executor.start({"workers": 2, "chunk_size": 4}) as ex:
        assert ex.map(_chunk_lengths, list(range(10))) == [4] * 8 + [2] * 2


def test_worker_state_is_built_once_per_setup():
    executor.clear_worker_states()
    BUILT.clear()
    with executor.in_process() as ex:
        assert ex.map(_square_plus, list(range(30)), executor.Setup(_offset, 2)) == \
            [x * x + 2 for x in range(30)]
        ex.map(_square_plus, list(range(30)), executor.Setup(_offset, 2))
        ex.map(_square_plus, [1], executor.Setup(_offset, 5))  # another config: its own state
    assert BUILT == [(2, None), (5, None)]  # threads=None: in the stage's process


@pytest.mark.parametrize("conf", LOCAL_BACKENDS.values(), ids=LOCAL_BACKENDS.keys())
def test_a_task_error_is_raised_as_itself_naming_the_file(conf):
    with executor.start(conf) as ex, pytest.raises(InputError, match=r"frames/000007.png: cannot decode"):
        ex.map(_fail_on_seven, list(range(30)))


def test_a_chunk_function_must_return_one_result_per_item():
    with executor.start({"workers": 1, "chunk_size": 3}) as ex, \
            pytest.raises(RuntimeError, match="returned 2 results for a chunk of 3"):
        ex.map(_one_result_short, [1, 2, 3])


def test_corrupt_image_in_a_pool_worker_names_the_file():
    good = ImageFile("seq/000000.png", encode_png(np.full((40, 60), 128, np.uint8)))
    bad = ImageFile("seq/000001.png", b"\x89PNG\r\n\x1a\n garbage")
    setup = executor.Setup(features.worker_extractor, {})
    with executor.start({"workers": 2, "chunk_size": 1}) as ex, \
            pytest.raises(InputError, match=r"seq/000001.png: cannot decode image"):
        ex.map(features.extract_images, [good, bad, good], setup)


def test_config_of_the_other_backend_is_an_error():
    with pytest.raises(ConfigError, match=r"executor.address: a setting of backend dask"):
        executor.load_conf({"address": "tcp://h:8786"})
    with pytest.raises(ConfigError, match=r"executor.workers: a setting of backend local"):
        executor.load_conf({"backend": "dask", "workers": 2})
    with pytest.raises(ConfigError, match=r"executor.n_workers: sets up the LocalCluster"):
        executor.load_conf({"backend": "dask", "address": "tcp://h:8786", "n_workers": 2})
    with pytest.raises(ConfigError, match=r"executor.backend"):
        executor.load_conf({"backend": "spark"})


def test_executor_is_no_declared_dvc_param_of_any_stage():
    """Switching the executor changes no stage's params, so DVC re-runs nothing."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        for p in stage.get("params", []):
            keys = (p.get("params.yaml") or []) if isinstance(p, dict) else [p]
            assert not any(str(k).split(".")[0] == "executor" for k in keys), (name, p)
        assert not any("executor" in str(d) for d in stage.get("deps", [])), name
    local = yaml.safe_load(compose_yaml(config_dir=REPO / "conf"))
    # the report declares (and prints) every top-level key but executor
    (declared,) = [p["params.yaml"] for p in stages["report"]["params"] if isinstance(p, dict)]
    assert sorted(declared) == sorted(printed_params(local)) == sorted(k for k in local if k != "executor")
    dask = yaml.safe_load(compose_yaml(["executor=dask"], config_dir=REPO / "conf"))
    assert local["executor"]["backend"] == "local" and dask["executor"]["backend"] == "dask"
    assert {k: v for k, v in local.items() if k != "executor"} == \
        {k: v for k, v in dask.items() if k != "executor"}


# --------------------------------------------------------------------------- stages

def digest(folder: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(folder)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def params_with(*overrides: str):
    return validate_params(OmegaConf.create(compose_yaml([*TINY, *overrides], config_dir=REPO / "conf")))


PER_FRAME_AND_PAIR = [("segment", []), ("extract", []), ("mask_keypoints", []),
                      ("pair", ["temporal"]), ("pair", ["semantic"]), ("match", ["temporal"]),
                      ("match", ["semantic"])]
OUTPUTS = ["data/masks", "features/all", "features/static", "matches/temporal", "matches/semantic"]


def run_stages(params, cwd: Path, monkeypatch) -> dict[str, str]:
    import importlib

    monkeypatch.chdir(cwd)
    for name, args in PER_FRAME_AND_PAIR:
        importlib.import_module(f"stages.{name}").main(params, args)
    return {out: digest(cwd / out) for out in OUTPUTS}


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    """A tiny synthetic sequence (6 frames, 352x94), generated once."""
    from stages import download

    root = tmp_path_factory.mktemp("sequence")
    cwd = os.getcwd()
    os.chdir(root)
    try:
        download.main(params_with(), [])
    finally:
        os.chdir(cwd)
    return root / "data" / "sequence"


@pytest.fixture(scope="module")
def reference(sequence, tmp_path_factory) -> dict[str, str]:
    """The artifacts of ``executor: local`` with every task in the stage's process."""
    ws = tmp_path_factory.mktemp("in_process")
    (ws / "data").mkdir()
    (ws / "data" / "sequence").symlink_to(sequence)
    mp = pytest.MonkeyPatch()
    try:
        digests = run_stages(params_with("executor.workers=1"), ws, mp)
    finally:
        mp.undo()
    for v in ("temporal", "semantic"):  # something to compare: matched pairs, masked pixels
        assert json.loads((ws / "matches" / v / "summary.json").read_text())["num_verified_pairs"] > 0
    assert max(json.loads((ws / "data" / "masks" / "summary.json").read_text())
               ["masked_fraction"].values()) > 0
    return digests


def workspace(sequence, tmp_path: Path) -> Path:
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "sequence").symlink_to(sequence)
    return tmp_path


def test_local_pool_writes_the_same_bytes_as_in_process(sequence, reference, tmp_path, monkeypatch):
    got = run_stages(params_with("executor.workers=2", "executor.chunk_size=1"),
                     workspace(sequence, tmp_path), monkeypatch)
    assert got == reference


def test_dask_local_cluster_of_two_workers_writes_the_same_bytes(sequence, reference, tmp_path,
                                                                 monkeypatch):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        params = params_with("executor=dask", f"executor.address={cluster.scheduler_address}",
                             "executor.chunk_size=2")
        got = run_stages(params, workspace(sequence, tmp_path), monkeypatch)
    assert got == reference


def test_an_address_that_is_not_a_dask_scheduler_fails_fast_naming_it():
    """An HTTP server accepts the connection but never answers dask's handshake: one line naming the
    address within the deadline, not a hang."""
    import http.server
    import threading

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    address = f"tcp://127.0.0.1:{server.server_address[1]}"
    t = time.perf_counter()
    try:
        with pytest.raises(ConfigError, match=f"executor.address: .*{address}.*dask scheduler"):
            executor.start({"backend": "dask", "address": address}).open()
    finally:
        server.shutdown()
    assert time.perf_counter() - t < executor.CONNECT_TIMEOUT_S + 10


def test_a_scheduler_without_workers_says_what_to_start(monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(executor, "WORKER_TIMEOUT_S", 2.0)
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        with pytest.raises(ConfigError, match=rf"executor.address {address}: the dask scheduler has no worker "
                                              rf".*dask worker {address}"):
            executor.start({"backend": "dask", "address": address}).open()
