"""3-D animation of a formation run (the moving pictures behind Figures 5.9 and 5.12).

:func:`animate_formation` turns the response of
:func:`formation_blocks.run_formation` into a matplotlib animation: each
vehicle's actual position r_i (diamond) and desired position r_i^d (dot),
the line between them (the position error), a trail of the recent positions,
and the controlled reference frame xi_c as a wireframe cube with its axes
X_R, Y_R, Z_R, rotated by W_R_R = Rz(gamma) Ry(beta) Rx(alpha) (ERRATA E1).
The axis limits are fixed to cover the whole run, so the motion is seen
against a still background.

Save it as a GIF (``filename="run.gif"``, matplotlib's PillowWriter), or show
it in a notebook with :func:`to_html` (``IPython.display.HTML(to_html(anim))``).

Examples
--------
>>> import formation_blocks as fb
>>> from formation_blocks.viz.animation import animate_formation, to_html
>>> run = fb.run_formation(correction=True, duration=1.0)
>>> anim = animate_formation(run.response, max_frames=5)
>>> html = to_html(anim)

Run ``python -m formation_blocks.viz.animation [FOLDER]`` to redraw the
documentation's animations (:func:`thesis_animations`): the 12-s thesis run
with correction, ``docs/_static/formation.gif``, and without it,
``docs/_static/formation_no_correction.gif``, side by side on the site; with
an ``.mp4`` of each where ffmpeg is installed.
"""

from __future__ import annotations

import re
import sys as _sys
from pathlib import Path
from tempfile import TemporaryDirectory

import matplotlib.animation as mpl_animation
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from formation_blocks.core.rotations import rotation_matrix
from formation_blocks.metrics import signal, vehicle_count
from formation_blocks.run import THESIS_DURATION, run_formation

__all__ = [
    "animate_formation",
    "formation_frames",
    "save_animation",
    "save_frames",
    "thesis_animations",
    "THESIS_ANIMATIONS",
    "to_html",
    "vehicle_colors",
]


def vehicle_colors(n: int) -> list:
    """One colour per vehicle, the same in every figure and animation of the project.

    Up to 10 vehicles, matplotlib's own default cycle (``tab10``: C0, C1, ...);
    beyond that, ``viridis`` sampled evenly, so neighbouring vehicle numbers get
    neighbouring colours instead of a repeating cycle.

    Parameters
    ----------
    n : int
        Number of vehicles.

    Returns
    -------
    list
        ``n`` RGBA tuples, vehicle 1 first.
    """
    from matplotlib import colormaps

    if n <= 10:
        return list(colormaps["tab10"].colors[:n])
    cmap = colormaps["viridis"]
    return [cmap(k / (n - 1)) for k in range(n)]


_AXIS_COLORS = ("#c62828", "#2e7d32", "#1565c0")  # X_R, Y_R, Z_R
_FRAME_COLOR = "#37474f"

# the 12 edges of the unit cube [-1/2, 1/2]^3, as pairs of corner indices
_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_EDGES = [
    (a, b)
    for a in range(8)
    for b in range(a + 1, 8)
    if np.count_nonzero(_CORNERS[a] != _CORNERS[b]) == 1
]


