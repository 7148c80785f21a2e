"""Regenerate the ANN training set from its plan and report on it.

Writes the dataset of ``workbench/data/designs/dataset_plan_<plan>.toml`` to ``workbench/data/designs/dataset/`` (``dataset.npz``
and ``manifest.json``, committed; the trajectory cache ``workbench/data/designs/dataset/.cache/`` is not), then
``reports/dataset/``: ``summary.json`` (sizes, splits, groups, power-limited share, OCP residuals
and iterations, all read from the dataset), ``summary.md`` (every number read from the JSON),
``coverage.png`` (the samples in the (v_ref, v_pv, v_out) space), ``trajectories.png`` (one optimal
trajectory per scenario kind against time) and ``duty_hist.png`` (the target duty distribution).

Run: ``python -m workbench.pipeline.steps.dataset [--plan default] [--out workbench/data/designs/dataset] [--report reports/dataset]
[--workers N]``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from workbench.core.io import atomic_savefig, atomic_write_json, atomic_write_text
from workbench.core.paths import checkout_root, designs_dir, reports_dir
from workbench.dataset.generate import generate_dataset
from workbench.dataset.plan import KINDS, SPLITS
from workbench.pipeline.steps._command import run_command

log = logging.getLogger(__name__)


def summarise(data, stats) -> dict:
    """Figures of the dataset for the report (from the arrays and the manifest only)."""
    a, man = data.arrays, data.manifest
    groups = man["groups"]
    per_group = {}
    for gi, g in enumerate(groups):
        m = a["traj_group"] == gi
        rows = np.isin(a["traj"], a["traj_id"][m])
        per_group[g] = {"trajectories": int(m.sum()), "samples": int(rows.sum()),
                        "power_limited_share": float(a["power_limited"][rows].mean()) if rows.any() else 0.0}
    res_v = a["traj_residual_v_out_V"]
    return {
        "plan": man["plan"]["name"], "seed": man["plan"]["seed"], "sha256": man["sha256"],
        "size_bytes": man["size_bytes"], "sizes": man["sizes"], "control_interval_s": man["control_interval_s"],
        "tail_ms": man["plan"]["content"]["plan"].get("tail_ms", 15.0),
        "per_group": per_group, "rejected": man["rejected"],
        "power_limited_share": float(a["power_limited"].mean()),
        "duty": {"min": float(a["duty"].min()), "max": float(a["duty"].max()), "mean": float(a["duty"].mean())},
        "ranges": {k: [float(a[k].min()), float(a[k].max())] for k in ("v_ref", "v_out", "v_pv", "e")},
        "ocp": {"residual_v_out_V_max": float(res_v.max()), "residual_v_out_V_median": float(np.median(res_v)),
                "residual_state_max": float(a["traj_residual_state"].max()),
                "iterations_median": float(np.median(a["traj_iterations"])),
                "iterations_max": int(a["traj_iterations"].max())},
        "run": stats.to_dict(), "code": man["code"],
    }


def _plots(data, folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = data.arrays
    pl = a["power_limited"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3))
    pairs = (("v_ref", "v_out"), ("v_pv", "v_out"), ("v_ref", "v_pv"))
    for ax, (xk, yk) in zip(axes, pairs):
        ax.scatter(a[xk][~pl], a[yk][~pl], s=2, alpha=0.3, label="reachable reference")
        ax.scatter(a[xk][pl], a[yk][pl], s=2, alpha=0.3, color="tab:red", label="power-limited")
        ax.set_xlabel(f"{xk} [V]")
        ax.set_ylabel(f"{yk} [V]")
        ax.grid(True, alpha=0.3)
    axes[0].plot([150, 300], [150, 300], "k--", lw=0.8)
    axes[0].legend(markerscale=6, fontsize=8)
    fig.suptitle(f"coverage: {data.n_samples} samples of {a['traj_id'].size} optimal trajectories")
    fig.tight_layout()
    atomic_savefig(fig, folder / "coverage.png", dpi=110)
    plt.close(fig)

    picks = []
    for ki in range(len(KINDS)):
        ids = a["traj_id"][a["traj_kind"] == ki]
        if ids.size:
            picks.append(int(ids[0]))
    pl_ids = a["traj_id"][a["traj_power_limited"]]
    if pl_ids.size and int(pl_ids[-1]) not in picks:
        picks.append(int(pl_ids[-1]))
    fig, axes = plt.subplots(len(picks), 2, figsize=(12, 2.2 * len(picks)), squeeze=False)
    groups = data.manifest["groups"]
    for row, tid in zip(axes, picks):
        t = data.trajectory(tid)
        ms = t["t"] * 1e3
        g = groups[int(a["traj_group"][a["traj_id"] == tid][0])]
        row[0].plot(ms, t["v_out"], label="v_out")
        row[0].step(ms, t["v_ref"], "--", where="post", label="v_ref")
        row[0].plot(ms, t["v_out_max"], ":", label="highest reachable")
        row[0].set_ylabel("V")
        row[0].set_title(f"#{tid} {g}", fontsize=9)
        row[1].step(ms, t["duty"], where="post", color="k", label="duty")
        row[1].set_ylabel("duty")
        ax2 = row[1].twinx()
        ax2.plot(ms, t["x"][:, 1], color="tab:red", lw=0.8, label="i_L1")
        ax2.plot(ms, t["x"][:, 3], color="tab:green", lw=0.8, label="i_L2")
        ax2.set_ylabel("A")
        for ax in (row[0], row[1]):
            ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, 1].legend(fontsize=7, loc="upper left")
    ax2.legend(fontsize=7, loc="lower right")
    for ax in axes[-1]:
        ax.set_xlabel("t [ms]")
    fig.tight_layout()
    atomic_savefig(fig, folder / "trajectories.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(0.0, 0.8, 81)
    for si, s in enumerate(SPLITS):
        ax.hist(a["duty"][a["split"] == si], bins=bins, histtype="step", label=s)
    ax.set_xlabel("optimal duty [-]")
    ax.set_ylabel("samples")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(True, alpha=0.3)
    ax.set_title("distribution of the target duty per split")
    fig.tight_layout()
    atomic_savefig(fig, folder / "duty_hist.png", dpi=110)
    plt.close(fig)


def _markdown(s: dict, data_dir: str) -> str:
    sz = s["sizes"]
    lines = [
        "# The optimal-trajectory dataset (ANN training set)",
        "",
        f"Plan `{s['plan']}` (seed {s['seed']}), written to `{data_dir}` by `workbench/pipeline/steps/dataset.py`; "
        "every number below is read from `summary.json`.",
        "",
        f"- {sz['samples']} samples from {sz['trajectories']} optimal trajectories "
        f"({sz['rejected']} of {sz['scenarios']} scenarios rejected), one sample per control interval of "
        f"{s['control_interval_s'] * 1e3:.2f} ms; the last {s['tail_ms']:g} ms of each OCP horizon are dropped.",
        f"- `dataset.npz` {s['size_bytes'] / 1e6:.2f} MB, SHA-256 `{s['sha256']}`.",
        f"- {100 * s['power_limited_share']:.1f} % of the samples are power-limited (v_ref above the highest "
        "reachable output; the target there is the best reachable voltage).",
        f"- OCP checks: largest |v_out(OCP) - v_out(CVODES check)| {s['ocp']['residual_v_out_V_max']:.2e} V "
        f"(median {s['ocp']['residual_v_out_V_median']:.1e} V), largest scaled state difference "
        f"{s['ocp']['residual_state_max']:.1e}; IPOPT iterations median {s['ocp']['iterations_median']:.0f}, "
        f"max {s['ocp']['iterations_max']}.",
        f"- Target duty {s['duty']['min']:.3f}-{s['duty']['max']:.3f} (mean {s['duty']['mean']:.3f}); "
        + ", ".join(f"{k} {lo:.1f}..{hi:.1f} V" for k, (lo, hi) in s["ranges"].items()) + ".",
        "",
        "| split | trajectories | samples |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {v['trajectories']} | {v['samples']} |" for k, v in sz["per_split"].items()]
    lines += ["", "| group | trajectories | samples | power-limited |", "|---|---:|---:|---:|"]
    lines += [f"| {g} | {v['trajectories']} | {v['samples']} | {100 * v['power_limited_share']:.0f} % |"
              for g, v in s["per_group"].items()]
    if s["rejected"]:
        lines += ["", "Rejected scenarios:", ""] + [f"- #{r['scenario_id']} ({r['group']}): {r['reason']}"
                                                   for r in s["rejected"]]
    lines += ["", "![coverage](coverage.png)", "", "![trajectories](trajectories.png)", "",
              "![duty distribution](duty_hist.png)", ""]
    return "\n".join(lines)


def run(plan: str = "default", out: Path = designs_dir() / "dataset",
        report: Path = reports_dir() / "dataset", workers: int | None = None,
        scheduler: str | None = None) -> dict:
    data, stats = generate_dataset(plan, out, workers=workers, scheduler=scheduler)
    summary = summarise(data, stats)
    report.mkdir(parents=True, exist_ok=True)
    atomic_write_json(report / "summary.json", summary)
    _plots(data, report)
    try:
        shown = str(Path(out).resolve().relative_to(checkout_root() or Path.cwd()))
    except ValueError:
        shown = str(out)
    atomic_write_text(report / "summary.md", _markdown(summary, shown))
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="default")
    ap.add_argument("--out", default=designs_dir() / "dataset", type=Path)
    ap.add_argument("--report", default=reports_dir() / "dataset", type=Path)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="Dask scheduler tcp://host:port: the OCPs are solved on that cluster")
    args = ap.parse_args(argv)
    def work():
        s = run(args.plan, args.out, args.report, args.workers, args.scheduler)
        log.info("%d samples, %d trajectories, %.0f s; report in %s", s["sizes"]["samples"],
                 s["sizes"]["trajectories"], s["run"]["elapsed_s"], args.report)

    return run_command("dataset", work, log)


if __name__ == "__main__":
    raise SystemExit(main())
