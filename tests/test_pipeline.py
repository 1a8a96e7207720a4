"""End to end: the real DVC pipeline on a tiny synthetic sequence, in a temporary copy of the repo.

Checks the report and metrics of `dvc repro`; that cached outputs are
deterministic, so forcing a stage leaves everything downstream up to date; that
`dvc exp run` re-runs only what a changed param reaches (a road setting, run; the
window and a BA setting, checked by `dvc status` and a dry run), that switching the executor
or byte-compiling the code re-runs nothing; that `dvc plots show`
renders the declared plots; that bad params fail
at the door; that SIGTERM (or SIGKILL) leaves no temporary output behind; that
degenerate runs (one frame, nothing registered, no ground truth) report instead
of crashing; that a stage given a corrupt image (or the road stage a missing
label) fails naming the file and leaves no artifact; and (slow) the road scale and
surface of the synthetic default.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from drivesfm.config import compose_yaml

REPO = Path(__file__).resolve().parents[1]
COPY = ["dvc.yaml", "conf", "stages", "drivesfm", "plots", ".dvcignore", "pytest.ini", "data/inputs/README.md"]
TINY = {"num_frames": 14, "width": 352, "height": 94}

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="git is needed by DVC")


def sh(cmd: list[str], cwd: Path, check: bool = True, **extra_env: str) -> subprocess.CompletedProcess:
    env = {**os.environ, **extra_env, "DRIVESFM_PROGRESS": "0", "PYTHONPATH": str(cwd),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n"
                             f"{proc.stderr[-4000:]}")
    return proc


def read_recording(path: Path):
    """(per-frame table, static table) of a rerun recording, through rerun's own dataframe API."""
    from rerun.chunk import RrdReader

    store = RrdReader(path).stream().collect()
    return (store.reader(index="frame").to_arrow_table().to_pandas(),
            store.reader(index=None).to_arrow_table().to_pandas())


def ran_stages(output: str) -> set[str]:
    return set(re.findall(r"Running stage '([^']+)'", output))


def dvc(*args: str, cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    return sh([sys.executable, "-m", "dvc", *args], cwd, check=check)


def digest(folder: Path) -> str:
    """SHA-256 over the relative paths and bytes of every file below ``folder``."""
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(folder)).encode() + path.read_bytes())
    return h.hexdigest()


def temporaries(ws: Path) -> list[Path]:
    """Temporary outputs (``.<name>.<random>.tmp``) anywhere in a workspace's artifact folders."""
    roots = [ws / d for d in ("data", "features", "pairs", "matches", "models", "road", "eval", "metrics",
                              "timings", "reports")]
    return [p for r in roots if r.exists() for p in r.rglob(".*.tmp*")]


def bare_copy(workspace: Path, dest: Path) -> Path:
    """The workspace's files without git and DVC: stages run by hand, nothing else is touched."""
    shutil.copytree(workspace, dest, ignore=shutil.ignore_patterns(".dvc", ".git"))
    return dest


def params_file(ws: Path, *overrides: str) -> Path:
    path = ws / "params.test.yaml"
    path.write_text(compose_yaml(list(overrides), config_dir=ws / "conf"))
    return path


def stage(ws: Path, name: str, *args: str, params: Path | None = None, check: bool = True):
    """Run one stage by hand (``python -m stages.<name>``), with another params file if given."""
    env = {"DRIVESFM_PARAMS": str(params)} if params else {}
    return sh([sys.executable, "-m", f"stages.{name}", *args], ws, check=check, **env)


def make_workspace(ws: Path, synthetic_conf: dict) -> Path:
    """A git + DVC copy of the repository in ``ws`` whose synthetic dataset config is updated."""
    ws.mkdir(parents=True, exist_ok=True)
    for item in COPY:
        src = REPO / item
        if src.is_dir():
            shutil.copytree(src, ws / item, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            (ws / item).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, ws / item)
    synthetic = ws / "conf" / "dataset" / "synthetic.yaml"
    conf = yaml.safe_load(synthetic.read_text())
    conf.update(synthetic_conf)
    synthetic.write_text(yaml.safe_dump(conf, sort_keys=False))
    # every stage in its own process: on a 14-frame sequence a pool's start-up is all it adds
    # (tests/test_executor.py checks that the pool writes the same bytes)
    local = ws / "conf" / "executor" / "local.yaml"
    local.write_text(yaml.safe_dump({**yaml.safe_load(local.read_text()), "workers": 1}, sort_keys=False))
    (ws / "params.yaml").write_text(compose_yaml(config_dir=ws / "conf"))
    sh(["git", "init", "-q"], ws)
    sh([sys.executable, "-m", "dvc", "init", "-q"], ws)
    sh([sys.executable, "-m", "dvc", "config", "hydra.enabled", "True"], ws)
    sh([sys.executable, "-m", "dvc", "config", "hydra.plugins_path", "conf/plugins"], ws)
    sh([sys.executable, "-m", "dvc", "config", "core.analytics", "false"], ws)
    sh(["git", "add", "-A"], ws)
    sh(["git", "commit", "-qm", "pipeline"], ws)
    return ws


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    ws = make_workspace(tmp_path_factory.mktemp("pipeline"), TINY)
    proc = sh([sys.executable, "-m", "dvc", "repro"], ws)
    (ws / "repro.log").write_text(proc.stdout + proc.stderr)
    sh(["git", "add", "-A"], ws)
    sh(["git", "commit", "-qm", "dvc repro"], ws)  # tests that change the workspace go back here
    return ws