def formation_frames(response, n: int | None = None, frame: str = "xi_c") -> dict:
    """The signals an animation needs, read from a formation response.

    Parameters
    ----------
    response : control.TimeResponseData or FormationRun
        A response of :func:`formation_blocks.run_formation` (or of
        ``ct.input_output_response`` of :func:`formation_blocks.formation_system`),
        with outputs ``r{i}[0..2]``, ``rd{i}[0..2]`` and ``<frame>[0..5]``.
    n : int, optional
        Number of vehicles to draw (vehicles 1..n); all by default.
    frame : str
        Name of the reference-frame signal: ``"xi_c"`` (the controlled frame,
        default), ``"xi_r"`` (the desired one), or ``""`` for none. Falls
        back to ``xi_r`` and then to no frame when the signal is missing.

    Returns
    -------
    dict
        ``time`` (T,), ``r`` and ``rd`` (n, 3, T) [m], ``frame`` (6, T) or
        None, ``frame_name``.

    Raises
    ------
    ValueError
        If the response has no vehicle outputs, or ``n`` is more than it has.
    """
    response = getattr(response, "response", response)  # a FormationRun
    available = vehicle_count(response, require=False)
    if available == 0:
        raise ValueError(
            "the response has no vehicle outputs r1[0..2], rd1[0..2]: animate the response "
            "of formation_blocks.run_formation(...) (run.response)"
        )
    if n is None:
        n = available
    if not (isinstance(n, int | np.integer) and 1 <= n <= available):
        raise ValueError(f"n = {n!r}: the response has vehicles 1..{available}")
    time = np.asarray(response.time, dtype=float)
    r = np.stack([signal(response, f"r{i}", 3) for i in range(1, n + 1)])
    rd = np.stack([signal(response, f"rd{i}", 3) for i in range(1, n + 1)])
    labels = list(response.output_labels)
    frame_values, frame_name = None, None
    for name in [frame, "xi_c", "xi_r"] if frame else []:
        if f"{name}[5]" in labels:
            frame_values, frame_name = signal(response, name, 6), name
            break
    return {"time": time, "r": r, "rd": rd, "frame": frame_values, "frame_name": frame_name}


def _cube_size(data: dict) -> float:
    """Edge of the frame's cube [m]: 40 % of the formation's initial extent, at least 0.5 m."""
    if data["frame"] is None:
        return 1.0
    offsets = data["rd"][:, :, 0] - data["frame"][:3, 0]
    extent = float(np.max(np.abs(offsets))) if offsets.size else 1.0
    return max(0.5, 0.8 * extent)


def _limits(data: dict, cube: float) -> np.ndarray:
    """Axis limits (3, 2) covering every position of the run, with a margin."""
    points = [
        data["r"].transpose(1, 0, 2).reshape(3, -1),
        data["rd"].transpose(1, 0, 2).reshape(3, -1),
    ]
    if data["frame"] is not None:
        points.append(data["frame"][:3])
    allp = np.concatenate(points, axis=1)
    lo, hi = np.nanmin(allp, axis=1), np.nanmax(allp, axis=1)
    if data["frame"] is not None:
        lo, hi = (
            np.minimum(lo, data["frame"][:3].min(axis=1) - cube),
            np.maximum(hi, data["frame"][:3].max(axis=1) + cube),
        )
    centre, half = (lo + hi) / 2, (hi - lo) / 2 + 0.5
    return np.stack([centre - half, centre + half], axis=1)


