"""A generalisation curve: success against the size of a layout perturbation, one line per arm.

LIBERO-PRO's graded suites shift object positions by a stated amount and carry it in their name
(`libero_object_temp_x0.3`: 0.3 along x); their base suite (`libero_object`) is the point at 0. The
curve reads finished evaluation folders, places each by its evaluated suite and groups them by arm
label, and writes `curve.json`, `curve.md` and `curve.png` (Wilson 95% bands).

    python -m tracepolicy.eval curve EVAL_DP_* EVAL_TRACE_* --out CURVE
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from tracepolicy.envs.libero.suites import position_shift
from tracepolicy.io import atomic_write, atomic_write_json

from .compare import load_run, save_figure
from .stats import rate_summary


def generalisation_curve(
    paths: list[str | os.PathLike], labels: list[str] | None = None
) -> dict[str, Any]:
    """Points (size, success rate, Wilson interval) per arm over one base suite and one axis."""
    runs = [load_run(p) for p in paths]
    if labels is not None and len(labels) != len(runs):
        raise ValueError(f"curve: {len(labels)} labels for {len(runs)} runs; give one per run")
    bases, axes = set(), set()
    arms: dict[str, dict[float, dict[str, Any]]] = {}
    for i, run in enumerate(runs):
        suites = list(run["summary"]["suites"])
        if len(suites) != 1:
            raise ValueError(f"{run['path']}: a curve point is one suite's run, found {suites}")
        base, axis, size = position_shift(suites[0])
        bases.add(base)
        if axis is not None:
            axes.add(axis)
        label = labels[i] if labels else (run["summary"]["run"].get("label") or run["path"])
        if size in arms.setdefault(label, {}):
            raise ValueError(
                f"{run['path']}: arm {label!r} already has a run at size {size} "
                f"({arms[label][size]['run']})"
            )
        s = run["summary"]["suites"][suites[0]]
        arms[label][size] = {
            "suite": suites[0],
            "size": size,
            "run": run["path"],
            **rate_summary(s["successes"], s["episodes"]),
        }
    if len(bases) > 1 or len(axes) > 1:
        raise ValueError(
            f"curve: the runs mix base suites {sorted(bases)} or axes {sorted(axes)}; "
            "one curve is one base suite shifted along one axis"
        )
    return {
        "base_suite": bases.pop(),
        "axis": axes.pop() if axes else None,
        "arms": {label: [pts[k] for k in sorted(pts)] for label, pts in arms.items()},
    }


def curve_markdown(curve: dict[str, Any]) -> str:
    sizes = sorted({p["size"] for pts in curve["arms"].values() for p in pts})
    lines = [
        f"# Success against the position shift along {curve['axis'] or '-'} "
        f"({curve['base_suite']} at 0)",
        "",
        "Success % [Wilson 95% CI] (successes / episodes).",
        "",
        "| arm | " + " | ".join(f"{s:g}" for s in sizes) + " |",
        "|" + " --- |" * (len(sizes) + 1),
    ]
    for label, pts in curve["arms"].items():
        by_size = {p["size"]: p for p in pts}
        cells = []
        for s in sizes:
            p = by_size.get(s)
            if p is None:
                cells.append("-")
                continue
            lo, hi = p["ci95"]
            cells.append(
                f"{100 * p['success_rate']:.1f} [{100 * lo:.0f}, {100 * hi:.0f}] "
                f"({p['successes']}/{p['episodes']})"
            )
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def curve_plot(curve: dict[str, Any], path: str | os.PathLike) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, pts in curve["arms"].items():
        x = [p["size"] for p in pts]
        y = [100 * p["success_rate"] for p in pts]
        (line,) = ax.plot(x, y, marker="o", label=label)
        ax.fill_between(
            x,
            [100 * p["ci95"][0] for p in pts],
            [100 * p["ci95"][1] for p in pts],
            color=line.get_color(),
            alpha=0.2,
        )
    ax.set_xlabel(f"object position shift along {curve['axis'] or '-'} (LIBERO-PRO temp suites)")
    ax.set_ylabel("success % (Wilson 95% band)")
    ax.set_ylim(0, 105)
    ax.set_title(curve["base_suite"])
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def write_curve(
    paths: list[str | os.PathLike], out_dir: str | os.PathLike, labels: list[str] | None = None
) -> dict[str, Any]:
    out = Path(out_dir)
    curve = generalisation_curve(paths, labels)
    atomic_write_json(out / "curve.json", curve)
    atomic_write(out / "curve.md", curve_markdown(curve))
    curve_plot(curve, out / "curve.png")
    return curve