def restore(ws: Path) -> None:
    """The workspace as committed after `dvc repro` (params, lock, metrics, outputs)."""
    sh(["git", "checkout", "--", "."], ws)
    dvc("checkout", "--force", cwd=ws)


def test_repro_writes_report_and_finite_metrics(workspace):
    log = (workspace / "repro.log").read_text()
    variants = ["baseline", "temporal", "semantic", "moving"]
    expected = {"download", "segment", "extract", "mask_keypoints", "moving_keypoints", "report"} | {
        f"{s}@{v}" for s in ("pair", "match", "map", "road", "evaluate", "view") for v in variants}
    assert expected <= ran_stages(log)
    report = (workspace / "reports" / "report.md").read_text()
    for label in ("Baseline", "+temporal", "+temporal+semantic", "+temporal+semantic (moving)"):
        assert f"| {label} |" in report
    # which masks and policy made each variant's keypoints
    assert "| +temporal+semantic | static | all: every dynamic-class keypoint dropped |" in report
    assert "| +temporal+semantic (moving) | moving | moving:" in report
    moving = json.loads((workspace / "features" / "moving" / "summary.json").read_text())
    totals = moving["counts_total"]
    assert set(totals) == {"static_class", "kept_static", "dropped_moving", "dropped_unsure"}
    assert totals["kept_static"] + totals["dropped_moving"] + totals["dropped_unsure"] > 0
    assert f"{totals['kept_static']} dynamic-class keypoints kept as static" in report
    assert len(moving["counts_per_frame"]) == TINY["num_frames"]
    for fig in ("trajectories.png", "frame_errors.png", "masking.png", "road_surface.png", "camera_heights.png"):
        assert (workspace / "reports" / "figures" / fig).stat().st_size > 1000
    headings = [ln for ln in report.splitlines() if ln.startswith("## ")]
    assert headings[0] == "## Table 1", headings  # the first section, after the title and the run's header
    assert "| Method | ATE (m) | Time (min) | Registered | Pairs |" in report
    assert "| Method | Road scale | Scale error (%) | ATE SE(3) road scale (m) | ATE path length (m) |" in report
    proc = sh([sys.executable, "-m", "drivesfm.provenance"], workspace)
    assert "are from the current params.yaml" in proc.stdout
    for v in variants:
        m = json.loads((workspace / "metrics" / f"{v}.json").read_text())
        assert m["num_frames"] == TINY["num_frames"]
        assert m["num_registered"] >= 3, m
        assert m["ate_rmse_m"] is not None and m["ate_rmse_m"] >= 0
        assert m["time_min"] > 0
        assert m["alignment"] == "sim3" and m["ate_rmse_m"] == m["ate_sim3_rmse_m"]
        assert m["ate_se3_path_length_rmse_m"] is not None
        # a road scale and its ATE, or none and the reason, in the metrics and the report
        road = json.loads((workspace / "road" / v / "summary.json").read_text())
        assert m["road_scale"] == road["scale"]
        if road["scale"] is None:
            assert m["ate_se3_road_scale_rmse_m"] is None and m["road_scale_reason"]
            assert f"- {m['label']}: no scale: {m['road_scale_reason']}." in report
        else:
            assert m["ate_se3_road_scale_rmse_m"] is not None and m["road_scale_error_pct"] is not None
            assert (workspace / "road" / v / "surface.ply").stat().st_size > 1000
    # one rerun recording per variant, linked from the report, read back with rerun's dataframe API
    assert "rerun reports/semantic.rrd" in report
    for v in variants:
        assert f"[`{v}.rrd`]({v}.rrd)" in report
        m = json.loads((workspace / "metrics" / f"{v}.json").read_text())
        frames, static = read_recording(workspace / "reports" / f"{v}.rrd")
        assert len(frames) == TINY["num_frames"]
        assert frames["/world/camera/image:EncodedImage:blob"].notna().sum() == TINY["num_frames"]
        assert frames["/world/camera/image/segmentation:SegmentationImage:buffer"].notna().sum() == TINY["num_frames"]
        assert frames["/world/camera:Transform3D:translation"].notna().sum() == m["num_registered"]
        assert frames["/plots/ate:Scalars:scalars"].notna().sum() == m["num_evaluated"]
        assert frames["/world/camera/image/keypoints:Points2D:positions"].notna().sum() == TINY["num_frames"]
        points = static["/world/points:Points3D:positions"][0]
        import pycolmap
        assert len(points) == pycolmap.Reconstruction(str(workspace / "models" / "refined" / v / "sparse")).num_points3D()
        assert "/world/path/ground_truth:LineStrips3D:strips" in static.columns
    pairs = {v: json.loads((workspace / "metrics" / f"{v}.json").read_text())["num_pairs"]
             for v in variants}
    n = TINY["num_frames"]
    assert pairs["baseline"] == n * (n - 1) // 2
    assert pairs["temporal"] == pairs["semantic"] == pairs["moving"] < pairs["baseline"]