def animate_formation(
    response,
    n: int | None = None,
    filename=None,
    fps: int = 20,
    trail: float = 2.0,
    *,
    speed: float = 1.0,
    max_frames: int = 160,
    frame: str = "xi_c",
    cube_size: float | None = None,
    aspect: str = "data",
    show_errors: bool = True,
    show_path: bool = True,
    numbers: bool = True,
    title: str | None = None,
    figsize: tuple[float, float] = (6.4, 5.6),
    dpi: float = 100,
    elev: float = 18.0,
    azim: float = -58.0,
    ax=None,
) -> mpl_animation.FuncAnimation:
    """Animate a formation run in 3-D.

    Parameters
    ----------
    response : control.TimeResponseData or FormationRun
        The run: outputs ``r{i}[0..2]`` (actual), ``rd{i}[0..2]`` (desired)
        and ``xi_c[0..5]`` = (x_c, y_c, z_c, alpha, beta, gamma) of the
        reference frame.
    n : int, optional
        Draw vehicles 1..n (all by default).
    filename : str or path-like, optional
        Save the animation; ``.gif`` uses matplotlib's PillowWriter, other
        extensions (``.mp4``, ``.html``) matplotlib's default writer for them.
    fps : int
        Frames per second of playback.
    trail : float
        Length of the trails of recent actual positions [s]; 0 for none.
    speed : float
        Simulated seconds per second of playback (1: real time).
    max_frames : int
        Upper bound on the number of frames: the samples are thinned to at
        most this many, evenly spaced in time (playback then runs faster
        than ``speed``). The default keeps a 12-s run GIF near 3 MB.
    frame : str
        Reference-frame signal drawn as the cube: ``"xi_c"`` (default),
        ``"xi_r"``, or ``""`` for none.
    cube_size : float, optional
        Edge of the cube [m]; by default 0.8 times the largest initial offset
        of a desired position from the frame origin.
    aspect : {"data", "equal"}
        ``"data"``: each axis scaled to the run's extent along it (fills the
        box; lengths along different axes differ); ``"equal"``: one metre is
        the same length on all three axes (true shapes, small formations on a
        long climb).
    show_errors : bool
        Draw the segment from each desired to each actual position.
    show_path : bool
        Draw the whole path of the frame origin, faintly.
    numbers : bool
        Write each vehicle's number beside it.
    title : str, optional
        Figure title; by default names the frame signal and the vehicle count.
    figsize, dpi : optional
        Figure size [in] and resolution (also used for the GIF).
    elev, azim : float
        View angles [deg].
    ax : mpl_toolkits.mplot3d.axes3d.Axes3D, optional
        Draw into this 3-D axes (e.g. of a pyplot figure, for an interactive
        window); a new figure outside pyplot by default.

    Returns
    -------
    matplotlib.animation.FuncAnimation
        Keep a reference to it while it plays. Extra attributes:
        ``frame_times`` [s] and ``frame_indices`` (the samples shown) and
        ``draw_frame(index)`` (draws one sample, used by :func:`save_frames`).

    Raises
    ------
    ValueError
        If the response has no vehicle outputs, ``n`` is out of range, or a
        numeric option is not positive.
    """
    for name, value in (("fps", fps), ("speed", speed), ("max_frames", max_frames)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r} must be positive")
    if not (np.isfinite(trail) and trail >= 0):
        raise ValueError(f"trail = {trail!r} must be a duration >= 0 in s")
    if aspect not in ("data", "equal"):
        raise ValueError(f"aspect = {aspect!r}: choose 'data' or 'equal'")
    data = formation_frames(response, n, frame)
    time, r, rd, xi = data["time"], data["r"], data["rd"], data["frame"]
    nveh = r.shape[0]
    if time.size < 1:
        raise ValueError("the response has no samples")
    cube = float(cube_size) if cube_size is not None else _cube_size(data)

    frames = _frame_samples(time, fps, speed, max_frames)
    if ax is None:
        fig = Figure(figsize=figsize, dpi=dpi)
        ax = fig.add_axes((0.0, 0.1, 0.94, 0.83), projection="3d")
    else:
        fig = ax.figure
    limits = _limits(data, cube)
    _set_up_axes(ax, limits, aspect, elev, azim)
    symbols = {"xi_c": r"\xi^r_{contr}", "xi_r": r"\xi^r"}
    sym = symbols.get(data["frame_name"], str(data["frame_name"]))
    if title is None:
        what = {"xi_c": "controlled reference frame", "xi_r": "desired reference frame"}
        title = f"Formation flight of {nveh} quadrotors"
        if data["frame_name"]:
            title += f" and the {what.get(data['frame_name'], 'frame')} ${sym}$"
    fig.suptitle(title, fontsize=11, y=0.98)

    colors = vehicle_colors(nveh)
    if xi is not None and show_path:
        ax.plot(*xi[:3], color=_FRAME_COLOR, lw=0.8, ls=":", alpha=0.7)
    cube_line = ax.plot([], [], [], color=_FRAME_COLOR, lw=1.0, alpha=0.8)[0]
    axis_lines = [ax.plot([], [], [], color=c, lw=2.0)[0] for c in _AXIS_COLORS]
    trails = [ax.plot([], [], [], color=c, lw=1.2, alpha=0.55)[0] for c in colors]
    errors = [ax.plot([], [], [], color=c, lw=0.8, ls="--")[0] for c in colors]
    desired = [ax.plot([], [], [], "o", color=c, ms=5, mec="white", mew=0.6)[0] for c in colors]
    actual = [ax.plot([], [], [], "D", color=c, ms=7, mec="black", mew=0.7)[0] for c in colors]
    lift = np.array([0.0, 0.0, 0.035 * np.ptp(limits[2])])  # number tags sit above the diamonds
    tags = (
        [
            ax.text(*rd[i, :, 0], f" {i + 1}", color=colors[i], fontsize=8, weight="bold")
            for i in range(nveh)
        ]
        if numbers
        else []
    )
    clock = ax.text2D(
        0.03,
        0.93,
        "",
        transform=ax.transAxes,
        fontsize=10,
        family="monospace",
        bbox={"fc": "white", "ec": "#999999", "boxstyle": "round,pad=0.3"},
    )

    _legend(fig, show_errors, trail, xi is not None, sym)
    corners_nan = np.full((3, 3 * len(_EDGES)), np.nan)

    def draw(k: int):
        t = time[k]
        start = int(np.searchsorted(time, t - trail)) if trail > 0 else k
        for i in range(nveh):
            actual[i].set_data_3d(*r[i, :, k : k + 1])
            desired[i].set_data_3d(*rd[i, :, k : k + 1])
            trails[i].set_data_3d(*r[i, :, start : k + 1])
            if show_errors:
                errors[i].set_data_3d(*np.stack([rd[i, :, k], r[i, :, k]], axis=1))
            if tags:
                tags[i].set_position_3d(r[i, :, k] + lift)
        if xi is not None:
            origin = xi[:3, k]
            R = rotation_matrix(xi[3:6, k])
            corners = origin[:, None] + R @ (_CORNERS.T * cube)
            pts = corners_nan.copy()
            for e, (a, b) in enumerate(_EDGES):
                pts[:, 3 * e] = corners[:, a]
                pts[:, 3 * e + 1] = corners[:, b]
            cube_line.set_data_3d(*pts)
            for axis in range(3):
                tip = origin + R[:, axis] * cube * 0.9
                axis_lines[axis].set_data_3d(*np.stack([origin, tip], axis=1))
        clock.set_text(f"t = {t:5.2f} s")
        return [*actual, *desired, *trails, *errors, *tags, cube_line, *axis_lines, clock]

    interval = 1000.0 / fps
    anim = mpl_animation.FuncAnimation(
        fig, draw, frames=list(frames), interval=interval, blit=False, repeat=True
    )
    # for save_frames and for readers: which samples the frames show, and the drawing
    anim.frame_indices = frames
    anim.frame_times = time[frames]

    def draw_frame(k: int):
        anim._draw_was_started = True  # drawn by hand: matplotlib need not warn at deletion
        return draw(k)

    anim.draw_frame = draw_frame
    if filename is not None:
        save_animation(anim, filename, fps=fps, dpi=dpi)
    return anim


