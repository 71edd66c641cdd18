"""Figures of thesis Chapter 5 (Figures 5.4-5.20), drawn from formation responses.

Every function takes the python-control ``TimeResponseData`` of a formation
run (:func:`formation_blocks.run.run_formation`), reads its named
outputs with :func:`formation_blocks.metrics.signal` and returns a
:class:`matplotlib.figure.Figure` (no pyplot: safe in scripts, tests and
worker processes). Nothing here computes a model equation: the curves are the
model's own outputs, the performance integrals come from
:mod:`formation_blocks.metrics`, the frame orientation of the 3-D snapshots from
:func:`formation_blocks.core.rotations.rotation_matrix` and the true maximum
distances from :func:`formation_blocks.blocks.consensus.true_max_distance`.

Each figure has a title naming the thesis figure, axis labels with units and a
legend. :func:`save_figure` writes one at the resolution the study uses.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from formation_blocks.blocks.consensus import true_max_distance
from formation_blocks.blocks.graph import CommunicationGraph
from formation_blocks.core.rotations import rotation_matrix
from formation_blocks.metrics import (
    formation_performance,
    limit_violation,
    signal,
    vehicle_count,
)
from formation_blocks.viz.animation import vehicle_colors
from formation_blocks.viz.style import SLIDE_DPI, as_slide

__all__ = [
    "plain_text",
    "DPI",
    "AXES",
    "ROTATION_START",
    "save_figure",
    "vehicle_count",
    "world_offsets",
    "graph_figure",
    "reference_state_figure",
    "consensus_alpha_figure",
    "consensus_performance_figure",
    "max_distance_figure",
    "snapshot_figure",
    "required_acceleration_figure",
    "controlled_reference_figure",
    "correction_figure",
    "total_performance_figure",
    "vehicle_performance_figure",
]

DPI = 120
"""Resolution of the written PNGs [dots per inch]."""

AXES = ("x", "y", "z")
"""World axes, in the order of the vector signals ``r{i}[k]``, ``a_max1[k]`` ..."""

_TRANSLATION = ("x_c", "y_c", "z_c")
"""Mathtext symbols of the translation components of xi (4.2)."""
_ROTATION = (r"\alpha", r"\beta", r"\gamma")
"""Mathtext symbols of the rotational components of xi (4.2)."""
_TRANSLATION_RATE = (r"\dot{x}_c", r"\dot{y}_c", r"\dot{z}_c")
_ROTATION_RATE = (r"\dot{\alpha}", r"\dot{\beta}", r"\dot{\gamma}")

ROTATION_START = 4.0
"""When the thesis trajectory starts turning the frame, (5.8) [s]."""


def plain_text(text) -> str:
    """``text`` with every ``$`` escaped, so matplotlib never parses it as mathtext.

    For user text in titles and labels (a scenario's ``run.name``):
    ``bad $\\undefinedmacro{$ name`` is drawn as written instead of raising
    ``ParseFatalException`` after the simulation.
    """
    return str(text).replace("$", r"\$")


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = DPI, slide: bool = False) -> None:
    """Write ``fig`` as a PNG at ``dpi``; ``slide``: 16:9 at 200 dpi (``as_slide``)."""
    if slide:
        as_slide(fig)
        with mpl.rc_context({"savefig.bbox": "standard"}):  # the exact 16:9 canvas
            fig.savefig(path, dpi=SLIDE_DPI)
        return
    fig.savefig(path, dpi=dpi)


def write_png(fig: Figure, path: str | os.PathLike, dpi: int = DPI) -> None:
    """Write ``fig`` as ``savefig(path, dpi=dpi)`` would, its pixels unchanged, cheaper.

    The figure is drawn once by Agg (its layout engine run, as ``savefig`` does) and
    written by PIL: opaque figures as RGB, a quarter less to compress, at zlib level
    3; the files are about as large as ``savefig``'s RGBA at level 6. A figure with
    any transparent pixel is written as RGBA. The PNG carries the resolution and
    matplotlib's Software tag, as ``savefig``'s. The figure is left at ``dpi``.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (any canvas; it is drawn on an Agg canvas).
    path : str or path-like
        The PNG to write.
    dpi : int
        Dots per inch of the image.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image, PngImagePlugin

    fig.set_dpi(dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    opaque = bool((rgba[..., 3] == 255).all())
    image = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if opaque else rgba)
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"Matplotlib version{mpl.__version__}, https://matplotlib.org/")
    image.save(path, format="png", compress_level=3, dpi=(dpi, dpi), pnginfo=info)


def world_offsets(response) -> np.ndarray:
    """Desired world-frame offsets p_i = r_i^d - xi_i[0:3] (ERRATA C5), shape (n, 3, N).

    By (4.5) ``rd_i = xi_i[0:3] + W_R_R(delta_i) r_rel,i``: the difference of
    two model outputs is the offset the max-distance consensus spreads.
    """
    n = vehicle_count(response)
    return np.stack(
        [
            signal(response, f"rd{i}", 3) - signal(response, f"xi{i}", 6)[:3]
            for i in range(1, n + 1)
        ]
    )


def _mark_rotation(ax, duration: float, label: bool = False) -> None:
    if ROTATION_START < duration:
        ax.axvline(
            ROTATION_START,
            color="grey",
            ls=":",
            lw=1,
            label="rotation starts (t = 4 s)" if label else None,
        )


def _hops(h) -> str:
    """'1 hop' or '3 hops'."""
    h = int(h)
    return f"{h} hop" if h == 1 else f"{h} hops"


# --------------------------------------------------------------------------- 5.4, 5.5


def graph_figure(graph: CommunicationGraph) -> Figure:
    """Figure 5.4: the communication tree with the virtual leader (ERRATA C8)."""
    fig = Figure(figsize=(6.5, 5.2), layout="constrained")
    ax = fig.subplots()
    hops = graph.hops_from_leader()
    graph.plot(
        ax,
        title="edges " + ", ".join(f"{i}-{j}" for i, j in graph.edges)
        + "; VL -> " + ", ".join(str(k) for k in graph.leaders)
        + "\nrows: hop distance from the VL (vehicle " + str(int(np.argmax(hops)) + 1)
        + f" is {int(hops.max())} hops away)",
    )  # fmt: skip
    fig.suptitle("Figure 5.4: communication graph G (spanning tree) with virtual leader VL")
    return fig


def reference_state_figure(response) -> Figure:
    """Figure 5.5: the reference state xi^r over time, positions and Euler angles."""
    t = np.asarray(response.time)
    xi_r = signal(response, "xi_r", 6)
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    for k in range(3):
        top.plot(t, xi_r[k], lw=1.8, label=f"${_TRANSLATION[k]}^r$")
        bottom.plot(t, xi_r[3 + k], lw=1.8, label=f"${_ROTATION[k]}^r$")
    bottom.axhline(np.pi / 2, color="k", lw=0.8, ls=":", label=r"$\pi/2$ (90°)")
    top.set_ylabel("position [m]")
    top.set_title("origin of the reference frame")
    bottom.set_ylabel("Euler angle [rad]")
    bottom.set_title("orientation of the reference frame (W R_R = Rz(γ) Ry(β) Rx(α))")
    bottom.set_xlabel("time t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left")
    fig.suptitle(r"Figure 5.5: evolution of the reference state $\xi^r$, trajectory (5.5)-(5.10)")
    return fig


# --------------------------------------------------------------------------- 5.6-5.8


def consensus_alpha_figure(response, graph: CommunicationGraph, links: str) -> Figure:
    """Figure 5.6: alpha_i of every vehicle's xi_i against alpha^r, and the error."""
    t = np.asarray(response.time)
    n = vehicle_count(response)
    hops = graph.hops_from_leader()
    colours = vehicle_colors(n)
    alpha_r = signal(response, "xi_r[3]")
    fig = Figure(figsize=(9, 7), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(1, 1))
    top.plot(t, alpha_r, "k", lw=3, alpha=0.35, label=r"$\alpha^r$ (reference)")
    for i in range(1, n + 1):
        alpha_i = signal(response, f"xi{i}[3]")
        label = rf"$\alpha_{{{i}}}$ (vehicle {i}, {_hops(hops[i - 1])})"
        top.plot(t, alpha_i, color=colours[i - 1], lw=1.2, label=label)
        bottom.plot(t, alpha_r - alpha_i, color=colours[i - 1], lw=1.2, label=f"vehicle {i}")
    top.set_ylabel(r"$\alpha$ [rad]")
    top.set_title(r"$\alpha_i$ of each vehicle's information state $\xi_i$")
    bottom.set_ylabel(r"$\alpha^r - \alpha_i$ [rad]")
    bottom.set_title("consensus error (Section 5.3: largest for the vehicle farthest from the VL)")
    bottom.set_xlabel("time t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    top.legend(loc="upper left", fontsize=8)
    bottom.legend(loc="upper right", fontsize=8, ncol=2)
    fig.suptitle(
        rf"Figure 5.6: consensus on $\alpha_i$ of $\xi_i$ ({links} links, no correction, "
        rf"$\xi^r_{{contr}} = \xi^r$)"
    )
    return fig


def consensus_performance_figure(
    j_alpha: Sequence[float],
    graph: CommunicationGraph,
    links: str,
    j_alpha_ideal: Sequence[float] | None = None,
) -> Figure:
    """Figure 5.7: J_alpha (5.11, ERRATA E8) per vehicle, annotated with its hop distance."""
    hops = graph.hops_from_leader()
    n = len(j_alpha)
    vehicles = np.arange(1, n + 1)
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax = fig.subplots()
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    top_hop = max(int(hops.max()), 2)
    colours = [cmap((h - 1) / (top_hop - 1) * 0.85) for h in hops]
    bars = ax.bar(vehicles, j_alpha, color=colours, edgecolor="k", lw=0.6)
    for bar, h, value in zip(bars, hops, j_alpha, strict=True):
        ax.annotate(
            f"{value:.3f}\n{_hops(h)} from VL",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            xytext=(0, 3),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=8,
        )
    for h in sorted(set(int(v) for v in hops)):
        ax.bar([np.nan], [np.nan], color=cmap((h - 1) / (top_hop - 1) * 0.85), edgecolor="k",
               lw=0.6, label=f"{_hops(h)} from the VL")  # fmt: skip
    if j_alpha_ideal is not None:
        ax.plot([], [], " ", label=f"ideal links: J_α ≤ {max(j_alpha_ideal):.1e} rad·s for all")
    ax.set_xticks(vehicles, [f"vehicle {i}" for i in vehicles])
    ax.set_ylabel(r"$J_\alpha = \int_0^{t_{end}} |\alpha^r - \alpha_i|\,dt$ [rad s]")
    ax.set_ylim(0, 1.25 * max(max(j_alpha), 1e-12))
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"Figure 5.7: performance of the consensus on α_i ({links} links), (5.11)")
    return fig


def max_distance_figure(
    runs: Sequence[tuple[str, object, np.ndarray]],
    vehicle: int,
) -> Figure:
    """Figure 5.8: vehicle ``vehicle``'s estimate zeta_i against the true zeta^r.

    Parameters
    ----------
    runs : sequence of (label, response, zeta_i)
        One column per run: its name, its response (for the time axis and the
        true zeta^r from the world-frame offsets, ERRATA C5) and the vehicle's
        estimate, shape (6, N).
    vehicle : int
        Vehicle number, for the labels.
    """
    fig = Figure(figsize=(5.6 * len(runs), 8.4), layout="constrained")
    axes = np.atleast_2d(fig.subplots(3, len(runs), sharex=True, squeeze=False))
    for col, (label, response, zeta_i) in enumerate(runs):
        t = np.asarray(response.time)
        zeta_true = true_max_distance(world_offsets(response))
        err = np.abs(zeta_i - zeta_true)
        settled = t >= min(0.1, t[-1])
        for k in range(3):
            ax = axes[k, col]
            ax.plot(t, zeta_true[k], color="C0", lw=3.5, alpha=0.35)
            ax.plot(t, zeta_i[k], color="C0", ls="--", lw=1.3)
            ax.plot(t, zeta_true[3 + k], color="C1", lw=3.5, alpha=0.35)
            ax.plot(t, zeta_i[3 + k], color="C1", ls="--", lw=1.3)
            ax.set_ylabel(f"{AXES[k]} offset [m]")
            ax.grid(alpha=0.3)
            pair = err[[k, 3 + k]]
            ax.set_title(
                rf"{AXES[k]}: max $|\zeta_{{{vehicle}}} - \zeta^r|$ = {pair.max():.2g} m"
                f" ({pair[:, settled].max():.2g} m after {t[settled][0]:.2g} s)",
                fontsize=9,
            )
        axes[0, col].set_title(label + "\n" + axes[0, col].get_title(), fontsize=10)
        axes[-1, col].set_xlabel("time t [s]")
    handles = [
        Line2D([], [], color="C0", lw=3.5, alpha=0.35),
        Line2D([], [], color="C0", ls="--", lw=1.3),
        Line2D([], [], color="C1", lw=3.5, alpha=0.35),
        Line2D([], [], color="C1", ls="--", lw=1.3),
    ]
    labels = [
        r"true $\zeta^r_{1..3} = \max_i p_i$",
        rf"estimate $\zeta_{{{vehicle},1..3}}$ of vehicle {vehicle}",
        r"true $\zeta^r_{4..6} = \min_i p_i$",
        rf"estimate $\zeta_{{{vehicle},4..6}}$ of vehicle {vehicle}",
    ]
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=9)
    fig.suptitle(
        rf"Figure 5.8: maximum-distance estimate $\zeta_{{{vehicle}}}$ of vehicle {vehicle} "
        r"and true values $\zeta^r$ (world-frame offsets $p_i$, ERRATA C5)"
    )
    return fig