def test_cached_outputs_are_deterministic_and_forcing_a_stage_stops_there(workspace):
    """Identical inputs give identical outputs: a forced stage leaves everything downstream up to date."""
    assert "up to date" in dvc("status", cwd=workspace).stdout
    for summary in workspace.glob("**/summary.json"):
        assert "time" not in summary.read_text(), summary  # wall times live in timings/
    timing = json.loads((workspace / "timings" / "map@temporal.json").read_text())
    assert timing["stage"] == "map@temporal" and timing["wall_time_s"] > 0
    before = digest(workspace / "models" / "mapped" / "temporal")
    proc = dvc("repro", "--force", "--single-item", "map@temporal", cwd=workspace)
    assert ran_stages(proc.stdout + proc.stderr) == {"map@temporal"}
    assert digest(workspace / "models" / "mapped" / "temporal") == before
    assert "up to date" in dvc("status", cwd=workspace).stdout
    before = digest(workspace / "road" / "temporal")  # RANSAC and the surface mosaic are seeded
    proc = dvc("repro", "--force", "--single-item", "road@temporal", cwd=workspace)
    assert ran_stages(proc.stdout + proc.stderr) == {"road@temporal"}
    assert digest(workspace / "road" / "temporal") == before
    assert "up to date" in dvc("status", cwd=workspace).stdout
    # by hand, outside DVC: only the stage's own timing file differs from dvc.lock
    stage(workspace, "match", "semantic")
    status = dvc("status", "--json", cwd=workspace).stdout
    assert set(json.loads(status)) == {"match@semantic"}, status
    assert "timings/match@semantic.json" in status
    restore(workspace)
    assert "up to date" in dvc("status", cwd=workspace).stdout


def test_a_road_param_reruns_only_what_reads_it(workspace):
    """A real `dvc exp run`: the road stages, the evaluations that read them and the report.

    The tiny sequence's models hold fewer road points than `road.min_road_points` (100);
    lowering it moves the road stage on to its next check, a new reason without a scale,
    which the evaluations then report."""
    metrics = workspace / "metrics" / "temporal.json"
    before = json.loads(metrics.read_text())["road_scale_reason"]
    assert "road points in the model" in before, before
    proc = dvc("exp", "run", "-S", "road.min_road_points=20", cwd=workspace)
    try:
        variants = ("baseline", "temporal", "semantic", "moving")
        expected = {f"{s}@{v}" for s in ("road", "evaluate", "view") for v in variants} | {"report"}
        assert ran_stages(proc.stdout + proc.stderr) == expected
        after = json.loads(metrics.read_text())["road_scale_reason"]
        assert after != before and "frames with a road plane" in after, after
    finally:
        restore(workspace)
    assert "up to date" in dvc("status", cwd=workspace).stdout


def test_a_bundle_adjustment_param_reaches_only_what_reads_it(workspace):
    """`refine.BA.max_iterations` is declared by the BA stages only: they and what follows them."""
    sh([sys.executable, "-m", "drivesfm.params", "refine.BA.max_iterations=50"], workspace)
    try:
        variants = ("baseline", "temporal", "semantic", "moving")
        changed = set(json.loads(dvc("status", "--json", cwd=workspace).stdout))
        # and the report, which states each variant's refinement
        assert changed == {f"refine_bundle@{v}" for v in variants} | {"report"}, changed
        proc = dvc("repro", "--dry", "--force-downstream", cwd=workspace)
        expected = {f"{s}@{v}" for s in ("refine_bundle", "road", "evaluate", "view") for v in variants} | {"report"}
        assert ran_stages(proc.stdout + proc.stderr) == expected
    finally:
        restore(workspace)
    assert "up to date" in dvc("status", cwd=workspace).stdout


def test_switching_the_executor_reruns_nothing(workspace):
    """Where the work runs is not a declared param: no stage's hash changes."""
    proc = dvc("exp", "run", "-S", "executor=dask", "-S", "executor.n_workers=2", cwd=workspace)
    assert ran_stages(proc.stdout + proc.stderr) == set(), proc.stdout
    assert yaml.safe_load((workspace / "params.yaml").read_text())["executor"]["backend"] == "dask"
    assert "up to date" in dvc("status", cwd=workspace).stdout
    restore(workspace)


