"""Turn DVC experiments (e.g. a queued ``temporal.k`` sweep) into a table and an ATE-vs-K plot.

``python -m drivesfm.sweep`` reads ``dvc exp show --json`` and writes
``reports/sweep.md`` and ``reports/sweep_ate_vs_k.png``. One row per experiment
and variant, grouped by sequence (dataset, sequence or seed, frame range: runs on
different sequences are never compared in one table or one plot). Each row says

- K: the window the variant's pairs actually used (from its metrics: ``all`` for
  exhaustive pairing);
- over how many frames its ATE is (registered frames with ground truth);
- whether it registered every frame: a run that did not is flagged, and in the
  plot it is drawn as a separate marker, not on the line, because its ATE is
  over fewer frames than the others'.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

from .io import atomic_path

INCOMPLETE = "not every frame registered"


def _window(metric: dict, params: dict) -> str | int | None:
    """The pairing a variant used: ``all`` (exhaustive) or its window K."""
    method = metric.get("pairs_method")
    if method is None:  # metrics written before the pairing was recorded: the params
        pairs = ((params.get("variants") or {}).get(metric["variant"]) or {}).get("pairs") or {}
        method, k = pairs.get("method"), pairs.get("k")
    else:
        k = metric.get("window_k")
    if method == "exhaustive":
        return "all"
    return int(k) if k is not None else None


def experiment_records(exp_show: list[dict]) -> list[dict]:
    """Flatten ``dvc exp show --json`` into one record per (experiment, variant)."""
    from .datasets import describe

    records = []

    def visit(entry: dict, name: str) -> None:
        data = entry.get("data") or {}
        params = ((data.get("params") or {}).get("params.yaml") or {}).get("data") or {}
        for metric in (data.get("metrics") or {}).values():
            m = (metric or {}).get("data")
            if not m or "variant" not in m:
                continue
            records.append({
                "experiment": name, "rev": str(data.get("rev", entry.get("rev", "")))[:7],
                "sequence": describe(params.get("dataset") or {}),
                "variant": m["variant"], "label": m.get("label", m["variant"]),
                "k": _window(m, params),
                "ate_rmse_m": m.get("ate_rmse_m"), "num_evaluated": m.get("num_evaluated"),
                "num_registered": m.get("num_registered"), "num_frames": m.get("num_frames"),
                "num_pairs": m.get("num_pairs"), "time_min": m.get("time_min"),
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
    """Records as a table sorted by sequence, variant and K (``all`` last), one row per run."""
    df = pd.DataFrame(records)
    if df.empty:
        return df
    df = df.drop_duplicates(subset=["experiment", "variant"])
    df["complete"] = df["num_registered"] == df["num_frames"]
    df["k_order"] = df["k"].map(lambda k: float("inf") if k == "all" else (-1 if k is None else k))
    return df.sort_values(["sequence", "variant", "k_order", "experiment"]).reset_index(drop=True)


def _value(x, digits: int) -> str:
    from .report import fmt

    return fmt(x, digits)


def markdown(df: pd.DataFrame, png_name: str) -> list[str]:
    lines = ["# Temporal window sweep", "",
             "ATE (m) after Sim(3) alignment, over the registered frames with ground truth "
             f"(column *ATE over*). Runs marked *{INCOMPLETE}* are not comparable with the "
             "others: their ATE is over fewer frames; the plot shows them apart.", ""]
    for sequence, group in df.groupby("sequence", sort=False):
        lines += [f"## {sequence}", "",
                  "| Experiment | Variant | K | ATE (m) | ATE over (frames) | Registered | Pairs | "
                  "Time (min) | Note |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in group.itertuples(index=False):
            k = "—" if r.k is None else r.k
            lines.append(f"| {r.experiment} | {r.label} | {k} | {_value(r.ate_rmse_m, 4)} | "
                         f"{_value(r.num_evaluated, 0)} | {r.num_registered}/{r.num_frames} | "
                         f"{r.num_pairs} | {_value(r.time_min, 2)} | "
                         f"{'' if r.complete else '⚠ ' + INCOMPLETE} |")
        lines.append("")
    return lines + [f"![ATE vs K]({png_name})", ""]


def plot(df: pd.DataFrame, path: Path) -> None:
    """ATE vs K, one panel per sequence; exhaustive pairing as a horizontal line."""
    from .figures import pyplot

    plt = pyplot()
    groups = list(df.groupby("sequence", sort=False))
    fig, axs = plt.subplots(1, len(groups), figsize=(6 * len(groups), 4.2), squeeze=False)
    for ax, (sequence, group) in zip(axs[0], groups):
        for i, (label, runs) in enumerate(group.dropna(subset=["ate_rmse_m"]).groupby("label", sort=False)):
            color = f"C{i}"
            full = runs[runs["complete"]]
            windowed = full[full["k"].map(lambda k: isinstance(k, int))].sort_values("k_order")
            if len(windowed):  # every run a dot; the line through the median of each K
                line = windowed.groupby("k", sort=True)["ate_rmse_m"].median()
                ax.plot(line.index, line.values, "-", color=color, label=label)
                ax.plot(windowed["k"], windowed["ate_rmse_m"], "o", color=color)
            for j, ate in enumerate(full[full["k"] == "all"]["ate_rmse_m"]):
                ax.axhline(ate, color=color, ls="--", lw=1, label=f"{label} (all pairs)" if j == 0 else None)
            partial = runs[~runs["complete"] & runs["k"].map(lambda k: isinstance(k, int))]
            if len(partial):
                ax.plot(partial["k"], partial["ate_rmse_m"], "x", color=color, ms=9,
                        label=f"{label}: {INCOMPLETE}")
        ax.set_title(sequence, fontsize=10)
        ax.set_xlabel("temporal window K (frames)")
        ax.set_ylabel("ATE RMSE (m)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def write_sweep(records: list[dict], out_dir: Path) -> tuple[Path, Path]:
    df = sweep_table(records)
    if df.empty:
        raise SystemExit("no experiment metrics found: run `dvc exp run` (or a queued sweep) first")
    md_path, png_path = out_dir / "sweep.md", out_dir / "sweep_ate_vs_k.png"
    plot(df, png_path)
    with atomic_path(md_path) as tmp:
        tmp.write_text("\n".join(markdown(df, png_path.name)))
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