def _frame_samples(time: np.ndarray, fps: float, speed: float, max_frames: int) -> np.ndarray:
    """The samples shown: real time at ``speed``, thinned to at most ``max_frames``."""
    span = float(time[-1] - time[0])
    wanted = int(round(span * fps / speed)) + 1 if span > 0 else 1
    count = max(1, min(int(max_frames), wanted, time.size))
    return np.unique(
        np.searchsorted(time, np.linspace(time[0], time[-1], count)).clip(0, time.size - 1)
    )


def _set_up_axes(ax, limits: np.ndarray, aspect: str, elev: float, azim: float) -> None:
    """Limits, box aspect, labels and view of the 3-D axes."""
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_zlim(*limits[2])
    box = np.ptp(limits, axis=1) if aspect == "equal" else np.ones(3)
    ax.set_box_aspect(box / box.max(), zoom=1.05)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=elev, azim=azim)


def _legend(fig, show_errors: bool, trail: float, has_frame: bool, sym: str) -> None:
    """The figure's legend: vehicles, desired positions, and what else is drawn."""
    handles = [
        Line2D([], [], marker="D", ls="", color="#777777", mec="black", label=r"vehicle $r_i$"),
        Line2D([], [], marker="o", ls="", color="#777777", mec="white", label=r"desired $r_i^d$"),
    ]
    if show_errors:
        handles.append(Line2D([], [], color="#777777", ls="--", lw=0.8, label="position error"))
    if trail > 0:
        handles.append(Line2D([], [], color="#777777", alpha=0.6, label=f"trail ({trail:g} s)"))
    if has_frame:
        handles.append(Line2D([], [], color=_FRAME_COLOR, label=rf"frame ${sym}$ (cube)"))
        handles += [
            Line2D([], [], color=c, lw=2, label=f"${a}_R$") for c, a in zip(_AXIS_COLORS, "XYZ")
        ]
    fig.legend(
        handles=handles,
        loc="lower center",
        ncol=4,
        fontsize=8,
        frameon=False,
        bbox_to_anchor=(0.5, 0.0),
    )


