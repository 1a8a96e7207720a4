"""Turn DVC experiments (e.g. a queued ``temporal.k`` sweep) into a table and an ATE-vs-K plot.

``python -m drivesfm.sweep`` reads ``dvc exp show --json`` and writes
``reports/sweep.md`` and ``reports/sweep_ate_vs_k.png``. Each experiment row
gives, per variant, ATE, registered frames and time at its ``temporal.k``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

from .io import atomic_path


def experiment_records(exp_show: list[dict]) -> list[dict]:
    """Flatten ``dvc exp show --json`` into one record per (experiment, variant)."""
    records = []

    def visit(entry: dict, name: str) -> None:
        data = entry.get("data") or {}
        params = ((data.get("params") or {}).get("params.yaml") or {}).get("data") or {}
        for path, metric in (data.get("metrics") or {}).items():
            m = (metric or {}).get("data")
            if not m or "variant" not in m:
                continue
            records.append({
                "experiment": name, "rev": str(data.get("rev", entry.get("rev", "")))[:7],
                "k": (params.get("temporal") or {}).get("k"),
                "dataset": (params.get("dataset") or {}).get("name"),
                "variant": m["variant"], "label": m.get("label", m["variant"]),
                "ate_rmse_m": m.get("ate_rmse_m"), "num_registered": m.get("num_registered"),
                "num_frames": m.get("num_frames"), "num_pairs": m.get("num_pairs"),
                "time_min": m.get("time_min"),
            })

    def label(entry: dict) -> str:
        rev = str(entry.get("rev", ""))
        return entry.get("name") or (rev if rev == "workspace" else rev[:7])

    for commit in exp_show:
        visit(commit, label(commit))
        for exp in commit.get("experiments") or []:
            for rev in exp.get("revs") or []:
                visit(rev, label(rev))
    return records


def sweep_table(records: list[dict]) -> pd.DataFrame:
    df = pd.DataFrame(records)
    if df.empty:
        return df
    df["registered"] = df["num_registered"].astype(str) + "/" + df["num_frames"].astype(str)
    df = df.drop_duplicates(subset=["experiment", "variant"])
    return df.sort_values(["variant", "k", "experiment"], na_position="first")


def write_sweep(records: list[dict], out_dir: Path) -> tuple[Path, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .report import fmt

    df = sweep_table(records)
    if df.empty:
        raise SystemExit("no experiment metrics found: run `dvc exp run` (or a queued sweep) first")
    md_path, png_path = out_dir / "sweep.md", out_dir / "sweep_ate_vs_k.png"
    lines = ["# Temporal window sweep", "",
             "| Experiment | Dataset | Variant | K | ATE (m) | Registered | Pairs | Time (min) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in df.itertuples(index=False):
        lines.append(f"| {r.experiment} | {r.dataset} | {r.label} | {r.k if r.k is not None else '—'} | "
                     f"{fmt(r.ate_rmse_m, 4)} | {r.registered} | {r.num_pairs} | {fmt(r.time_min, 2)} |")
    lines += ["", f"![ATE vs K]({png_path.name})", ""]
    fig, ax = plt.subplots(figsize=(6, 4))
    several = df["dataset"].nunique() > 1
    for (dataset, label), group in df.dropna(subset=["k"]).groupby(["dataset", "label"], sort=False):
        group = group.dropna(subset=["ate_rmse_m"]).drop_duplicates("k").sort_values("k")
        ax.plot(group["k"], group["ate_rmse_m"], "o-", label=f"{label} ({dataset})" if several else label)
    ax.set_xlabel("temporal window K (frames)")
    ax.set_ylabel("ATE RMSE (m)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    with atomic_path(md_path) as tmp:
        tmp.write_text("\n".join(lines))
    return md_path, png_path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", help="a saved `dvc exp show --json` file (default: run it)")
    parser.add_argument("--out", default="reports", help="output folder (default: reports)")
    args = parser.parse_args(argv)
    if args.input:
        exp_show = json.loads(Path(args.input).read_text())
    else:
        proc = subprocess.run(["dvc", "exp", "show", "--json"], capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"error: `dvc exp show --json` failed: {proc.stderr.strip()}")
        exp_show = json.loads(proc.stdout)
    md, png = write_sweep(experiment_records(exp_show), Path(args.out))
    print(f"wrote {md} and {png}")


if __name__ == "__main__":
    main()
