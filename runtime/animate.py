"""The mission animation (matplotlib, an optional extra): GIF through Pillow, MP4 through ffmpeg.

Every frame shows the team over the map (marker fill: the UAV's phase; trail: its last seconds;
outline: the position projection of the active set T_{j(t)} of each platoon UAV), a clock with
the number of UAVs in each phase, and, below or beside the map, the mode of every UAV and the
minimum pairwise distance over the whole run with a cursor at the current time.
"""
from __future__ import annotations

import os

import numpy as np

from .plot import (
    MAX_LABELLED,
    check_output,
    corridor_at,
    distances,
    draw_background,
    draw_modes,
    figure_layout,
    mode_names,
    mode_palette,
    set_outline,
    title_of,
    uav_colors,
    uav_ids,
)

SUFFIXES = (".gif", ".mp4")


def check_animation_path(path):
    """Check, before any work, that ``path`` can be written: suffix, folder, and (MP4) ffmpeg.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        The suffix is neither .gif nor .mp4, or MP4 was asked for and ffmpeg is not on PATH.
    FileNotFoundError
        The folder of ``path`` does not exist.
    """
    p = check_output(path, SUFFIXES)
    if p.suffix.lower() == ".mp4":
        from matplotlib import animation
        if not animation.writers.is_available("ffmpeg"):
            raise ValueError(f"{path}: writing MP4 needs ffmpeg on PATH, which is not found (write a .gif instead)")
    return p


def mission_box(run, corridors, margin: float = 4.0):
    """The part of the arena the mission uses: paths, corridor regions and goal, plus a margin.

    Returns
    -------
    lo, hi : ndarray, shape (2,)
    """
    from .plot import polygon_of
    sc = run.scenario
    pts = [run.state[:, :, :2].reshape(-1, 2), np.asarray(sc.team.goal, float)[None, :2]]
    for c in corridors:
        V = polygon_of(*c.region)
        if V is not None:
            pts.append(V)
    P = np.vstack(pts)
    alo, ahi = np.asarray(sc.constraints.arena_lower)[:2] - 1, np.asarray(sc.constraints.arena_upper)[:2] + 1
    return np.maximum(P.min(axis=0) - margin, alo), np.minimum(P.max(axis=0) + margin, ahi)


def frame_steps(T: int, stride=None, max_frames: int = 150) -> np.ndarray:
    """The logged steps drawn as frames: every ``stride``-th, always the last one.

    Parameters
    ----------
    T : int
        Number of logged steps.
    stride : int, optional
        Default: the smallest stride that gives at most ``max_frames`` frames.
    max_frames : int

    Returns
    -------
    ndarray of int, shape (F,)
    """
    if stride is None:                  # the largest count of frames <= max_frames, the last one included
        stride = max(1, int(np.ceil((T - 1) / max(1, max_frames - 1))))
    if int(stride) < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    k = np.arange(0, T, int(stride))
    return k if k[-1] == T - 1 else np.r_[k, T - 1]