# --------------------------------------------------------------------------- 5.9, 5.12

_CUBE_EDGES = [
    (0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)
]  # fmt: skip
_CUBE_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) / 2


def _snapshot(ax, response, k: int, side: float, shape_range: float) -> dict:
    """Draw one instant; return what it shows (errors) for the caller."""
    n = vehicle_count(response)
    xi_c = signal(response, "xi_c", 6)
    origin, delta = xi_c[:3, k], xi_c[3:, k]
    R = rotation_matrix(delta)  # W R_R, ERRATA E1
    desired = np.array([signal(response, f"rd{i}", 3)[:, k] for i in range(1, n + 1)])
    actual = np.array([signal(response, f"r{i}", 3)[:, k] for i in range(1, n + 1)])
    corners = origin + (R @ (side * _CUBE_CORNERS).T).T
    pts = np.vstack([desired, actual, corners, origin])
    centre = (pts.max(axis=0) + pts.min(axis=0)) / 2
    half = max((pts.max(axis=0) - pts.min(axis=0)).max() / 2 + 0.6, shape_range / 2 + 0.6)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))

    ax.plot(*xi_c[:3, : k + 1], color="k", ls="--", lw=1.0, axlim_clip=True,
            label="frame origin: trajectory so far")  # fmt: skip
    ax.add_collection3d(
        Line3DCollection([corners[list(e)] for e in _CUBE_EDGES], colors="0.45", lw=1.3,
                         label=f"reference frame (cube, side {side:g} m)")
    )  # fmt: skip
    length = 0.9 * side
    for j, (colour, name) in enumerate(
        zip(("r", "g", "b"), ("$x_R$", "$y_R$", "$z_R$"), strict=True)
    ):
        ax.quiver(*origin, *(length * R[:, j]), color=colour, lw=1.8, arrow_length_ratio=0.25,
                  label=f"frame axis {name}")  # fmt: skip
    colours = vehicle_colors(n)
    for i in range(n):
        ax.plot(*[[v] for v in desired[i]], "o", color=colours[i], ms=6, mec="k", mew=0.4)
        ax.plot(*[[v] for v in actual[i]], "D", color=colours[i], ms=6, mfc="none", mew=1.4)
        ax.plot(*np.vstack([desired[i], actual[i]]).T, ":", color=colours[i], lw=0.8)
    ax.set_xlabel("x [m]", labelpad=-2)
    ax.set_ylabel("y [m]", labelpad=-2)
    ax.set_zlabel("z [m]", labelpad=-2)
    ax.tick_params(labelsize=7, pad=0)
    ax.view_init(elev=18, azim=-62)
    err = np.abs(desired - actual)
    return {
        "max_error": float(err.max()),
        "mean_distance": float(np.linalg.norm(desired - actual, axis=1).mean()),
        "alpha_contr": float(delta[0]),
        "alpha_r": float(signal(response, "xi_r[3]")[k]),
    }


