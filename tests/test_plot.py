"""The mission figure and the animation: valid files, the right panels and frames, the set
projections, and bad output paths refused before any work (no pixel comparisons)."""
import numpy as np
import pytest

pytest.importorskip("matplotlib")
PIL = pytest.importorskip("PIL")
from PIL import Image  # noqa: E402

from conftest import DATA  # noqa: E402
from setsynth.runtime import animate as anim  # noqa: E402
from setsynth.runtime import plot  # noqa: E402


@pytest.fixture(scope="module")
def short(reference):
    """The reference mission cut at 120 steps (60 s): the leader has joined the C1 platoon."""
    from setsynth.runtime import simulate
    from setsynth.runtime.families import load_runtime_families
    run = simulate(DATA / "paper_fig3.yaml", reference, seed=0, steps=120)
    corridors, _, _ = load_runtime_families(reference.path, run.scenario)
    return run, corridors


@pytest.fixture(scope="module")
def grid_only(reference):
    """20 steps: nobody reaches a corridor."""
    from setsynth.runtime import simulate
    return simulate(DATA / "paper_fig3.yaml", reference, seed=0, steps=20)


# ---------------------------------------------------------------------------------------- geometry
def _ccw_area(V):
    x, y = V[:, 0], V[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _box(lo, hi):
    n = len(lo)
    return np.vstack([np.eye(n), -np.eye(n)]), np.r_[hi, -np.asarray(lo)]


def test_projection_of_a_box_is_its_rectangle():
    H, h = _box([-1, 0, -5, -1], [2, 3, 5, 1])
    V = plot.position_projection(H, h)
    assert sorted(map(tuple, np.round(V, 9))) == [(-1, 0), (-1, 3), (2, 0), (2, 3)]
    assert _ccw_area(V) == pytest.approx(9.0)                 # counter-clockwise, 3 x 3


def test_projection_is_not_a_slice():
    """{|x1 − x3| <= 1, |x2| <= 1, |x3| <= 2, |x4| <= 1}: the shadow on (x1, x2) is x1 in [−3, 3]
    (the slice x3 = x4 = 0 would give [−1, 1])."""
    H = np.array([[1, 0, -1, 0], [-1, 0, 1, 0], [0, 1, 0, 0], [0, -1, 0, 0],
                  [0, 0, 1, 0], [0, 0, -1, 0], [0, 0, 0, 1], [0, 0, 0, -1]], float)
    h = np.array([1, 1, 1, 1, 2, 2, 1, 1], float)
    V = plot.position_projection(H, h)
    assert V[:, 0].min() == pytest.approx(-3) and V[:, 0].max() == pytest.approx(3)
    assert _ccw_area(V) == pytest.approx(12.0)


def test_projection_of_other_coordinates_and_empty_set():
    H, h = _box([-1, 0, -5, -1], [2, 3, 5, 1])
    V = plot.position_projection(H, h, dims=(2, 3))
    assert V[:, 0].min() == pytest.approx(-5) and V[:, 1].max() == pytest.approx(1)
    H2, h2 = _box([0, 0], [1, 1])
    assert plot.position_projection(H2, h2 - np.array([0, 0, 2, 0])) is None    # x <= 1 and x >= 2


def test_set_outlines_are_cached_and_inside_the_region(short):
    _, corridors = short
    c = corridors[0]
    V0 = plot.set_outline(c, 0)
    assert plot.set_outline(c, 0) is V0
    A, b = c.region
    for j in range(len(c.sets)):
        V = plot.set_outline(c, j)
        assert V is not None and np.all(V @ A.T <= b + 1e-6), j          # T_j ⊆ X ∩ O_free


# ---------------------------------------------------------------------------------------- helpers
def test_formation_links():
    P = np.array([[0.0, 0.0], [-2.0, 2.0], [-2.0, -2.0], [-4.0, 0.0], [20.0, 0.0]])
    lev = np.array([1, 2, 2, 3, 3])
    segs = plot.formation_links(P, lev, max_length=5.0)
    pairs = sorted(tuple(sorted((int(np.argmin(np.linalg.norm(P - s[0], axis=1))),
                                 int(np.argmin(np.linalg.norm(P - s[1], axis=1)))))) for s in segs)
    assert pairs == [(0, 1), (0, 2), (1, 3)]         # UAV 4 (index 4) is 22 m away: not in formation
    assert plot.formation_links(P, np.zeros(5, int)) == []
    # the logged predecessors: UAV 13 (row 2) follows 12 (row 1) in its own level, not the nearest above
    ids = [10, 11, 12, 13, 14]
    P2 = np.array([[0.0, 0.0], [-2.0, 0.0], [-2.0, 2.0], [-2.0, 4.0], [-4.0, 0.0]])
    lev2 = np.array([1, 2, 2, 2, 3])
    segs = plot.formation_links(P2, lev2, 5.0, pre=np.array([0, 10, 11, 12, 11]), ids=ids)
    got = sorted(tuple(int(np.argmin(np.linalg.norm(P2 - e, axis=1))) for e in s) for s in segs)
    assert got == [(1, 0), (2, 1), (3, 2), (4, 1)]


def test_unknown_modes_get_their_own_colour():
    names = {0: "grid", 2: "platoon", 7: "hover", 9: "land"}
    pal = plot.mode_palette(names)
    assert pal[0] == plot.MODE_COLORS["grid"] and pal[2] == plot.MODE_COLORS["platoon"]
    assert pal[7] != pal[9] and not {pal[7], pal[9]} & set(plot.MODE_COLORS.values())


def test_mode_names_prefer_the_run_labels(short):
    run, _ = short
    from setsynth.runtime.simulator import MODES
    assert plot.mode_names(run) == {v: k for k, v in MODES.items()}

    class Labelled:
        mode_labels = {"0": "grid", "5": "hover"}
    assert plot.mode_names(Labelled()) == {0: "grid", 5: "hover"}


@pytest.mark.parametrize("T, stride, cap, expected", [
    (10, 3, 150, [0, 3, 6, 9]),
    (11, 3, 150, [0, 3, 6, 9, 10]),           # the last step is always drawn
    (1, None, 150, [0]),
    (302, None, 100, list(range(0, 302, 4)) + [301]),
    (100, None, 100, list(range(100))),
])
def test_frame_steps(T, stride, cap, expected):
    assert anim.frame_steps(T, stride, cap).tolist() == expected


@pytest.mark.parametrize("cap", [2, 3, 50, 150])
def test_frame_steps_respect_the_cap(cap):
    for T in range(1, 700):
        k = anim.frame_steps(T, None, cap)
        assert k[0] == 0 and k[-1] == T - 1 and np.all(np.diff(k) > 0) and len(k) <= cap, T


def test_frame_steps_rejects_zero_stride():
    with pytest.raises(ValueError, match="stride"):
        anim.frame_steps(10, 0)


def test_distances():
    P = np.array([[[0, 0], [3, 4], [0, 1]]], float)
    dmin, nn = plot.distances(P)
    assert dmin.tolist() == [1.0] and nn[0].tolist() == [1.0, pytest.approx(np.hypot(3, 3)), 1.0]


# ---------------------------------------------------------------------------------------- the figure
def test_panels_follow_the_run(short, grid_only):
    run, _ = short
    assert plot.time_panels(run) == ["modes", "set_index", "distance"]
    assert plot.time_panels(grid_only) == ["modes", "distance"]          # no empty j(t) panel


def test_plot_writes_a_png(short, tmp_path):
    run, corridors = short
    out = plot.plot_run(run, corridors, tmp_path / "fig.png")
    with Image.open(out) as im:
        assert im.format == "PNG" and im.width > 1000 and im.height > 600
        im.verify()
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]           # no temporary left