def save_animation(anim: mpl_animation.FuncAnimation, filename, fps: int = 20, dpi: float = 100):
    """Write ``anim``; a ``.gif`` with matplotlib's PillowWriter, else matplotlib's default.

    Parameters
    ----------
    anim : matplotlib.animation.FuncAnimation
        From :func:`animate_formation`.
    filename : str or Path
        Target file; its folder is created. The suffix picks the writer.
    fps : int, optional
        Frames per second.
    dpi : float, optional
        Resolution of each frame.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(filename)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        writer = mpl_animation.PillowWriter(fps=fps)
        anim.save(str(path), writer=writer, dpi=dpi)
    else:
        anim.save(str(path), fps=fps, dpi=dpi)
    return path


def save_frames(anim: mpl_animation.FuncAnimation, times, stem, dpi: float = 100) -> list[Path]:
    """Save the frames nearest to ``times`` [s] as PNGs ``<stem>_t<time>.png``.

    For checking an animation, or for still figures like Figures 5.9 and 5.12.

    Parameters
    ----------
    anim : matplotlib.animation.FuncAnimation
        From :func:`animate_formation`.
    times : sequence of float
        Simulation times [s]; each picks the nearest frame.
    stem : str or Path
        Path prefix of the PNG files; its folder is created.
    dpi : float, optional
        Resolution.

    Returns
    -------
    list of Path
        One PNG per time, in the order of ``times``.
    """
    fig = anim._fig
    frame_times = np.asarray(anim.frame_times)
    paths = []
    for t in times:
        j = int(np.argmin(np.abs(frame_times - t)))
        anim.draw_frame(anim.frame_indices[j])
        path = Path(f"{stem}_t{frame_times[j]:05.2f}.png")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi, facecolor="white")
        paths.append(path)
    return paths


# The player's buttons as inline SVG: matplotlib's template loads an icon font
# from a CDN, so offline (and on the documentation site, which must not use
# other hosts) its buttons would be blank.
_ICON_PATHS = {
    "fa-minus": "M2 7h12v2H2z",
    "fa-fast-backward": "M2 2h2v12H2zM4 8l5-6v12zM9 8l5-6v12z",
    "fa-step-backward": "M3 2h2v12H3zM5 8l8-6v12z",
    "fa-play fa-flip-horizontal": "M13 2v12L3 8z",
    "fa-pause": "M3 2h4v12H3zM9 2h4v12H9z",
    "fa-play": "M3 2v12l10-6z",
    "fa-step-forward": "M11 2h2v12h-2zM3 2v12l8-6z",
    "fa-fast-forward": "M12 2h2v12h-2zM2 2v12l5-6zM7 2v12l5-6z",
    "fa-plus": "M7 2h2v5h5v2H9v5H7V9H2V7h5z",
}
_ICON_FONT = re.compile(r"<link[^>]*font-awesome[^>]*>\s*", re.S)


def _inline_icon(match: re.Match) -> str:
    path = _ICON_PATHS[match.group(1)]
    return (
        '<svg width="1em" height="1em" viewBox="0 0 16 16" aria-hidden="true">'
        f'<path fill="currentColor" d="{path}"/></svg>'
    )


def to_html(
    anim: mpl_animation.FuncAnimation, frame_format: str = "jpeg", quality: int = 80
) -> str:
    """The animation as self-contained HTML/JavaScript for a notebook.

    ``IPython.display.HTML(to_html(anim))`` shows it with play controls. The
    result needs nothing from the internet (the player's buttons are inline
    SVG, not matplotlib's CDN icon font), so it works offline and on the
    documentation site.

    Parameters
    ----------
    anim : matplotlib.animation.FuncAnimation
        From :func:`animate_formation`.
    frame_format : {"jpeg", "png"}
        How each frame is embedded: JPEG (default) makes the page about a
        third of the size of PNG for these mostly white 3-D scenes.
    quality : int
        JPEG quality, 1-95.

    Returns
    -------
    str
        The HTML, frames embedded.
    """
    import matplotlib as mpl

    if frame_format not in ("jpeg", "png"):
        raise ValueError(f"frame_format must be 'jpeg' or 'png', got {frame_format!r}")
    if not 1 <= quality <= 95:
        raise ValueError(f"quality must be between 1 and 95, got {quality!r}")
    kwargs = {"pil_kwargs": {"quality": quality}} if frame_format == "jpeg" else {}
    with mpl.rc_context({"animation.frame_format": frame_format, "savefig.facecolor": "white"}):
        writer = mpl_animation.HTMLWriter(fps=1000.0 / anim._interval, embed_frames=True)
        with TemporaryDirectory() as tmp:
            path = Path(tmp, "animation.html")
            anim.save(str(path), writer=writer, savefig_kwargs=kwargs)
            html = path.read_text(encoding="utf-8")
    html = _ICON_FONT.sub("", html)
    return re.sub(r'<i class="fa (fa-[\w -]+?)"></i>', _inline_icon, html)


THESIS_ANIMATIONS = {True: "formation", False: "formation_no_correction"}
"""File stems of the thesis run's animations, by ``correction``."""


def thesis_animations(
    out_dir="docs/_static", duration: float = THESIS_DURATION, mp4: bool | None = None
) -> list[Path]:
    """Animate the thesis run with and without correction: ``formation.gif`` and
    ``formation_no_correction.gif`` (and ``.mp4`` of each with ffmpeg).

    Parameters
    ----------
    out_dir : str or Path, optional
        Folder to write into (created); the documentation's ``docs/_static``
        by default.
    duration : float, optional
        Simulated time [s]; the thesis's 12 s by default.
    mp4 : bool, optional
        Also write ``.mp4`` files (matplotlib's ffmpeg writer). None (default):
        when ffmpeg is installed. True without ffmpeg raises.

    Returns
    -------
    list of Path
        The files written: with correction first.

    Raises
    ------
    RuntimeError
        If ``mp4=True`` and matplotlib finds no ffmpeg.
    """
    have_ffmpeg = mpl_animation.writers.is_available("ffmpeg")
    if mp4 and not have_ffmpeg:
        raise RuntimeError(
            "mp4=True but matplotlib finds no ffmpeg: install it (apt install ffmpeg, "
            "conda install ffmpeg) or leave mp4 unset for the GIFs alone"
        )
    mp4 = have_ffmpeg if mp4 is None else mp4
    out = Path(out_dir)
    paths = []
    for correction, stem in THESIS_ANIMATIONS.items():
        run = run_formation(correction=correction, duration=duration)
        label = "with" if correction else "without"
        title = rf"Thesis run {label} correction: 6 quadrotors, frame $\xi^r_{{contr}}$"
        anim = animate_formation(run.response, title=title)
        paths.append(save_animation(anim, out / f"{stem}.gif"))
        if mp4:
            paths.append(save_animation(anim, out / f"{stem}.mp4"))
    return paths


if __name__ == "__main__":  # pragma: no cover
    for path in thesis_animations(_sys.argv[1] if len(_sys.argv) > 1 else "docs/_static"):
        print(path, f"{path.stat().st_size / 1e6:.2f} MB")