def snapshot_figure(
    response,
    times: Sequence[float],
    captions: Sequence[str],
    title: str,
    side: float = 1.0,
) -> tuple[Figure, list[dict]]:
    """Figures 5.9 and 5.12: the formation in 3-D at four instants, 2x2 panels.

    Desired positions r_i^d (4.5) as dots, actual positions r_i as diamonds
    (dotted line between the two), the controlled reference frame xi_contr as
    a cube of side ``side`` with its axes (orientation W R_R, ERRATA E1), and
    the trajectory of its origin so far. Each panel has equal axis scales.

    Returns
    -------
    Figure, list of dict
        The figure and, per panel, ``time``, ``max_error`` (largest component
        of |r^d - r| [m]), ``mean_distance`` (mean ||r^d - r|| [m]) and the
        angles ``alpha_contr``, ``alpha_r`` [rad].
    """
    t = np.asarray(response.time)
    fig = Figure(figsize=(11, 10.5), layout="constrained")
    shape_span = np.ptp(world_offsets(response)[:, :, 0], axis=0).max()
    stats = []
    for p, (time, caption) in enumerate(zip(times, captions, strict=True)):
        ax = fig.add_subplot(2, 2, p + 1, projection="3d")
        k = int(np.argmin(np.abs(t - time)))
        info = _snapshot(ax, response, k, side, shape_span)
        info["time"] = float(t[k])
        stats.append(info)
        ax.set_title(
            f"{chr(ord('a') + p)}) t = {t[k]:.1f} s: {caption}\n"
            rf"$\alpha_{{contr}}$ = {info['alpha_contr']:.2f} rad ($\alpha^r$ = "
            f"{info['alpha_r']:.2f} rad), largest $|r^d_i - r_i|$ component "
            f"{info['max_error']:.2f} m",
            fontsize=9.5,
        )
    ax = fig.axes[0]
    handles, labels = ax.get_legend_handles_labels()
    handles += [
        ax.plot([], [], "o", color="0.6", mec="k", mew=0.4)[0],
        ax.plot([], [], "D", color="0.3", mfc="none", mew=1.4)[0],
    ]
    labels += [r"desired position $r_i^d$ (4.5)", r"actual position $r_i$"]
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=9)
    fig.suptitle(title)
    return fig, stats