def test_plot_without_optional_fields(grid_only, short, tmp_path):
    """A run without level, set_index, events or metrics still plots (from the scenario)."""
    import dataclasses
    _, corridors = short
    bare = dataclasses.replace(grid_only, metrics={}, events=[])
    bare.level, bare.set_index = None, None
    plot.plot_run(bare, corridors, tmp_path / "bare.png")
    with Image.open(tmp_path / "bare.png") as im:
        im.verify()


def test_title_names_the_metrics(short):
    run, _ = short
    t = plot.title_of(run)
    assert f"{run.metrics['min_pairwise_distance']:.2f} m" in t and "α_min 0.5 m" in t and "5 UAVs" in t


# ---------------------------------------------------------------------------------------- animation
def test_animation_gif_frames(short, tmp_path):
    run, corridors = short
    out = tmp_path / "a.gif"
    n = anim.animate_run(run, corridors, out, stride=20, fps=5, hold=1.5)
    assert n == len(anim.frame_steps(len(run.time), 20)) == 7                # steps 0, 20, …, 120
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == n
        im.seek(0)
        assert im.info["duration"] == 200
        im.seek(n - 1)
        assert im.info["duration"] == 1500                                   # the last frame holds
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif"]


def test_animation_draws_the_active_sets(short):
    """At the end of the short run the leader is in the C1 platoon: one outline, T_{j(t)}."""
    run, corridors = short
    scene = anim._Scene(run, corridors, trail=10.0)
    try:
        k = len(run.time) - 1
        i = int(np.where(run.set_index[k] >= 0)[0][0])
        scene.update(k)
        paths = scene.sets.get_paths()
        assert len(paths) == int(np.sum(run.set_index[k] >= 0)) >= 1
        V = plot.set_outline(corridors[run.corridor[k, i]], int(run.set_index[k, i]))
        assert np.allclose(paths[0].vertices[: len(V)], V)
        scene.update(0)
        assert len(scene.sets.get_paths()) == 0                               # nobody in a platoon
    finally:
        scene.close()


