"""drivesfm.datasets.download against a local HTTP server (127.0.0.1, started here), and source=url."""
from __future__ import annotations

import hashlib
import io
import os
import tarfile
import zipfile

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf

from drivesfm import datasets
from drivesfm.config import ConfigError
from drivesfm.datasets.download import DownloadError, extract_members, fetch, part_path
from drivesfm.io import InputError
from drivesfm.sequence import Sequence
from http_server import Server

DRIVE = "2013_05_28_drive_0000_sync"


@pytest.fixture
def server(monkeypatch):
    for var in ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    s = Server()
    yield s
    s.stop()


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def make_zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return buf.getvalue()


def make_targz(files: dict[str, bytes], prefix: str = "./") -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for name, data in files.items():
            info = tarfile.TarInfo(prefix + name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return buf.getvalue()


PAYLOAD = {f"dir/sub/file{i}.bin": os.urandom(3000 + i) for i in range(4)} | {"top.txt": b"top\n"}
ZIP = make_zip(PAYLOAD)
TARGZ = make_targz(PAYLOAD)


# --------------------------------------------------------------------------- fetch

def test_fetch_and_cache(server, tmp_path):
    url = server.add("/a/archive.zip", ZIP)
    dest = fetch(url, tmp_path / "dl" / "archive.zip", sha256=sha(ZIP), progress=False)
    assert dest.read_bytes() == ZIP and not part_path(dest).exists()
    assert server.requests == [("/a/archive.zip", None)]
    # a finished download is not fetched again (with or without a checksum)
    assert fetch(url, dest, sha256=sha(ZIP), progress=False) == dest
    assert fetch(url, dest, progress=False) == dest
    assert len(server.requests) == 1


def test_resume_in_a_later_call(server, tmp_path):
    url = server.add("/archive.tar.gz", TARGZ)
    dest = tmp_path / "archive.tar.gz"
    server.cut_after = [5000]
    with pytest.raises(DownloadError, match=r"connection closed after 5000 of \d+ bytes.*run again "
                                            r"to resume"):
        fetch(url, dest, sha256=sha(TARGZ), progress=False, retries=0)
    assert part_path(dest).read_bytes() == TARGZ[:5000] and not dest.exists()
    fetch(url, dest, sha256=sha(TARGZ), progress=False, retries=0)
    assert server.requests == [("/archive.tar.gz", None), ("/archive.tar.gz", "bytes=5000-")]
    assert sha(dest.read_bytes()) == sha(TARGZ) and not part_path(dest).exists()


def test_resume_within_one_call(server, tmp_path):
    url = server.add("/archive.zip", ZIP)
    server.cut_after = [1000, 2000]  # two cuts, then the rest
    dest = fetch(url, tmp_path / "archive.zip", sha256=sha(ZIP), progress=True, chunk_size=512,
                 retries=3, retry_wait=0)
    assert dest.read_bytes() == ZIP
    assert [r for _, r in server.requests] == [None, "bytes=1000-", "bytes=3000-"]


def test_server_ignoring_range_restarts_cleanly(server, tmp_path):
    url = server.add("/archive.zip", ZIP)
    dest = tmp_path / "archive.zip"
    part_path(dest).write_bytes(b"\0" * 777)  # stale partial download
    server.ignore_range = True  # answers 200 with the whole file
    fetch(url, dest, sha256=sha(ZIP), progress=False)
    assert server.requests == [("/archive.zip", "bytes=777-")]
    assert dest.read_bytes() == ZIP


def test_part_already_complete(server, tmp_path):
    url = server.add("/archive.zip", ZIP)
    dest = tmp_path / "archive.zip"
    part_path(dest).write_bytes(ZIP)  # cut off after the last byte, before the rename
    fetch(url, dest, sha256=sha(ZIP), progress=False)  # server answers 416 bytes */size
    assert dest.read_bytes() == ZIP and [r for _, r in server.requests] == [f"bytes={len(ZIP)}-"]


def test_checksum_mismatch_deletes_the_file(server, tmp_path):
    url = server.add("/archive.zip", ZIP)
    dest = tmp_path / "archive.zip"
    wrong = "0" * 64
    with pytest.raises(DownloadError, match=rf"sha256 mismatch: expected {wrong}, got {sha(ZIP)}"):
        fetch(url, dest, sha256=wrong, progress=False)
    assert not dest.exists() and not part_path(dest).exists()
    # a cached file that no longer matches is downloaded again
    dest.write_bytes(b"corrupt")
    fetch(url, dest, sha256=sha(ZIP), progress=False)
    assert dest.read_bytes() == ZIP


def test_http_errors(server, tmp_path):
    with pytest.raises(DownloadError, match="HTTP 404"):
        fetch(server.url + "/nothing.zip", tmp_path / "x.zip", progress=False)
    with pytest.raises(ConfigError, match="64 hexadecimal digits"):
        fetch(server.url + "/nothing.zip", tmp_path / "x.zip", sha256="abc", progress=False)
    assert not (tmp_path / "x.zip").exists()


# --------------------------------------------------------------------------- extract

@pytest.mark.parametrize("data,name", [(ZIP, "a.zip"), (TARGZ, "a.tar.gz")],
                         ids=["zip", "tar.gz"])
def test_extract_only_needed_members(tmp_path, data, name):
    archive = tmp_path / name
    archive.write_bytes(data)
    out = tmp_path / "out"
    got = extract_members(archive, ["dir/sub/file[12].bin", "top.txt"], out)
    assert got == ["dir/sub/file1.bin", "dir/sub/file2.bin", "top.txt"]
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == got
    assert (out / "dir/sub/file2.bin").read_bytes() == PAYLOAD["dir/sub/file2.bin"]
    with pytest.raises(InputError, match=r"no member matches \['nope/\*'\]"):
        extract_members(archive, ["top.txt", "nope/*"], tmp_path / "out2")
    assert extract_members(archive, ["nope/*"], tmp_path / "out3", require_all=False) == []


def test_extract_rejects_unsafe_paths(tmp_path):
    archive = tmp_path / "evil.zip"
    archive.write_bytes(make_zip({"../evil.txt": b"x"}))
    with pytest.raises(InputError, match="outside the target folder"):
        extract_members(archive, ["*"], tmp_path / "out")
    assert not (tmp_path / "evil.txt").exists()
    (tmp_path / "junk.zip").write_bytes(b"not an archive")
    with pytest.raises(InputError, match="not a zip or tar archive"):
        extract_members(tmp_path / "junk.zip", ["*"], tmp_path / "out")


# --------------------------------------------------------------------------- source=url

def png(img) -> bytes:
    return cv2.imencode(".png", img)[1].tobytes()


def test_materialize_from_url(server, tmp_path):
    perspective = (b"P_rect_00: 50.0 0.0 8.0 0.0 0.0 50.0 4.0 0.0 0.0 0.0 1.0 0.0\n"
                   b"P_rect_01: 50.0 0.0 8.0 -25.0 0.0 50.0 4.0 0.0 0.0 0.0 1.0 0.0\n")
    poses = "".join(f"{f} 1 0 0 {f} 0 1 0 0 0 0 1 0 0 0 0 1\n" for f in range(20) if f != 12)
    images = {f"{DRIVE}/image_00/data_rect/{f:010d}.png": png(np.full((8, 16, 3), f, np.uint8))
              for f in range(20)}
    calib_zip = make_zip({"calibration/perspective.txt": perspective})
    poses_tgz = make_targz({f"data_poses/{DRIVE}/cam0_to_world.txt": poses.encode()})
    images_zip = make_zip(images)  # like the official per-drive zips: <drive>/image_00/...
    cache = tmp_path / "cache"
    conf = {
        "name": "kitti360", "source": "url", "first": 10, "last": 14, "cache_dir": str(cache),
        "archives": [
            {"url": server.add("/calibration.zip", calib_zip), "sha256": sha(calib_zip),
             "members": ["calibration/perspective.txt"]},
            {"url": server.add("/data_poses.tar.gz", poses_tgz)},
            {"url": server.add("/drive_image_00.zip", images_zip), "into": "data_2d_raw",
             "sha256": sha(images_zip)},
        ],
    }
    out = tmp_path / "seq"
    out.mkdir()
    summary = datasets.materialize(OmegaConf.create(conf), out)
    seq = Sequence.load(out)
    assert seq.names == [f"{f:010d}.png" for f in range(10, 15)]
    assert len(seq.poses) == 4 and summary["num_frames_with_pose"] == 4  # frame 12 has no pose
    assert seq.camera.fx == 50.0 and (seq.camera.width, seq.camera.height) == (16, 8)
    root = cache / "kitti360"
    assert summary["source"] == str(root) and summary["source_type"] == "url"
    assert [a["extracted"] for a in summary["archives"]] == [1, 1, 5]  # only the selected frames
    assert sorted(p.name for p in (root / "data_2d_raw" / DRIVE / "image_00" / "data_rect").iterdir()) \
        == seq.names
    assert (cache / "drive_image_00.zip").read_bytes() == images_zip
    n_requests = len(server.requests)
    # a second run re-uses the cached archives: no network
    out2 = tmp_path / "seq2"
    out2.mkdir()
    datasets.materialize(OmegaConf.create({**conf, "first": 15, "last": 19}), out2)
    assert len(server.requests) == n_requests
    assert Sequence.load(out2).names[-1] == "0000000019.png"


def test_a_download_that_is_no_archive_is_deleted_and_fetched_again(server, tmp_path):
    """A URL serving an HTML page as x.zip: the message says so, and the next run downloads again."""
    cache = tmp_path / "cache"
    url = server.add("/x.zip", b"<!DOCTYPE html><html><body>Please log in</body></html>")
    conf = OmegaConf.create({"name": "kitti360", "source": "url", "cache_dir": str(cache),
                             "first": 0, "last": 0, "archives": [{"url": url}]})
    for attempt in range(2):
        out = tmp_path / f"seq{attempt}"
        out.mkdir()
        with pytest.raises(DownloadError) as err:
            datasets.materialize(conf, out)
        message = str(err.value)
        assert "x.zip: not a zip or tar archive (it looks like an HTML page" in message
        assert "the file was deleted, so the next run downloads it again" in message
        assert not (cache / "x.zip").exists()
    assert len([r for r in server.requests if "/x.zip" in str(r)]) == 2


def test_url_archive_config_errors(server, tmp_path):
    base = {"name": "kitti360", "source": "url", "cache_dir": str(tmp_path / "cache")}
    out = tmp_path / "seq"
    out.mkdir()
    with pytest.raises(ConfigError, match=r"archives\[0\]: unknown key\(s\) \['md5'\]"):
        datasets.materialize(OmegaConf.create({**base, "archives": [{"url": "http://x/a.zip",
                                                                     "md5": "0"}]}), out)
    with pytest.raises(ConfigError, match="cached as 'a.zip'"):
        datasets.materialize(OmegaConf.create({**base, "archives": [
            {"url": "http://x/a.zip"}, {"url": "http://y/a.zip"}]}), out)
    assert server.requests == []  # nothing downloaded on a bad config
    # an archive that holds none of the needed files
    url = server.add("/other.zip", make_zip({"unrelated/file.txt": b"x"}))
    with pytest.raises(InputError, match="holds none of the files this selection needs"):
        datasets.materialize(OmegaConf.create({**base, "archives": [{"url": url}]}), out)
