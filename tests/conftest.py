"""Shared test fixtures: paths to the optional real data in ../shared, quiet progress bars."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO / ".." / "shared"
KITTI_ODOMETRY = SHARED / "data" / "kitti_odometry"

os.environ.setdefault("DRIVESFM_PROGRESS", "0")

needs_kitti_odometry = pytest.mark.skipif(
    not (KITTI_ODOMETRY / "sequences" / "06" / "image_0" / "000050.png").is_file(),
    reason="real KITTI odometry sample not available (../shared/data/kitti_odometry)")
