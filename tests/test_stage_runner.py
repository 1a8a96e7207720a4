"""The stage runner's SIGTERM handling in the cases a real kill can hit (drivesfm.stage.run)."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_sigterm_while_a_progress_bar_is_built_gives_one_line_and_no_traceback(tmp_path):
    """A SIGTERM inside tqdm's constructor left a half-built bar whose __del__ printed a
    traceback at exit (seen under load in test_pipeline's SIGTERM test during match)."""
    (tmp_path / "params.yaml").write_text(
        subprocess.run([sys.executable, "-c", "from drivesfm.config import compose_yaml; "
                        f"print(compose_yaml(config_dir={str(REPO / 'conf')!r}), end='')"],
                       capture_output=True, text=True, check=True, cwd=REPO).stdout)
    code = textwrap.dedent("""
        import os, signal, sys
        import tqdm
        from drivesfm import stage

        build = tqdm.tqdm.__init__

        def interrupted(self, *args, **kwargs):
            os.kill(os.getpid(), signal.SIGTERM)
            build(self, *args, **kwargs)

        tqdm.tqdm.__init__ = interrupted
        stage.run(lambda params, args: tqdm.tqdm(range(3)), "demo", argv=[])
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 143, proc.stderr
    assert proc.stderr.strip().endswith("error: demo: terminated by SIGTERM; its temporary outputs were removed")
    assert "Traceback" not in proc.stderr
