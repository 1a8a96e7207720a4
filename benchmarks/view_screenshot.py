"""A screenshot of rerun's viewer on a recording (stage ``view@<variant>``), for the docs.

Usage (from the repository root, after ``dvc repro``):

    .venv/bin/python benchmarks/view_screenshot.py reports/semantic.rrd docs/view_semantic.png
        [--size 1600x900] [--width 1600]

Runs the viewer of the pinned rerun-sdk (``.venv/bin/rerun``) on the recording with
``--screenshot-to`` under a virtual X server (``xvfb-run``), rendered in software by Mesa's
Vulkan rasteriser (lavapipe): a machine without a GPU renders it too. On Debian:
``apt-get install xvfb mesa-vulkan-drivers``. The viewer opens the recording's default
blueprint at its latest time (the last frame: the whole path so far) and saves the window;
the image is then scaled to ``--width`` pixels (the viewer renders at twice its logical size).
Prints the machine, the command and its time. Without ``xvfb-run`` or a Vulkan driver it says
which is missing and exits 2.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

LAVAPIPE = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--size", default="1600x900", help="the viewer's window, logical points")
    ap.add_argument("--width", type=int, default=1600, help="width of the saved image (pixels)")
    ap.add_argument("--timeout", type=int, default=300)
    args = ap.parse_args()

    from benchmarks.machine import print_machine

    print_machine()
    rerun = Path(sys.executable).parent / "rerun"
    missing = [what for what, ok in (("xvfb-run (apt-get install xvfb)", shutil.which("xvfb-run")),
                                     ("a Vulkan driver (apt-get install mesa-vulkan-drivers)",
                                      LAVAPIPE.is_file() or Path("/usr/share/vulkan/icd.d").is_dir()),
                                     (f"{rerun} (pip install -r requirements.txt)", rerun.is_file()))
               if not ok]
    if missing:
        print("cannot render: missing " + "; ".join(missing), file=sys.stderr)
        return 2
    w, h = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "XDG_RUNTIME_DIR": tmp}
        if LAVAPIPE.is_file():
            env["VK_ICD_FILENAMES"] = str(LAVAPIPE)
        shot = Path(tmp) / "shot.png"
        cmd = ["xvfb-run", "-a", "-s", f"-screen 0 {w}x{h}x24", str(rerun), str(args.recording),
               "--renderer", "vulkan", "--hide-welcome-screen", "--screenshot-to", str(shot),
               "--window-size", args.size]
        print("$ " + " ".join(cmd))
        start = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
        took = time.perf_counter() - start
        if proc.returncode != 0 or not shot.is_file():
            print(proc.stdout[-3000:] + proc.stderr[-3000:], file=sys.stderr)
            print(f"the viewer exited {proc.returncode} without a screenshot", file=sys.stderr)
            return 1
        import cv2

        img = cv2.imread(str(shot))
        if img.shape[1] > args.width:
            img = cv2.resize(img, (args.width, round(img.shape[0] * args.width / img.shape[1])),
                             interpolation=cv2.INTER_AREA)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.out), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{args.out}: {img.shape[1]}x{img.shape[0]}, {args.out.stat().st_size / 1e3:.0f} kB; "
          f"viewer {took:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
