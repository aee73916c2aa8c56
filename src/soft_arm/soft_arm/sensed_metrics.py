"""Tracking metrics of what a driver sensed: NRMSE per sensed channel (sparse sensing, gaps).

A channel (segment k, nodes first..last; docs/hardware_driver.md section 2) measures the mean
strain over its nodes; a point channel is one node. It is scored against the reference averaged
over the same nodes, which is the quantity the segment's controller tracks (segment_controller.
estimation: the error of a channel is the mean over its span of xbar - y). Per component and
channel: NRMSE = RMSE over the samples the channel has / (max - min of its reference over those
samples), in %; a component's figure is the mean over the channels whose reference range is
non-zero. That is soft_arm.metrics.nrmse with channels in place of nodes: under full sensing
without gaps (every channel a point, every sample present) the numbers are the same.

A gap (a sample the sensor lost) or a lost state leaves that sample of the channel out: nothing
is interpolated, and how many samples each channel was scored on is part of the result.
Imports no ROS.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import RANGE_FLOOR, STRAIN_COMPONENTS

#: a sensed channel: (segment, first node, last node)
Channel = tuple[int, int, int]


def channel_label(channel: Channel) -> str:
    """``"j"`` for a point channel, ``"first-last"`` for a mean (the wire name's stem)."""
    _, first, last = channel
    return str(first) if first == last else f"{first}-{last}"


def channel_reference(reference: np.ndarray, channels) -> np.ndarray:
    """(T, C, 6) the node reference (T, N+1, 6) averaged over each channel's nodes first..last
    (1, rad/m); NaN where any of those nodes has no reference."""
    reference = np.asarray(reference, dtype=float)
    out = np.empty((reference.shape[0], len(channels), 6))
    for c, (_, first, last) in enumerate(channels):
        out[:, c] = reference[:, first:last + 1].mean(axis=1)
    return out


def spread_over_nodes(values: np.ndarray, channels, n_nodes: int) -> np.ndarray:
    """(T, N+1, 6) with each channel's value (T, C, 6) at every node it spans, NaN at nodes no
    channel spans. For figures only (a segment's node mean then equals the mean of what was
    sensed over the nodes it covers); never scored."""
    out = np.full((values.shape[0], n_nodes + 1, 6), np.nan)
    for c, (_, first, last) in enumerate(channels):
        out[:, first:last + 1] = values[:, c, None]
    return out


@dataclass(frozen=True)
class ChannelNrmse:
    """NRMSE of one strain component over the sensed channels."""

    component: str
    mean_percent: float  #: mean over channels with a non-zero reference range, %
    per_channel_percent: dict[str, float]  #: channel label -> NRMSE %, varying channels only


def channel_nrmse(measured: np.ndarray, reference: np.ndarray, labels) -> dict[str, ChannelNrmse]:
    """NRMSE of every component whose channel reference varies, over each channel's samples.

    measured, reference: (T, C, 6), NaN where a channel has no sample; labels: (C,) names.
    Returns {component: ChannelNrmse} for the components with a channel of non-zero range.
    """
    ok = np.isfinite(measured) & np.isfinite(reference)
    n = ok.sum(axis=0)  # (C, 6)
    err2 = np.where(ok, measured - reference, 0.0) ** 2
    rmse = np.sqrt(err2.sum(axis=0) / np.maximum(n, 1))
    hi = np.where(ok, reference, -np.inf).max(axis=0, initial=-np.inf)
    lo = np.where(ok, reference, np.inf).min(axis=0, initial=np.inf)
    span = np.where(n > 0, hi - lo, 0.0)
    out: dict[str, ChannelNrmse] = {}
    for c, name in enumerate(STRAIN_COMPONENTS):
        varying = span[:, c] > RANGE_FLOOR
        if not varying.any():
            continue
        per = 100.0 * rmse[varying, c] / span[varying, c]
        out[name] = ChannelNrmse(name, float(per.mean()), {
            str(label): float(v) for label, v in zip(np.asarray(labels)[varying], per)})
    return out


def channel_off_axis_rms(measured: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """RMS error (1, 1/m) of every component the channel reference holds constant (range
    <= 1e-12 max(1, max |reference|), as soft_arm.shape.off_axis_rms), over every sample any
    channel has."""
    out = {}
    for c, name in enumerate(STRAIN_COMPONENTS):
        ok = np.isfinite(measured[..., c]) & np.isfinite(reference[..., c])
        if not ok.any():
            continue
        r, x = reference[..., c][ok], measured[..., c][ok]
        if np.ptp(r) <= 1e-12 * max(1.0, float(np.abs(r).max())):
            out[name] = float(np.sqrt(np.mean((x - r) ** 2)))
    return out


def sensed_metrics(time: np.ndarray, measured: np.ndarray, reference: np.ndarray, channels,
                   settling_time: float, dt: float) -> dict:
    """The tracking metrics of the sensed channels of one run.

    time (T,) s, time[0] = t_0 the initial condition (never scored); measured, reference
    (T, C, 6) per channel (NaN: no sample); channels (C,) (segment, first, last); settling_time
    s skipped by the scored metrics; dt s (the tolerance of the settling boundary, as
    soft_arm.metrics.scored_metrics). Returns nrmse_percent (after settling_time),
    nrmse_percent_whole_run, nrmse_percent_per_channel, nrmse_percent_per_segment (after
    settling), off_axis_rms (after settling) and scored_samples_per_channel.
    """
    time = np.asarray(time, dtype=float)
    scored = np.flatnonzero(time[1:] >= time[0] + settling_time - 1e-9 * dt) + 1
    if scored.size == 0:
        raise ValueError(f"no samples after the settling time {settling_time} s (the run ends "
                         f"at {time[-1]} s)")
    x, ref = measured[scored], reference[scored]
    if not (np.isfinite(x) & np.isfinite(ref)).any():
        raise ValueError(f"no sensed sample after the settling time {settling_time} s")
    labels = [channel_label(c) for c in channels]
    per = channel_nrmse(x, ref, labels)
    whole = channel_nrmse(measured[1:], reference[1:], labels)
    segments = np.array([k for k, _, _ in channels])
    by_segment = {}
    for k in sorted(set(segments.tolist())):
        sel = segments == k
        by_segment[str(k)] = {c: v.mean_percent for c, v in channel_nrmse(
            x[:, sel], ref[:, sel], np.asarray(labels)[sel]).items()}
    have = (np.isfinite(x) & np.isfinite(ref)).all(axis=2).sum(axis=0)
    return {
        "nrmse_percent": {c: v.mean_percent for c, v in per.items()},
        "nrmse_percent_whole_run": {c: v.mean_percent for c, v in whole.items()},
        "nrmse_percent_per_channel": {c: v.per_channel_percent for c, v in per.items()},
        "nrmse_percent_per_segment": by_segment,
        "off_axis_rms": channel_off_axis_rms(x, ref),
        "scored_samples_per_channel": {label: int(n) for label, n in zip(labels, have)},
    }