def test_blitted_frames_match_full_draws(short):
    """Frames drawn by blitting (static part once, moving artists on top) equal full redraws:
    no moving artist is left out of the blit list (it would freeze at its first position)."""
    run, corridors = short
    steps = [0, 40, 80, 119]
    frames = {}
    for blit in (True, False):
        scene = anim._Scene(run, corridors, trail=10.0)
        try:
            frames[blit] = list(scene.render(steps, dpi=60, blit=blit))
        finally:
            scene.close()
    for k, a, b in zip(steps, frames[True], frames[False]):
        assert a.shape == b.shape
        differ = np.mean(np.any(a != b, axis=2))
        assert differ < 1e-3, (k, differ)
    assert np.mean(np.any(frames[True][0] != frames[True][-1], axis=2)) > 1e-3     # the frames do move


@pytest.mark.parametrize("name, exc, match", [
    ("missing/fig.gif", FileNotFoundError, "folder .*missing.* does not exist"),
    ("fig.avi", ValueError, r"expected a \.gif or \.mp4 file"),
    ("fig", ValueError, "suffix"),
])
def test_bad_animation_paths(short, tmp_path, name, exc, match):
    run, corridors = short
    with pytest.raises(exc, match=match):
        anim.animate_run(run, corridors, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_plot_missing_folder(short, tmp_path):
    run, corridors = short
    with pytest.raises(FileNotFoundError, match="does not exist"):
        plot.plot_run(run, corridors, tmp_path / "missing" / "fig.png")


def test_mp4_needs_ffmpeg(tmp_path, monkeypatch):
    from matplotlib import animation
    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    with pytest.raises(ValueError, match="needs ffmpeg"):
        anim.check_animation_path(tmp_path / "a.mp4")


def test_animation_mp4(short, tmp_path, monkeypatch):
    """MP4 through ffmpeg: on PATH, or the binary of the imageio-ffmpeg wheel when installed."""
    import matplotlib
    from matplotlib import animation
    if not animation.writers.is_available("ffmpeg"):
        exe = pytest.importorskip("imageio_ffmpeg", reason="no ffmpeg on PATH").get_ffmpeg_exe()
        monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path", exe)
        if not animation.writers.is_available("ffmpeg"):
            pytest.skip("ffmpeg not usable")
    run, corridors = short
    out = tmp_path / "a.mp4"
    assert anim.animate_run(run, corridors, out, stride=60, fps=4, hold=0.0) == 3
    head = out.read_bytes()[:12]
    assert head[4:8] == b"ftyp"                              # an ISO base media (MP4) file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mp4"]


def test_simulate_checks_paths_before_flying(reference, tmp_path, monkeypatch):
    import setsynth.runtime.simulator as simulator
    from setsynth.runtime import simulate

    def fly(*a, **k):
        raise AssertionError("the mission was flown before the output path was checked")
    monkeypatch.setattr(simulator, "simulate", fly)
    for kw in ({"animate": tmp_path / "no" / "a.gif"}, {"plot": tmp_path / "no" / "f.png"}):
        with pytest.raises(FileNotFoundError):
            simulate(DATA / "paper_fig3.yaml", reference, steps=5, **kw)


def test_cli_animate_bad_folder_exits_2_before_the_run(reference, tmp_path):
    from click.testing import CliRunner

    from setsynth.cli.main import main
    out = tmp_path / "run.h5"
    r = CliRunner().invoke(main, ["run", str(DATA / "paper_fig3.yaml"), "--families", str(reference.path),
                                  "-o", str(out), "--steps", "5", "--animate", str(tmp_path / "no" / "a.gif")])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "--animate" in lines[0] and "does not exist" in lines[0]
    assert not out.exists()


def test_cli_animate_writes_gif(reference, tmp_path):
    from click.testing import CliRunner

    from setsynth.cli.main import main
    gif = tmp_path / "a.gif"
    r = CliRunner().invoke(main, ["run", str(DATA / "paper_fig3.yaml"), "--families", str(reference.path),
                                  "-o", str(tmp_path / "run.h5"), "--steps", "10", "--animate", str(gif)])
    assert r.exit_code in (0, 1), r.output          # 1: the mission is cut short, not complete
    with Image.open(gif) as im:
        assert im.n_frames == 11                    # 11 logged steps, all drawn


@pytest.mark.slow
def test_reference_animation_size(reference, tmp_path):
    """The whole reference mission: at most 150 frames and a file of reasonable size."""
    import os

    from setsynth.runtime import simulate
    gif = tmp_path / "ref.gif"
    run = simulate(DATA / "paper_fig3.yaml", reference, seed=0, animate=gif)
    with Image.open(gif) as im:
        assert im.n_frames == len(anim.frame_steps(len(run.time))) <= 151
    assert os.path.getsize(gif) < 5e6
