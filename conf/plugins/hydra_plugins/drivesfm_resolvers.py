"""Loaded by Hydra's plugin scan when ``dvc exp run -S`` composes conf/ (``.dvc/config``:
``hydra.plugins_path = conf/plugins``): importing the package registers the resolvers
``conf/config.yaml`` uses (``${drivesfm.inputs:}``: validation and the input files,
:mod:`drivesfm.inputs`). This file defines no Hydra plugin."""
import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[3])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

import drivesfm  # noqa: E402,F401  (registers the resolvers)
