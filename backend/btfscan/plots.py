"""Figures of an evaluation: SSIM against n per strategy (the paper's Figure 6) and the sample placement
along the path (its Figure 7), each as a PNG (matplotlib) and an interactive HTML page (plotly).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import plotly.graph_objects as go

COLOURS = {"adaptive": "#d62728", "paper": "#1f77b4", "uniform": "#7f7f7f"}


def _colour(name: str) -> str:
    return COLOURS.get(name, "#2ca02c")


def write_curves(
    out: Path, title: str, curves: Mapping[str, Sequence[tuple[int, float]]], metric: str = "SSIM"
) -> list[Path]:
    """SSIM (or another score) against the number of samples, one line per strategy."""
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for name, points in curves.items():
        ns, values = zip(*points, strict=True)
        ax.plot(ns, values, marker="o", markersize=3, label=name, color=_colour(name))
    ax.set_xlabel("number of samples n")
    ax.set_ylabel(metric)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    png = out.with_suffix(".png")
    fig.savefig(png)
    plt.close(fig)
    page = go.Figure()
    for name, points in curves.items():
        ns, values = zip(*points, strict=True)
        page.add_trace(go.Scatter(x=ns, y=values, mode="lines+markers", name=name, line={"color": _colour(name)}))
    page.update_layout(title=title, xaxis_title="number of samples n", yaxis_title=metric)
    html = out.with_suffix(".html")
    page.write_html(html, include_plotlyjs=True, full_html=True)
    return [png, html]


def write_placement(
    out: Path, title: str, luminance: Mapping[float, float], chosen: Mapping[str, Sequence[float]]
) -> list[Path]:
    """Mean luminance along t with each strategy's samples marked by their acquisition order."""
    ts = sorted(luminance)
    ys = [luminance[t] for t in ts]
    rows = len(chosen)
    fig, axes = plt.subplots(rows, 1, figsize=(8, 2.6 * rows), dpi=110, sharex=True, squeeze=False)
    for ax, (name, order) in zip(axes[:, 0], chosen.items(), strict=True):
        ax.plot(ts, ys, color="black", linewidth=1)
        sy = [luminance[t] for t in order]
        ax.scatter(order, sy, color=_colour(name), s=18, zorder=3)
        for i, (t, y) in enumerate(zip(order, sy, strict=True)):
            ax.annotate(str(i + 1), (t, y), textcoords="offset points", xytext=(0, 5), fontsize=6, ha="center")
        ax.set_ylabel("mean luminance")
        ax.set_title(f"{name}: {len(order)} samples", fontsize=9)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("view angle t (degrees); light at t + offset")
    fig.suptitle(title)
    fig.tight_layout()
    png = out.with_suffix(".png")
    fig.savefig(png)
    plt.close(fig)
    page = go.Figure()
    page.add_trace(go.Scatter(x=ts, y=ys, mode="lines", name="mean luminance", line={"color": "black"}))
    for name, order in chosen.items():
        page.add_trace(
            go.Scatter(
                x=list(order),
                y=[luminance[t] for t in order],
                mode="markers+text",
                text=[str(i + 1) for i in range(len(order))],
                textposition="top center",
                name=name,
                marker={"color": _colour(name)},
            )
        )
    page.update_layout(title=title, xaxis_title="view angle t (degrees)", yaxis_title="mean luminance")
    html = out.with_suffix(".html")
    page.write_html(html, include_plotlyjs=True, full_html=True)
    return [png, html]