class _Scene:
    """The artists of one frame and how to move them to step k."""

    def __init__(self, run, corridors, trail):
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch
        self.run, self.corridors = run, corridors
        sc = run.scenario
        L = run.state.shape[1]
        self.L, self.many = L, L > MAX_LABELLED
        self.P = run.state[:, :, :2]
        self.t = run.time
        Ts = float(self.t[1] - self.t[0]) if len(self.t) > 1 else 1.0
        self.trail = max(1, int(round(trail / Ts)))
        self.colors = uav_colors(L)
        self.names = mode_names(run)
        self.palette = mode_palette(self.names)
        self.M = np.asarray(run.mode).astype(int)
        J = getattr(run, "set_index", None)
        self.J = np.asarray(J) if J is not None else None
        cor = getattr(run, "corridor", None)
        self.cor = np.asarray(cor) if cor is not None else None
        self.dmin, _ = distances(run.state[:, :, : sc.model.dim])

        lo, hi = mission_box(run, corridors)
        three = sc.model.dim == 3                  # 3-D: the top view, and the altitudes on the time axis
        ratios = [1.0 if not self.many else 1.6, 1.0] + ([1.0] if three else [])
        fig, ax, tax, tall = figure_layout(run, ratios, height=8.6, width=9.0, side=3.0, box=(lo, hi))
        self.fig, self.ax = fig, ax
        h1 = draw_background(ax, run, corridors, sets="terminal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        self.trails = LineCollection([], linewidths=1.6 if not self.many else 0.8, zorder=4)
        ax.add_collection(self.trails)
        self.sets = PolyCollection([], facecolors="none", linewidths=1.8, zorder=3.5)
        ax.add_collection(self.sets)
        ms = 7.5 if not self.many else 3.5
        self.dots = ax.scatter(self.P[0, :, 0], self.P[0, :, 1], s=ms ** 2, edgecolors="k", linewidths=0.6,
                               zorder=8)
        self.labels = [] if self.many else [
            ax.annotate(str(u), self.P[0, k], xytext=(5, 4), textcoords="offset points", fontsize=8.5,
                        fontweight="bold", color=self.colors[k], zorder=9) for k, u in enumerate(uav_ids(run))]
        self.clock = ax.text(0.02, 0.985, "", transform=ax.transAxes, ha="left", va="top", fontsize=9,
                             family="monospace", zorder=10,
                             bbox=dict(boxstyle="round,pad=0.3", fc="w", ec="0.6", alpha=0.9))
        hm = draw_modes(tax[0], run, self.names, self.palette)
        tax[0].legend(handles=hm, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=min(len(hm), 6), fontsize=7,
                      frameon=False, borderaxespad=0.1, handlelength=1.0, columnspacing=0.8)
        d = tax[1]
        if np.all(np.isfinite(self.dmin)):
            d.plot(self.t, self.dmin, "k", lw=1.0)
            d.set_ylim(0, max(4 * sc.alpha_min, 1.1 * float(np.max(self.dmin))))
        d.axhline(sc.alpha_min, color="#d62728", ls="--", lw=1.0)
        d.axhspan(0, sc.alpha_min, color="#d62728", alpha=0.08, lw=0)
        d.set_ylabel("min dist. [m]")
        d.set_xlabel("time [s]")
        d.grid(alpha=0.3)
        d.set_xlim(self.t[0], self.t[-1])
        if three:
            z = tax[2]
            for i in range(L):
                z.plot(self.t, run.state[:, i, 2], color=self.colors[i], lw=0.6 if self.many else 1.0)
            z.set_ylabel("altitude $p_z$ [m]")
            z.set_xlabel("time [s]")
            z.grid(alpha=0.3)
            d.set_xlabel("")
        self.cursors = [a.axvline(self.t[0], color="k", lw=1.2) for a in tax]
        self.dnow = d.plot([self.t[0]], [self.dmin[0]], "o", color="k", ms=4)[0] \
            if np.all(np.isfinite(self.dmin)) else None
        h1 = h1 + [Line2D([], [], color="0.3", lw=1.3, label=f"trail, last {trail:g} s"),
                   Patch(fc="none", ec="0.3", lw=1.3, label="active set $T_{j(t)}$ (position)"),
                   Line2D([], [], ls="none", marker="o", mfc="w", mec="k", ms=7, label="UAV, fill = phase")]
        if tall:
            fig.legend(handles=h1, loc="outside lower center", ncol=(len(h1) + 1) // 2, fontsize=7, frameon=False,
                       columnspacing=1.0)
        else:
            ax.legend(handles=h1, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.9,
                      borderaxespad=0.0)
        fig.suptitle(title_of(run, wrap=True), fontsize=8.5)

    def update(self, k: int):
        P, L = self.P, self.L
        lo = max(0, k - self.trail)
        self.trails.set_segments([P[lo: k + 1, i] for i in range(L)])
        self.trails.set_colors(self.colors)
        self.dots.set_offsets(P[k])
        mk = self.M[k]
        self.dots.set_facecolors([self.palette.get(int(c), "#000000") for c in mk])
        for i, lab in enumerate(self.labels):
            lab.xy = P[k, i]
        verts, cols = [], []
        if self.J is not None and self.cor is not None:
            for i in np.where(self.J[k] >= 0)[0]:
                c = corridor_at(self.corridors, self.cor[k, i])
                if c is not None and self.J[k, i] < len(c.sets):
                    V = set_outline(c, int(self.J[k, i]))
                    if V is not None:
                        verts.append(V)
                        cols.append(self.colors[i])
        self.sets.set_verts(verts)
        self.sets.set_edgecolors(cols)
        counts = [(self.names.get(int(c), f"mode {c}"), int(np.sum(mk == c))) for c in np.unique(mk)]
        self.clock.set_text(f"t = {self.t[k]:6.1f} s\n" + "\n".join(f"{n:<9}{m:>3}" for n, m in counts))
        for cur in self.cursors:
            cur.set_xdata([self.t[k], self.t[k]])
        if self.dnow is not None:
            self.dnow.set_data([self.t[k]], [self.dmin[k]])

    @property
    def dynamic(self) -> list:
        """The artists that change from frame to frame (everything else is drawn once)."""
        return [self.sets, self.trails, self.dots, *self.labels, self.clock, *self.cursors] + \
            ([self.dnow] if self.dnow is not None else [])

    def render(self, steps, dpi: int, blit: bool = True):
        """Yield the RGB image, shape (H, W, 3) uint8, of every step in ``steps``.

        With ``blit`` the static part is drawn once and only the moving artists on top of it.
        """
        fig = self.fig
        fig.set_dpi(dpi)
        canvas = fig.canvas
        for a in self.dynamic:
            a.set_animated(blit)
        canvas.draw()
        fig.set_layout_engine("none")          # the layout of the first frame, kept: no jitter
        if blit:
            background = canvas.copy_from_bbox(fig.bbox)
        for k in steps:
            self.update(int(k))
            if blit:
                canvas.restore_region(background)
                for a in sorted(self.dynamic, key=lambda a: a.get_zorder()):
                    fig.draw_artist(a)
            else:
                canvas.draw()
            yield np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self):
        self.fig.clear()


