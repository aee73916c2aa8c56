"""Figures modelled on the paper's Figs. 2-6 (matplotlib, Agg backend, PNG).

Series may hold NaN (a segment's state missing from a bag, a run that stopped early) or a single
sample: NaN and Inf are gaps in the curves, a figure with nothing finite to draw is skipped with
one line on stderr, never an exception.
"""
from __future__ import annotations

import sys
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
                  scenario: str, out_dir: Path, prog: str = "soft-arm") -> list[Path]:
    """Write snapshots.png, actuation.png and tracking.png into out_dir; returns the paths
    written. A figure that cannot be drawn is left out, with one line on stderr saying why.

    time (T,) s; strain, reference, actuation (T, N+1, 6); positions (T, N+1, 3) m.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    strains, acts, seg = PAPER_FIGURE.get(scenario, (STRAIN_COMPONENTS, ACTUATION_COMPONENTS, None))
    time = np.asarray(time, dtype=float)
    strain, reference, actuation, positions = (_finite_or_nan(a) for a in (
        strain, reference, actuation, positions))
    jobs = [
        ("snapshots.png", lambda p: snapshots(time, positions, arm, p)),
        ("actuation.png", lambda p: actuation_plot(time, actuation, arm, acts, p)),
        ("tracking.png", lambda p: tracking_plot(time, strain, reference, arm, strains, seg, p)),
    ]
    written = []
    for name, draw in jobs:
        try:
            if time.size == 0 or not np.isfinite(time).all():
                raise FigureSkipped("no sample times")
            written.append(draw(out_dir / name))
        except FigureSkipped as why:
            print(f"{prog}: warning: {name} not drawn: {why}", file=sys.stderr)
        except (ValueError, RuntimeError, OverflowError) as exc:  # matplotlib's own limits
            print(f"{prog}: warning: {name} not drawn: {type(exc).__name__}: "
                  f"{' '.join(str(exc).split())}", file=sys.stderr)
        finally:
            _plt().close("all")
    return written


class FigureSkipped(Exception):
    """Nothing finite to draw; the message says what is missing."""


def _finite_or_nan(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return np.where(np.isfinite(a), a, np.nan)


def _nan_mean(a: np.ndarray, axis: int) -> np.ndarray:
    """Mean over axis ignoring NaN; NaN (no warning) where every value is NaN."""
    count = np.isfinite(a).sum(axis=axis)
    total = np.where(np.isfinite(a), a, 0.0).sum(axis=axis)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def snapshots(time, positions, arm: ArmDescription, path: Path) -> Path:
    """3-D backbone at four times (T/4, T/2, 3T/4, T) with the segment boundaries marked."""
    plt = _plt()
    full = np.nonzero(np.isfinite(positions).all(axis=(1, 2)))[0]
    if full.size == 0:
        raise FigureSkipped("no sample with the whole backbone's positions")
    # the samples nearest to T/4, T/2, 3T/4 and T that have the whole backbone (after t_0)
    later = full[full >= 1] if (full >= 1).any() else full
    T = len(time)
    picks = list(dict.fromkeys(
        int(later[np.argmin(np.abs(later - f * (T - 1)))]) for f in (0.25, 0.5, 0.75, 1.0)))
    fig = plt.figure(figsize=(3.5 * len(picks), 4))
    shown = positions[picks] * 1e3
    lo, hi = np.nanmin(shown, axis=(0, 1)), np.nanmax(shown, axis=(0, 1))
    centre, half = 0.5 * (lo + hi), 0.55 * float(np.max(hi - lo))  # one scale on every axis
    half = half if half > 0 else 1.0  # a single point: any scale
    boundaries = np.arange(0, arm.n_nodes + 1, arm.nodes_per_segment)
    for i, k in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), i + 1, projection="3d")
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
    if not np.isfinite(actuation[:, 1:]).any():
        raise FigureSkipped("no command recorded")
    plt = _plt()
    fig, axes = plt.subplots(len(components), 1, figsize=(9, 3 * len(components)), squeeze=False)
    unit = ({"f": "N", "m": "N m"} if arm.actuation_model == "active_stress"
            else {"f": "N/m", "m": "N m/m"})
    for ax, comp in zip(axes[:, 0], components):
        c = ACTUATION_COMPONENTS.index(comp)
        for k in range(1, arm.n_segments + 1):
            rows = arm.segment_nodes(k)
            ax.plot(time[1:], _nan_mean(actuation[1:, rows, c], axis=1), label=f"segment {k}")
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
    if not np.isfinite(strain[:, 1:]).any():
        raise FigureSkipped("no finite strain")
    if segment is not None and not 1 <= segment <= arm.n_segments:
        segment = None
    plt = _plt()
    fig, axes = plt.subplots(len(components), 1, figsize=(9, 3 * len(components)), squeeze=False)
    for ax, comp in zip(axes[:, 0], components):
        c = STRAIN_COMPONENTS.index(comp)
        segs = [segment] if segment is not None else range(1, arm.n_segments + 1)
        for k in segs:
            rows = arm.segment_nodes(k)
            ax.plot(time, _nan_mean(strain[:, rows, c], axis=1), label=f"segment {k}")
            ax.plot(time, _nan_mean(reference[:, rows, c], axis=1), "k--", lw=1,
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
