"""Figures modelled on the paper's Figs. 2-6 (matplotlib, Agg backend, PNG)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from arm_interface.description import ArmDescription

from .metrics import ACTUATION_COMPONENTS, STRAIN_COMPONENTS

#: per scenario: tracked strain components, the actuation components the paper plots, and the
#: segment whose strain the paper plots against the reference (None: all segments)
PAPER_FIGURE = {
    "bending": (("ux", "uy"), ("mx", "my"), 5),
    "torsion": (("uz",), ("mz",), 5),
    "shear": (("vx", "vy"), ("fx", "fy"), 4),
    "extension": (("vz",), ("fz",), None),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(time: np.ndarray, strain: np.ndarray, reference: np.ndarray,
                  actuation: np.ndarray, positions: np.ndarray, arm: ArmDescription,
                  scenario: str, out_dir: Path) -> list[Path]:
    """Write snapshots.png, actuation.png and tracking.png into out_dir; returns their paths.

    time (T,) s; strain, reference, actuation (T, N+1, 6); positions (T, N+1, 3) m.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    strains, acts, seg = PAPER_FIGURE.get(scenario, (STRAIN_COMPONENTS, ACTUATION_COMPONENTS, None))
    return [
        snapshots(time, positions, arm, out_dir / "snapshots.png"),
        actuation_plot(time, actuation, arm, acts, out_dir / "actuation.png"),
        tracking_plot(time, strain, reference, arm, strains, seg, out_dir / "tracking.png"),
    ]


def snapshots(time, positions, arm: ArmDescription, path: Path) -> Path:
    """3-D backbone at four times (T/4, T/2, 3T/4, T) with the segment boundaries marked."""
    plt = _plt()
    T = len(time)
    picks = [max(1, int(round(f * (T - 1)))) for f in (0.25, 0.5, 0.75, 1.0)]
    fig = plt.figure(figsize=(14, 4))
    shown = positions[picks] * 1e3
    lo, hi = np.nanmin(shown, axis=(0, 1)), np.nanmax(shown, axis=(0, 1))
    centre, half = 0.5 * (lo + hi), 0.55 * float(np.max(hi - lo))  # one scale on every axis
    boundaries = np.arange(0, arm.n_nodes + 1, arm.nodes_per_segment)
    for i, k in enumerate(picks):
        ax = fig.add_subplot(1, 4, i + 1, projection="3d")
        p = positions[k] * 1e3
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color="tab:blue", lw=2)
        ax.scatter(p[boundaries, 0], p[boundaries, 1], p[boundaries, 2], color="tab:red", s=12)
        ax.set_title(f"t = {time[k]:.1f} s")
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
    fig.suptitle(f"{arm.name}: backbone snapshots (red: segment boundaries)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def actuation_plot(time, actuation, arm: ArmDescription, components, path: Path) -> Path:
    """Actuator force/moment against time for every segment (mean over the segment's nodes)."""
    plt = _plt()
    fig, axes = plt.subplots(len(components), 1, figsize=(9, 3 * len(components)), squeeze=False)
    unit = {"f": "N", "m": "N m"} if arm.actuation_model == "active_stress" else {"f": "N/m", "m": "N m/m"}
    for ax, comp in zip(axes[:, 0], components):
        c = ACTUATION_COMPONENTS.index(comp)
        for k in range(1, arm.n_segments + 1):
            rows = arm.segment_nodes(k)
            ax.plot(time[1:], actuation[1:, rows, c].mean(axis=1), label=f"segment {k}")
        ax.set_ylabel(f"{comp} ({unit[comp[0]]})")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].legend(ncol=4, fontsize=7)
    fig.suptitle(f"{arm.name}: actuation ({arm.actuation_model})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def tracking_plot(time, strain, reference, arm: ArmDescription, components, segment, path) -> Path:
    """Strain of every segment's nodes against the reference of the paper's plotted segment."""
    plt = _plt()
    fig, axes = plt.subplots(len(components), 1, figsize=(9, 3 * len(components)), squeeze=False)
    for ax, comp in zip(axes[:, 0], components):
        c = STRAIN_COMPONENTS.index(comp)
        segs = [segment] if segment is not None else range(1, arm.n_segments + 1)
        for k in segs:
            rows = arm.segment_nodes(k)
            ax.plot(time, strain[:, rows, c].mean(axis=1), label=f"segment {k}")
            ax.plot(time, reference[:, rows, c].mean(axis=1), "k--", lw=1,
                    label="reference" if k == segs[0] else None)
        unit = "1/m" if comp[0] == "u" else "-"
        ax.set_ylabel(f"{comp} ({unit})")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].legend(ncol=3, fontsize=7)
    fig.suptitle(f"{arm.name}: strain vs reference (segment means)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