# --------------------------------------------------------------------------- 5.10, 5.11, 5.13, 5.14


def required_acceleration_figure(response, point: int, title: str) -> Figure:
    """Figures 5.10/5.11/5.13/5.14: a_max{point} per world axis and the corridor.

    ``point`` 1 is d_max (4.10), 2 is d_min (4.11). The corridor
    [a_neg, a_pos] (3.65)-(3.66) is evaluated by the model at that point's
    velocity (ERRATA C6) and drawn as a shaded band between dashed lines.
    """
    t = np.asarray(response.time)
    a = signal(response, f"a_max{point}", 3)
    hi = signal(response, f"a_pos{point}", 3)
    lo = signal(response, f"a_neg{point}", 3)
    worst = limit_violation(response)["max_per_point"]["d_max" if point == 1 else "d_min"]
    fig = Figure(figsize=(9, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for k, ax in enumerate(axes):
        ax.fill_between(t, lo[k], hi[k], color="C2", alpha=0.18, lw=0,
                        label="feasible corridor")  # fmt: skip
        ax.plot(t, hi[k], "--", color="C2", lw=1.1, label=r"upper limit $a_{quadpos}$ (3.65)")
        ax.plot(t, lo[k], "--", color="C3", lw=1.1, label=r"lower limit $a_{quadneg}$ (3.66)")
        ax.plot(t, a[k], color="C0", lw=1.6,
                label=rf"required $a_{{max_{point}}}$ (4.1{point - 1})")  # fmt: skip
        out = np.maximum(np.maximum(a[k] - hi[k], lo[k] - a[k]), 0.0)
        if out.max() > 1e-6:
            ax.fill_between(t, a[k], np.clip(a[k], lo[k], hi[k]), where=out > 1e-6,
                            color="C3", alpha=0.35, lw=0, label="outside the corridor")  # fmt: skip
        ax.set_ylabel(f"{AXES[k]} acceleration [m/s²]")
        ax.set_title(f"{AXES[k]}: largest violation {out.max():.3g} m/s²", loc="right",
                     fontsize=8.5)  # fmt: skip
        ax.grid(alpha=0.3)
        _mark_rotation(ax, t[-1])
    handles, labels = axes[0].get_legend_handles_labels()
    if worst > 1e-6 and not any("outside" in label for label in labels):
        handles.append(Patch(color="C3", alpha=0.35, lw=0))
        labels.append("outside the corridor")
    fig.legend(handles, labels, loc="outside lower center", ncol=5, fontsize=8.5)
    axes[-1].set_xlabel("time t [s]")
    where = r"$d_{max}$ (largest offsets)" if point == 1 else r"$d_{min}$ (smallest offsets)"
    fig.suptitle(f"{title}\nat {where}, limits at that point's velocity (ERRATA C6); "
                 f"largest violation {worst:.3g} m/s²")  # fmt: skip
    return fig


# --------------------------------------------------------------------------- 5.15-5.17


def controlled_reference_figure(response, rotational: bool, title: str) -> Figure:
    """Figures 5.15/5.16: xi_contr against xi^r, value and rate per component."""
    t = np.asarray(response.time)
    offset = 3 if rotational else 0
    symbols = (_ROTATION, _ROTATION_RATE) if rotational else (_TRANSLATION, _TRANSLATION_RATE)
    unit, rate_unit = ("rad", "rad/s") if rotational else ("m", "m/s")
    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for k in range(3):
        for col, (prefix, u) in enumerate((("xi", unit), ("dxi", rate_unit))):
            ax = axes[k, col]
            ref = signal(response, f"{prefix}_r[{offset + k}]")
            con = signal(response, f"{prefix}_c[{offset + k}]")
            sym = symbols[col][k]
            ax.plot(t, ref, color="k", lw=2.5, alpha=0.35)
            ax.plot(t, con, color="C0", lw=1.4)
            ax.set_ylabel(rf"${sym}$ [{u}]")
            ax.grid(alpha=0.3)
            ax.set_title(f"max |difference| {np.abs(con - ref).max():.3g} {u}", loc="right",
                         fontsize=8.5)  # fmt: skip
            _floor_ylim(ax, ref, con, span=0.1)
    axes[0, 0].set_title("value", loc="left")
    axes[0, 1].set_title("rate", loc="left")
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    fig.legend(
        [Line2D([], [], color="k", lw=2.5, alpha=0.35), Line2D([], [], color="C0", lw=1.4)],
        [r"uncontrolled reference $\xi^r$ (trajectory (5.5)-(5.10))",
         r"controlled reference $\xi_{contr}$ (PD (4.16) + correction $c_a$)"],
        loc="outside lower center", ncol=2, fontsize=9,
    )  # fmt: skip
    fig.suptitle(title)
    return fig


def _floor_ylim(ax, *curves, span: float) -> None:
    """Keep at least ``span`` of y range, so rounding noise (1e-20) is not drawn as a signal."""
    lo = min(float(np.min(c)) for c in curves)
    hi = max(float(np.max(c)) for c in curves)
    if hi - lo < span:
        mid = 0.5 * (hi + lo)
        ax.set_ylim(mid - span / 2, mid + span / 2)


def correction_figure(response, title: str) -> Figure:
    """Figure 5.17: the six components of the correction c_a (4.19)."""
    t = np.asarray(response.time)
    c_a = signal(response, "c_a", 6)
    fig = Figure(figsize=(9, 6.5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    for k in range(3):
        for ax, j, sym in ((top, k, AXES[k]), (bottom, 3 + k, _ROTATION[k])):
            ax.plot(
                t,
                c_a[j],
                lw=1.4,
                label=rf"$c_{{a}}$ on $\ddot{{{sym}}}$ (max |.| {np.abs(c_a[j]).max():.3g})",
            )
    top.set_ylabel("translation [m/s²]")
    bottom.set_ylabel("rotation [rad/s²]")
    bottom.set_xlabel("time t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
        _mark_rotation(ax, t[-1])
    fig.suptitle(title)
    return fig


# --------------------------------------------------------------------------- 5.18-5.20


def total_performance_figure(responses: dict[str, object]) -> Figure:
    """Figure 5.18: J_total (5.14) of each run as bars, and its running value over time."""
    perf = {name: formation_performance(r) for name, r in responses.items()}
    fig = Figure(figsize=(11, 4.8), layout="constrained")
    left, right = fig.subplots(1, 2, width_ratios=(1, 1.6))
    names = list(perf)
    totals = [perf[k]["J_total"] for k in names]
    bars = left.bar(names, totals, color=[f"C{3 if 'without' in k else 0}" for k in names])
    for bar, value in zip(bars, totals, strict=True):
        left.annotate(
            f"{value:.1f} m s",
            (bar.get_x() + bar.get_width() / 2, value),
            xytext=(0, 3),
            textcoords="offset points",
            ha="center",
            fontsize=9,
        )
    if len(totals) == 2 and min(totals) > 0:
        left.set_title(f"ratio largest / smallest = {max(totals) / min(totals):.2f}", fontsize=10)
    left.set_ylabel(r"$J_{total}$ [m s]")
    left.set_ylim(0, 1.15 * max(totals))
    left.grid(axis="y", alpha=0.3)
    for name in names:
        r = responses[name]
        running = perf[name]["J_r_over_time"].sum(axis=0)
        right.plot(r.time, running, lw=1.8, color=f"C{3 if 'without' in name else 0}",
                   label=name)  # fmt: skip
    _mark_rotation(right, float(np.asarray(next(iter(responses.values())).time)[-1]), True)
    right.set_xlabel("time t [s]")
    right.set_ylabel(r"running $J_{total}(t) = \sum_i J_{r_i}(t)$ [m s]")
    right.grid(alpha=0.3)
    right.legend(loc="upper left")
    fig.suptitle(r"Figure 5.18: total formation performance $J_{total}$ (5.14), from t = 0.5 s")
    return fig


def vehicle_performance_figure(response, title: str) -> Figure:
    """Figures 5.19/5.20: the running J_ri (5.13) of every vehicle over time."""
    perf = formation_performance(response)
    t = np.asarray(response.time)
    running = perf["J_r_over_time"]
    colours = vehicle_colors(running.shape[0])
    fig = Figure(figsize=(9, 5.5), layout="constrained")
    ax = fig.subplots()
    for i, curve in enumerate(running):
        ax.plot(t, curve, color=colours[i], lw=1.6,
                label=rf"vehicle {i + 1}: $J_{{r_{i + 1}}}$ = {perf['J_r'][i]:.2f} m s")  # fmt: skip
    _mark_rotation(ax, t[-1], label=True)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(r"running $J_{r_i}(t) = \int_{0.5}^{t} \|r_i^d - r_i\|_1\,dt$ [m s]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=9)
    fig.suptitle(f"{title}\n" + rf"$J_{{total}}$ = {perf['J_total']:.2f} m s, from t = 0.5 s")
    return fig