def test_bytecode_changes_no_stage(workspace):
    """`make repro` byte-compiles the code and Python writes bytecode wherever it may: the
    stages' code directories must hash the same with or without `__pycache__` (`.dvcignore`)."""
    def drop_bytecode():
        for root in ("drivesfm", "stages"):
            for cache in list((workspace / root).rglob("__pycache__")):  # not while walking
                shutil.rmtree(cache)

    try:
        drop_bytecode()
        assert "up to date" in dvc("status", cwd=workspace).stdout
        sh([sys.executable, "-m", "compileall", "-q", "drivesfm", "stages"], workspace)
        assert any((workspace / "drivesfm").rglob("*.pyc"))
        assert "up to date" in dvc("status", cwd=workspace).stdout
    finally:
        drop_bytecode()


def test_plots_show_renders_every_variants_plots(workspace):
    data = json.loads(dvc("plots", "show", "--json", cwd=workspace).stdout)["data"]
    for v in ("baseline", "temporal", "semantic"):
        for name, field in (("frames.csv", "error_m"), ("top_view.csv", "y_m")):
            (plot,) = data[f"eval/{v}/{name}"]
            rows = plot["content"]["data"]["values"]
            assert plot["type"] == "vega" and rows and all(field in r for r in rows)
    paths = {r["path"] for r in data["eval/temporal/top_view.csv"][0]["content"]["data"]["values"]}
    assert paths == {"ground truth", "estimate"}
    proc = dvc("plots", "show", "-o", "plots_out", cwd=workspace)
    html = (workspace / "plots_out" / "index.html").read_text()
    assert "No plots were loaded" not in proc.stdout + proc.stderr
    assert html.count("vega") > 6 and "top view" in html
    shutil.rmtree(workspace / "plots_out")
    # against a revision (as against an experiment): both revisions' rows, told apart by rev
    diff = json.loads(dvc("plots", "diff", "HEAD", "--json", cwd=workspace).stdout)["data"]
    (plot,) = diff["eval/temporal/top_view.csv"]
    assert set(plot["revisions"]) == {"HEAD", "workspace"}
    assert {r["rev"] for r in plot["content"]["data"]["values"]} == {"HEAD", "workspace"}