def animate_run(run, corridors, path, *, fps: int = 10, stride=None, trail: float = 10.0, dpi: int = 80,
                max_frames: int = 150, hold: float = 2.0):
    """Write the mission animation: GIF (Pillow) or MP4 (ffmpeg) by the suffix of ``path``.

    Parameters
    ----------
    run : RunResult
        Uses ``scenario``, ``time`` (T,), ``state`` (T, L, n), ``mode`` (T, L), and when present
        ``set_index`` (T, L), ``corridor`` (T, L), ``metrics``.
    corridors : list of CorridorData
    path : str or Path
        ``.gif`` or ``.mp4``; the file appears only once complete.
    fps : int
        Frames per second of the animation.
    stride : int, optional
        Draw every ``stride``-th logged step (default: at most ``max_frames`` frames).
    trail : float
        Length of the trail behind each UAV, seconds.
    dpi : int
    max_frames : int
    hold : float
        Seconds the last frame stays on screen (GIF; MP4 repeats it).

    Returns
    -------
    int
        The number of distinct frames written.

    Raises
    ------
    ValueError, FileNotFoundError
        See :func:`check_animation_path` (checked before any drawing).
    """
    path = check_animation_path(path)
    if int(fps) < 1:
        raise ValueError(f"fps must be >= 1, got {fps}")
    steps = frame_steps(len(run.time), stride, max_frames)
    scene = _Scene(run, corridors, trail)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        if path.suffix.lower() == ".gif":
            _write_gif(scene, steps, tmp, fps, dpi, hold)
        else:
            _write_mp4(scene, steps, tmp, fps, dpi, hold)
        os.replace(tmp, path)
    finally:
        scene.close()
        if tmp.exists():
            tmp.unlink()
    return len(steps)


def _write_gif(scene, steps, out, fps, dpi, hold):
    from PIL import Image
    frames = [Image.fromarray(rgb) for rgb in scene.render(steps, dpi)]
    # one palette for every frame, from the first, middle and last frames: a colour that only
    # shows up late still gets an entry, and Pillow can store each frame as its change only
    w, h = frames[0].size
    sample = Image.new("RGB", (w, 3 * h))
    for i, f in enumerate((frames[0], frames[len(frames) // 2], frames[-1])):
        sample.paste(f, (0, i * h))
    pal = sample.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    frames = [f.quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]
    dt = int(round(1000 / fps))
    durations = [dt] * (len(frames) - 1) + [max(dt, int(1000 * hold))]
    frames[0].save(out, format="GIF", save_all=True, append_images=frames[1:], duration=durations, loop=0)


def _write_mp4(scene, steps, out, fps, dpi, hold):
    """Raw RGB frames piped to ffmpeg (H.264, even frame size, the last frame repeated)."""
    import subprocess

    from matplotlib import animation
    proc, err = None, ""
    try:
        for rgb in scene.render(steps, dpi):
            if proc is None:
                h, w = rgb.shape[:2]
                proc = subprocess.Popen(
                    [animation.FFMpegWriter.bin_path(), "-y", "-loglevel", "error", "-f", "rawvideo",
                     "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", str(fps), "-i", "pipe:",
                     "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2:color=white", "-vcodec", "libx264",
                     "-pix_fmt", "yuv420p", "-b:v", "1500k", "-f", "mp4", str(out)],
                    stdin=subprocess.PIPE, stderr=subprocess.PIPE)
            proc.stdin.write(rgb.tobytes())
        for _ in range(int(hold * fps)):
            proc.stdin.write(rgb.tobytes())
    except BrokenPipeError:
        pass                                   # ffmpeg stopped early: its message is read below
    finally:
        if proc is not None:
            try:
                proc.stdin.close()
            except BrokenPipeError:
                pass
            err = proc.stderr.read().decode(errors="replace").strip()
            proc.wait()
    if proc is not None and proc.returncode != 0:
        last = err.splitlines()[-1] if err else "no message"
        raise RuntimeError(f"{out}: ffmpeg failed (exit {proc.returncode}): {last}")