def test_bad_params_fail_at_the_door_before_any_work(workspace):
    """`dvc exp run -S` with a bad value fails while DVC composes params.yaml (the inputs
    resolver validates first): params.yaml, the lock and every file are as before."""
    before = {p: p.read_bytes() for p in (workspace / "params.yaml", workspace / "dvc.lock")}
    status = sh(["git", "status", "--porcelain", "--untracked-files=all"], workspace).stdout
    proc = dvc("exp", "run", "-S", "temporal.k=2.7", cwd=workspace, check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "temporal.k: expected an integer >= 1, got 2.7 (float)" in out
    assert "Traceback" not in out and "Running stage" not in out
    assert {p: p.read_bytes() for p in before} == before
    assert sh(["git", "status", "--porcelain", "--untracked-files=all"], workspace).stdout == status
    assert "up to date" in dvc("status", cwd=workspace).stdout
    proc = sh([sys.executable, "-m", "drivesfm.params", "+refine.KA.bogus=1"], workspace, check=False)
    assert proc.returncode != 0 and "refine.KA: unknown key 'bogus'" in proc.stderr
    assert "params.yaml not written" in proc.stderr


class CreationWatch:
    """Waits, without polling, for a path matching a glob to be created under a folder: Linux inotify
    (creations and renames in every folder below, watched as they appear) and the process's pidfd
    (its end), both in one ``select``."""

    MASK = 0x100 | 0x80  # IN_CREATE | IN_MOVED_TO

    def __init__(self, root: Path):
        import ctypes

        self.root, self._libc = root, ctypes.CDLL(None, use_errno=True)
        self.fd = self._libc.inotify_init1(os.O_CLOEXEC | os.O_NONBLOCK)
        if self.fd < 0:
            raise OSError(ctypes.get_errno(), "inotify_init1 failed")
        self._watched: set[Path] = set()

    def _watch_new_folders(self) -> None:
        for folder in [self.root, *(p for p in self.root.rglob("*") if p.is_dir())]:
            if folder not in self._watched:  # a folder removed meanwhile fails: nothing to watch
                if self._libc.inotify_add_watch(self.fd, bytes(folder), self.MASK) >= 0:
                    self._watched.add(folder)

    def wait(self, pattern: str, proc: subprocess.Popen, timeout: float) -> bool:
        """True once ``root/pattern`` exists; False if ``proc`` ended first. Every check follows an event."""
        import select

        pidfd = os.pidfd_open(proc.pid)
        try:
            deadline = time.monotonic() + timeout
            while True:
                self._watch_new_folders()  # before looking: nothing created in a new folder is missed
                if list(self.root.glob(pattern)):
                    return True
                ready, _, _ = select.select([self.fd, pidfd], [], [], max(0.0, deadline - time.monotonic()))
                if pidfd in ready or proc.poll() is not None:
                    return False
                assert ready, f"nothing matching {pattern} was created in {timeout} s"
                os.read(self.fd, 1 << 16)
        finally:
            os.close(pidfd)

    def close(self) -> None:
        os.close(self.fd)


def _signal_when_working(ws: Path, name: str, args: list[str], tmp_glob: str, signum: int):
    """Start a stage, wait for its temporary output, freeze it, send ``signum``, let it go."""
    env = {**os.environ, "DRIVESFM_PROGRESS": "0", "PYTHONPATH": str(ws)}
    top = ws / tmp_glob.split("/")[0]
    top.mkdir(exist_ok=True)  # where the stage's temporary output appears (atomic_path makes it anyway)
    watch = CreationWatch(top)
    try:
        proc = subprocess.Popen([sys.executable, "-m", f"stages.{name}", *args], cwd=ws, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        working = watch.wait(tmp_glob.split("/", 1)[1], proc, timeout=120)
    finally:
        watch.close()
    assert working, f"{name} ended before it was signalled: {proc.communicate()}"
    os.kill(proc.pid, signal.SIGSTOP)  # stopped inside its atomic output, whatever it is doing
    os.kill(proc.pid, signum)
    os.kill(proc.pid, signal.SIGCONT)
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err


@pytest.mark.parametrize("name,args,tmp_glob", [
    ("download", [], "data/.sequence.*.tmp"),
    ("match", ["baseline"], "matches/.baseline.*.tmp"),
    ("map", ["baseline"], "models/mapped/.baseline.*.tmp"),
    # once COLMAP's database exists pycolmap is imported, whose glog handler replaced ours (a C++
    # stack trace, the temporary folder left behind) until the stage runner put it back
    ("map", ["baseline"], "models/mapped/.baseline.*.tmp/**/database.db"),
])
def test_sigterm_leaves_no_temporary_output(workspace, tmp_path, name, args, tmp_glob):
    ws = bare_copy(workspace, tmp_path / "ws")
    code, err = _signal_when_working(ws, name, args, tmp_glob, signal.SIGTERM)
    assert code == 128 + signal.SIGTERM, err
    assert "terminated by SIGTERM" in err and "Traceback" not in err
    assert not temporaries(ws)
    # a SIGKILL cannot be caught: its debris is removed by the next run of the stage
    code, _ = _signal_when_working(ws, name, args, tmp_glob, signal.SIGKILL)
    assert code == -signal.SIGKILL and temporaries(ws)
    stage(ws, name, *args)
    assert not temporaries(ws)


def _report_lines(ws: Path, label: str) -> str:
    return next(ln for ln in (ws / "reports" / "report.md").read_text().splitlines()
                if ln.startswith(f"| {label} |"))


def test_no_ground_truth_and_nothing_registered_are_reported(workspace, tmp_path):
    ws = bare_copy(workspace, tmp_path / "ws")
    params = params_file(ws, "mapper.init_min_num_inliers=100000",
                         "mapper.sequential.init_relaxed_min_num_inliers=[]")
    for name in ("map", "refine_bundle", "road", "evaluate"):
        stage(ws, name, "temporal", params=params)
    m = json.loads((ws / "metrics" / "temporal.json").read_text())
    assert m["num_registered"] == 0 and m["ate_rmse_m"] is None and m["num_models"] == 0
    assert m["road_scale"] is None and m["road_scale_reason"] == "no reconstruction"
    stage(ws, "view", "temporal", params=params)  # no model: the frames and masks, and a note saying so
    frames, static = read_recording(ws / "reports" / "temporal.rrd")
    assert frames["/world/camera/image:EncodedImage:blob"].notna().sum() == TINY["num_frames"]
    assert frames["/world/camera/image/dynamic_mask:SegmentationImage:buffer"].notna().sum() == TINY["num_frames"]
    assert "/world/camera:Transform3D:translation" not in frames.columns
    assert "No model: models/refined/temporal has no model" in static["/notes:TextDocument:text"][0][0]
    (ws / "data" / "sequence" / "poses.txt").write_text("")
    for v in ("baseline", "semantic"):
        stage(ws, "evaluate", v)
        stage(ws, "view", v)  # no ground truth: the estimate in its model frame, no ground-truth path or ATE
    frames, static = read_recording(ws / "reports" / "semantic.rrd")
    m = json.loads((ws / "metrics" / "semantic.json").read_text())
    assert frames["/world/camera:Transform3D:translation"].notna().sum() == m["num_registered"] > 0
    assert "/world/path/ground_truth:LineStrips3D:strips" not in static.columns
    assert "/plots/ate:Scalars:scalars" not in frames.columns
    assert "No ground truth" in static["/notes:TextDocument:text"][0][0]
    stage(ws, "report")
    assert json.loads((ws / "metrics" / "semantic.json").read_text())["num_with_gt"] == 0
    assert "| +temporal | — |" in _report_lines(ws, "+temporal")
    assert "0/14" in _report_lines(ws, "+temporal")


def test_a_one_frame_sequence_runs_to_a_report(workspace, tmp_path):
    ws = bare_copy(workspace, tmp_path / "ws")
    params = params_file(ws, "dataset.num_frames=1", "~variants.baseline", "~variants.temporal",
                         "~variants.moving")
    for name, args in [("download", []), ("segment", []), ("extract", []), ("mask_keypoints", [])] + [
            (s, ["semantic"]) for s in ("pair", "match", "refine_keypoints", "map", "refine_bundle",
                                        "road", "evaluate")] + [("report", [])]:
        stage(ws, name, *args, params=params)
    m = json.loads((ws / "metrics" / "semantic.json").read_text())
    assert m["num_frames"] == 1 and m["num_pairs"] == 0 and m["ate_rmse_m"] is None
    assert (ws / "reports" / "figures" / "trajectories.png").stat().st_size > 1000


def test_changing_the_window_reruns_only_the_windowed_variants(workspace):
    """`dvc exp run -S temporal.k=3` re-runs the windowed variants' stages and the report.

    Checked without running the work (the road test above runs a real `dvc exp run`): the
    stages whose declared params change (`dvc status`) are the windowed pair and match
    stages and the report, and everything downstream of them (`dvc repro --dry --force-downstream`) is
    the windowed variants' chain and the report, so the exhaustive baseline is untouched."""
    sh([sys.executable, "-m", "drivesfm.params", "temporal.k=3"], workspace)
    try:
        params = yaml.safe_load((workspace / "params.yaml").read_text())
        assert params["variants"]["temporal"]["pairs"]["k"] == 3
        assert params["variants"]["baseline"]["pairs"]["k"] is None
        variants = ("temporal", "semantic", "moving")
        # segment_model reads the variants (do any use the masks?); its record is unchanged
        assert "segment_model" in set(json.loads(dvc("status", "--json", cwd=workspace).stdout))
        dvc("repro", "--single-item", "segment_model", cwd=workspace)
        changed = set(json.loads(dvc("status", "--json", cwd=workspace).stdout))
        # the report reads every variant's pairing (its table names the K)
        assert changed == {f"{s}@{v}" for s in ("pair", "match") for v in variants} | {"report"}, changed
        proc = dvc("repro", "--dry", "--force-downstream", cwd=workspace)
        ran = ran_stages(proc.stdout + proc.stderr)
        chain = ("pair", "match", "refine_keypoints", "map", "refine_bundle", "road", "evaluate", "view")
        stage_names = set(yaml.safe_load((workspace / "dvc.yaml").read_text())["stages"])
        windowed = {f"{s}@{v}" for v in variants for s in chain if s in stage_names}
        assert ran == windowed | {"report"}, ran
    finally:
        restore(workspace)
    assert "up to date" in dvc("status", cwd=workspace).stdout


def test_corrupt_image_fails_naming_the_file_without_partial_output(workspace, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws, ignore=shutil.ignore_patterns(".dvc", ".git"))
    shutil.rmtree(ws / "features")
    bad = ws / "data" / "sequence" / "images" / "000004.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    proc = sh([sys.executable, "-m", "stages.extract"], ws, check=False)
    assert proc.returncode == 2
    assert "000004.png" in proc.stderr and "cannot decode" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (ws / "features").exists() or not any((ws / "features").iterdir())
    bad.unlink()
    proc = sh([sys.executable, "-m", "stages.extract"], ws, check=False)
    assert proc.returncode == 2 and "000004.png: image file not found" in proc.stderr


def test_road_stage_writes_the_surface_and_names_a_missing_label(workspace, tmp_path):
    """With limits a 14-frame model passes, the road stage writes the orthophoto and the PLY;
    a missing label file fails with its name and leaves no road output."""
    from drivesfm import artifacts

    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws, ignore=shutil.ignore_patterns(".dvc", ".git"))
    shutil.rmtree(ws / "road")  # the stage's outputs only (conf/road stays)
    params = params_file(ws, "road.min_points=5", "road.min_frames=1", "road.min_road_points=10",
                         "road.ransac.min_inlier_ratio=0.1")
    stage(ws, "road", "semantic", params=params)
    out = ws / "road" / "semantic"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scale"] > 0 and summary["reason"] is None
    xyz, _ = artifacts.read_surface(out / "surface.ply")
    assert len(xyz) == summary["surface"]["num_cells"] > 0
    ortho = cv2.imread(str(out / "orthophoto.png"), cv2.IMREAD_UNCHANGED)
    assert ortho.shape == (summary["surface"]["height_px"], summary["surface"]["width_px"])
    assert (ortho > 0).sum() == len(xyz)
    (ws / "data" / "masks" / "labels" / "000005.png").unlink()
    shutil.rmtree(out)  # as DVC does before it runs a stage
    proc = stage(ws, "road", "semantic", params=params, check=False)
    assert proc.returncode == 2 and "000005.png: label file not found" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not any((ws / "road").iterdir())  # no half-written output


def _train_to_label_ids() -> np.ndarray:
    """Inverse of the Cityscapes label-id -> trainId map (first label id of each trainId)."""
    from drivesfm.cityscapes import LABEL_ID_TO_TRAIN_ID

    inverse = np.zeros(256, np.uint8)
    for label_id in range(34)[::-1]:
        train_id = LABEL_ID_TO_TRAIN_ID[label_id]
        if train_id != 255:
            inverse[train_id] = label_id
    return inverse


@pytest.mark.slow  # ~2 min; tests/test_kitti360.py covers the layout's reader in CI
def test_kitti360_layout_runs_end_to_end(workspace, tmp_path):
    """`dvc exp run -S dataset=kitti360 -S dataset.root=...` on a KITTI-360 folder built from synthetic frames
    (one variant: the layout is what is tested; the variants ran above)."""
    from drivesfm.sequence import Sequence

    seq = Sequence.load(workspace / "data" / "sequence")
    drive, first = "2013_05_28_drive_0000_sync", 2130
    root = tmp_path / "KITTI-360"
    img_dir = root / "data_2d_raw" / drive / "image_00" / "data_rect"
    sem_dir = root / "data_2d_semantics" / "train" / drive / "image_00" / "semantic"
    (root / "calibration").mkdir(parents=True)
    (root / "data_poses" / drive).mkdir(parents=True)
    img_dir.mkdir(parents=True)
    sem_dir.mkdir(parents=True)
    to_label_ids = _train_to_label_ids()
    pose_lines = []
    for i, name in enumerate(seq.names):
        frame = f"{first + i:010d}.png"
        shutil.copy(seq.image_path(name), img_dir / frame)
        labels = cv2.imread(str(seq.label_path(name)), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(sem_dir / frame), to_label_ids[labels])
        pose_lines.append(f"{first + i} " + " ".join(f"{v:.9f}" for v in seq.poses[name].reshape(-1)))
    c = seq.camera
    (root / "calibration" / "perspective.txt").write_text(
        f"P_rect_00: {c.fx} 0 {c.cx} 0 0 {c.fy} {c.cy} 0 0 0 1 0\n")
    (root / "data_poses" / drive / "cam0_to_world.txt").write_text("\n".join(pose_lines) + "\n")
    last = first + len(seq.names) - 1
    proc = sh([sys.executable, "-m", "dvc", "exp", "run", "-S", "dataset=kitti360",
               "-S", f"dataset.root={root}", "-S", f"dataset.last={last}", "-S", "segment=labels",
               "-S", "~variants.baseline", "-S", "~variants.temporal", "-S", "~variants.moving"],
              workspace)
    assert "download" in ran_stages(proc.stdout + proc.stderr)
    data = json.loads((workspace / "data" / "sequence" / "summary.json").read_text())
    assert data["dataset"] == "kitti360" and data["num_frames"] == len(seq.names)
    m = json.loads((workspace / "metrics" / "semantic.json").read_text())
    assert m["num_frames"] == len(seq.names) and m["num_registered"] >= 3
    assert "Dataset: **kitti360**" in (workspace / "reports" / "report.md").read_text()


def test_own_frames_without_ground_truth_run_to_a_report(workspace, tmp_path):
    """`dvc exp run -S dataset=images` on a folder of frames (with per-pixel labels, no poses): every
    stage runs and the report shows what needs no ground truth; then, without a camera height, the
    same in model units (stages by hand in a bare copy)."""
    from drivesfm.sequence import Sequence, read_poses

    seq = Sequence.load(workspace / "data" / "sequence")
    frames, labels = tmp_path / "frames", tmp_path / "labels"
    frames.mkdir()
    labels.mkdir()
    for i, name in enumerate(seq.names):
        shutil.copy(seq.image_path(name), frames / f"cam_{i:03d}.png")
        shutil.copy(seq.label_path(name), labels / f"cam_{i:03d}.png")
    c = seq.camera
    try:
        proc = sh([sys.executable, "-m", "dvc", "exp", "run", "-S", "dataset=images",
                   "-S", f"dataset.path={frames}", "-S", f"dataset.labels={labels}",
                   "-S", f"dataset.camera.intrinsics=[{c.fx},{c.fy},{c.cx},{c.cy}]",
                   "-S", "dataset.camera_height=1.6", "-S", "segment=labels",
                   "-S", "~variants.baseline", "-S", "~variants.moving"], workspace)
        assert {"download", "report", "evaluate@temporal", "evaluate@semantic", "view@temporal",
                "view@semantic"} <= ran_stages(proc.stdout + proc.stderr)
        report = (workspace / "reports" / "report.md").read_text()
        assert "Dataset: **images**" in report and "(0 with ground truth)" in report
        assert "No ground truth: no ATE." in report and "| Method | ATE (m) |" not in report
        assert "| Method | Registered | Models | Reproj. error (px) | Path length | Time (min) |" in report
        assert "### The variants against each other" in report
        assert "Camera: 352x94" in report and "given (`dataset.camera.intrinsics`)" in report
        for v, label in (("temporal", "+temporal"), ("semantic", "+temporal+semantic")):
            m = json.loads((workspace / "metrics" / f"{v}.json").read_text())
            assert m["ground_truth"] is False and m["ate_rmse_m"] is None and m["num_registered"] >= 3
            units = "m" if m["road_scale"] is not None else "model units"
            assert m["path_length_units"] == units and m["path_length"] > 0
            row = next(ln for ln in report.splitlines() if ln.startswith(f"| {label} | "))
            assert f"{m['num_registered']}/{len(seq.names)}" in row and f"{m['path_length']:.2f} {units}" in row
            assert len(read_poses(workspace / "eval" / v / "trajectory.txt")) == m["num_registered"]
            top = (workspace / "eval" / v / "top_view.csv").read_text().splitlines()
            assert len(top) == 1 + m["num_registered"] and all(",estimate," in ln for ln in top[1:])
        cross = next(ln for ln in report.splitlines() if ln.startswith("| +temporal ("))
        assert re.fullmatch(r"\| \+temporal \((m|model units)\) \| — \| \d+\.\d{4} \|", cross), cross
        ws = bare_copy(workspace, tmp_path / "ws")
        params = params_file(ws, "dataset=images", f"dataset.path={frames}", f"dataset.labels={labels}",
                             f"dataset.camera.intrinsics=[{c.fx},{c.fy},{c.cx},{c.cy}]", "segment=labels",
                             "~variants.baseline", "~variants.moving")
        for v in ("temporal", "semantic"):
            for name in ("road", "evaluate"):
                stage(ws, name, v, params=params)
        stage(ws, "report", params=params)
        m = json.loads((ws / "metrics" / "temporal.json").read_text())
        assert m["road_scale"] is None and m["path_length_units"] == "model units"
        assert m["road_scale_reason"].startswith("dataset.camera_height not set: metric scale unknown")
        report = (ws / "reports" / "report.md").read_text()
        assert "camera height not known (`dataset.camera_height`: null)" in report
        assert f"- +temporal: no scale: {m['road_scale_reason']}." in report
    finally:
        restore(workspace)


@pytest.mark.slow
def test_synthetic_default_through_the_pipeline(tmp_path):
    """`dvc exp run` of +temporal+semantic on the synthetic default (150 frames): the done-when figures.

    Scale error <= 2 % against the Sim(3) scale, ATE at the road scale <= 1.3x the Sim(3) ATE, and
    the solid lane line of the straight back along street A straight in the orthophoto.
    """
    from types import SimpleNamespace

    import pycolmap
    from evo.core import geometry

    from drivesfm import artifacts
    from drivesfm.poses import camera_poses
    from drivesfm.sequence import Sequence
    from tests.test_road import LINE_Y, marking_cells, straightness

    ws = make_workspace(tmp_path / "ws", {})
    sh([sys.executable, "-m", "dvc", "exp", "run", "-S", "~variants.baseline", "-S", "~variants.temporal"], ws)
    m = json.loads((ws / "metrics" / "semantic.json").read_text())
    assert abs(m["road_scale_error_pct"]) <= 2.0
    assert m["ate_se3_road_scale_rmse_m"] <= 1.3 * m["ate_sim3_rmse_m"]
    # the orthophoto's cells in the world, through the model's Sim(3) to the ground truth
    seq = Sequence.load(ws / "data" / "sequence")
    est = camera_poses(pycolmap.Reconstruction(str(ws / "models" / "refined" / "semantic" / "sparse")))
    names = [n for n in seq.names if n in est and n in seq.poses]
    r, t, c = geometry.umeyama_alignment(np.array([est[n][:3, 3] for n in names]).T,
                                         np.array([seq.poses[n][:3, 3] for n in names]).T, True)
    summary = json.loads((ws / "road" / "semantic" / "summary.json").read_text())
    xyz, intensity = artifacts.read_surface(ws / "road" / "semantic" / "surface.ply")
    assert len(xyz) == summary["surface"]["num_cells"]
    surface = SimpleNamespace(points=lambda: xyz, intensity=intensity)  # what marking_cells reads
    xy = marking_cells(surface, lambda p: ((c * (r @ (p / m["road_scale"]).T)).T + t)[:, :2])
    line = straightness(xy)
    assert line["angle_deg"] < 1.0 and line["within"] > 0.97 and line["rms"] < 0.05
    assert abs(line["y"] - LINE_Y) < 0.2 and line["covered"] > 0.9 and line["max_gap"] <= 1.0

