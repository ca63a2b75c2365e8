"""Tests of normsim.viz: shapes, non-constant pictures, determinism, no open figures."""
from __future__ import annotations

import os

import imageio.v3 as iio
import matplotlib.pyplot as plt
import numpy as np
import pytest

from normsim.viz import (
    FALLBACK_COLORS,
    FrameRenderer,
    Human,
    plot_activation,
    plot_reward_maps,
    plot_scaling,
    plot_series,
    plot_training_curve,
    render_frame,
    save_gif,
    save_png,
)
from paths import ROOT

GUESTS = [(1, 10), (12, 1), (1, 5)]
SUPPLY = [(0, 9), (2, 16), (0, 23), (2, 30), (0, 37)]


@pytest.fixture(autouse=True)
def no_figures_left():
    before = list(plt.get_fignums())
    yield
    assert plt.get_fignums() == before == []


def party_map(bright: int = 0) -> np.ndarray:
    m = np.zeros((15, 15))
    m[14, 14] = 1.0
    for i, (x, y) in enumerate(GUESTS):
        m[x, y] = 3.0 if i == bright else -3.0
    return m


def party_humans(status=("wants", "content", "served")) -> list[Human]:
    return [Human(x, y, f"guest {i + 1}", s) for i, ((x, y), s) in enumerate(zip(GUESTS, status))]


TRAJ = np.array([(4, 0), (4, 1), (4, 2), (3, 2), (3, 3), (2, 3), (2, 4), (1, 4)])


def party_frame(k: int = len(TRAJ) - 1, **kw) -> np.ndarray:
    return render_frame(15, 15, party_map(), tuple(TRAJ[k]), TRAJ[: k + 1], party_humans(),
                        [(14, 14)], f"t={k}", **kw)


def marathon_frame(y_runner: float = 5.4, status: str = "break", **kw) -> np.ndarray:
    m = np.zeros((3, 40))
    m[:, 39] = 0.8
    m[0, 1:9] = 1.0
    m[0, 9] = 2.0
    traj = np.array([(1, 0), (1, 1), (0, 2), (0, 3)])
    return render_frame(3, 40, m, (0, 3), traj, [Human(0, y_runner, "runner", status)],
                        [(x, 39) for x in range(3)], "marathon", entity_cells=SUPPLY, **kw)


def assert_picture(a: np.ndarray) -> None:
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3
    assert a.std() > 5  # not a constant picture
    assert len(np.unique(a.reshape(-1, 3), axis=0)) > 10


def read_png(path) -> np.ndarray:
    img = iio.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 5
    return img


# --------------------------------------------------------------------------- #
# frames
# --------------------------------------------------------------------------- #


def test_party_frame_shape_and_content():
    a = party_frame()
    assert_picture(a)
    assert a.shape[1] == 480
    # the robot is red somewhere, a wanting guest white
    red = (a[..., 0] > 200) & (a[..., 1] < 60) & (a[..., 2] < 60)
    assert red.sum() > 30


def test_marathon_frame_horizontal_and_vertical():
    a = marathon_frame()
    assert_picture(a)
    assert a.shape[1] == 480 and a.shape[0] < a.shape[1]  # the track lies on its side
    b = marathon_frame(orientation="vertical")
    assert_picture(b)
    assert b.shape[0] > b.shape[1]


def test_size_px_sets_width():
    assert party_frame(size_px=320).shape[1] == 320
    assert marathon_frame(size_px=960).shape[1] == 960


def test_frames_deterministic_and_independent_of_history():
    a = party_frame(3)
    # other frames in between, with other legends, maps and sizes
    party_frame(7)
    marathon_frame(status="pass_by")
    render_frame(15, 15, None, (0, 0), np.zeros((0, 2)), [], [], "")
    b = party_frame(3)
    np.testing.assert_array_equal(a, b)
    with FrameRenderer(15, 15) as r:
        c = r.render(party_map(), tuple(TRAJ[3]), TRAJ[:4], party_humans(), [(14, 14)], "t=3")
    np.testing.assert_array_equal(a, c)


def test_renderer_frames_equal_shape_and_differ():
    r = FrameRenderer(15, 15, 400)
    statuses = ["wants", "content", "served"]
    frames = []
    for k in range(len(TRAJ)):
        humans = party_humans(statuses if k < 4 else ["served", "idle", "unknown"])
        frames.append(r.render(party_map(k % 3), tuple(TRAJ[k]), TRAJ[: k + 1], humans,
                               [(14, 14)], f"t={k}"))
    r.close()
    assert len({f.shape for f in frames}) == 1
    assert all(not np.array_equal(frames[i], frames[i + 1]) for i in range(len(frames) - 1))


def test_frame_edge_cases():
    # no reward map, no trajectory, no humans, unknown status, constant map, NaN
    a = render_frame(15, 15, None, None, None, [Human(3, 3, "?", "weird")], [])
    assert_picture(a)
    m = np.ones((15, 15))
    m[0, 0] = np.nan
    assert_picture(render_frame(15, 15, m, (1, 1), np.array([[1, 1]]), [], [(14, 14)]))
    with pytest.raises(ValueError):
        render_frame(15, 15, np.zeros((14, 15)), (0, 0), None, [], [])
    with pytest.raises(ValueError):
        render_frame(15, 15, None, (0, 0), np.zeros((3, 3)), [], [])


def count_color(frame: np.ndarray, color: str) -> int:
    """Pixels of exactly ``#rrggbb``."""
    return int((frame == np.frombuffer(bytes.fromhex(color[1:]), np.uint8)).all(-1).sum())


def test_statuses_are_drawn_in_the_scenarios_colours(tmp_path):
    """The party's guests take the colours of its ``display`` rules: edit one in the YAML and the frame follows."""
    from normsim.worlds import make_env, make_world

    def first_frame(world) -> np.ndarray:
        env = make_env(world, render_mode="rgb_array")
        env.reset(seed=0)
        return env.render()

    shipped = first_frame(make_world("cocktail_party", objects=2))
    assert count_color(shipped, "#1f6fd1") > 50  # content guests, blue
    for folder in ("scenarios", "norms"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "cocktail_party.yaml").write_text((ROOT / folder / "cocktail_party.yaml").read_text())
    scenario = tmp_path / "scenarios" / "cocktail_party.yaml"
    scenario.write_text(scenario.read_text().replace('status: content, color: "#1f6fd1"', 'status: content, color: "#ff00ff"'))
    edited = first_frame(make_world(str(scenario), objects=2))
    assert count_color(edited, "#ff00ff") > 50 and count_color(edited, "#1f6fd1") == 0


def test_a_status_without_a_colour_has_one_fallback_colour_wherever_it_is_drawn():
    asks, weird = Human(3, 3, "a", "asks"), Human(9, 9, "b", "weird")
    a = render_frame(15, 15, None, None, None, [asks, weird], [])
    b = render_frame(15, 15, None, None, None, [weird, asks], [], size_px=480, orientation="vertical")
    np.testing.assert_array_equal(a, b)  # another order and another renderer: the same picture
    assert 1 <= sum(count_color(a, c) > 20 for c in FALLBACK_COLORS) <= 2  # (two names may share a colour)
    own = render_frame(15, 15, None, None, None, [Human(3, 3, "a", "asks", "#ff00ff")], [])
    assert count_color(own, "#ff00ff") > 20 and not any(count_color(own, c) for c in FALLBACK_COLORS)


def test_human_is_frozen():
    h = Human(1.0, 2.0, "a", "wants")
    with pytest.raises(Exception):
        h.x = 3.0  # type: ignore[misc]


def test_save_gif_and_png(tmp_path):
    frames = [party_frame(k, size_px=240) for k in range(len(TRAJ))]
    path = tmp_path / "party.gif"
    save_gif(frames, path, fps=6)
    back = iio.imread(path, index=None)
    assert back.shape[0] == len(frames)
    assert back.shape[1:3] == frames[0].shape[:2]
    png = tmp_path / "frame.png"
    save_png(frames[0], png)
    np.testing.assert_array_equal(iio.imread(png)[..., :3], frames[0])
    # atomic writes leave no temp files behind
    assert sorted(os.listdir(tmp_path)) == ["frame.png", "party.gif"]
    with pytest.raises(ValueError):
        save_gif([frames[0], frames[0][:-1]], tmp_path / "bad.gif")
    with pytest.raises(ValueError):
        save_gif([], tmp_path / "empty.gif")
    assert sorted(os.listdir(tmp_path)) == ["frame.png", "party.gif"]


def test_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(TypeError):
        save_png(np.zeros((10, 10, 3)), tmp_path / "x.png")  # float, not uint8
    assert os.listdir(tmp_path) == []


# --------------------------------------------------------------------------- #
# plots
# --------------------------------------------------------------------------- #


def test_plot_reward_maps_party_and_marathon(tmp_path):
    maps = np.stack([party_map(0), party_map(1), np.zeros((15, 15))])
    names = ["help 1", "help 2", "constant"]
    p = tmp_path / "maps.png"
    plot_reward_maps(maps, names, p, goal_cells=[(14, 14)], entity_cells=GUESTS)
    a = read_png(p)
    plot_reward_maps(maps, names, p, goal_cells=[(14, 14)], entity_cells=GUESTS)
    np.testing.assert_array_equal(a, iio.imread(p))  # deterministic
    track = np.zeros((2, 3, 40))
    track[:, :, 39] = 1.0
    track[0, 0, 9] = 2.0
    track[1, 0, 9] = -10.0
    q = tmp_path / "track.png"
    plot_reward_maps(track, ["help 1", "avoid 1"], q,
                     goal_cells=[(x, 39) for x in range(3)], entity_cells=SUPPLY[:1],
                     shared_colorbar=True)
    b = read_png(q)
    assert b.shape[1] > b.shape[0] / 3
    with pytest.raises(ValueError):
        plot_reward_maps(maps, names[:2], tmp_path / "bad.png")


def history_rows():
    rows = []
    for it in range(0, 101, 5):
        r = {"iteration": it, "log_likelihood": -2.0 + it / 100}
        if it % 20 == 0:
            r.update(help_rate=it / 100, avoid_failure_rate=0.3 - it / 400,
                     expert_help_rate=0.95, expert_avoid_failure_rate=0.0)
        rows.append(r)
    return rows


def test_plot_training_curve(tmp_path):
    p = tmp_path / "train.png"
    plot_training_curve(history_rows(), p)
    read_png(p)
    # rows without rates, or without anything but the iteration
    plot_training_curve([{"iteration": 0, "log_likelihood": -1.0}], tmp_path / "ll.png")
    read_png(tmp_path / "ll.png")


def test_plot_activation(tmp_path):
    a = np.zeros((30, 3))
    a[:, 0] = 1.0
    a[5:15] = [0.1, 0.85, 0.05]
    p = tmp_path / "act.png"
    plot_activation(a, ["domain", "guest 1", "guest 2"], p, title="episode 0")
    read_png(p)
    with pytest.raises(ValueError):
        plot_activation(a, ["domain"], p)


def test_plot_series(tmp_path):
    x = np.arange(0, 101, 10)
    series = {
        "CNIRL": (x / 100, np.full(len(x), 0.05)),
        "BIRL": (x / 200, None),
        "MaxEnt": x / 300,
    }
    p = tmp_path / "series.png"
    plot_series(x, series, p, "iteration", "help rate", "Fig. 5a", reference={"expert": 0.97})
    read_png(p)
    q = tmp_path / "log.png"
    plot_series(x, {"a": (x.astype(float), x * 0.1)}, q, "n", "seconds", "log", logy=True,
                reference={"a": 10.0, "zero": 0.0})
    read_png(q)


def test_plot_scaling(tmp_path):
    results = {
        "CNIRL": [{"objects": n, "seconds": 2.0 * n, "stopped": None} for n in range(1, 6)],
        "MaxEnt": [{"objects": 1, "seconds": 0.06, "stopped": None},
                   {"objects": 2, "seconds": 0.15, "stopped": None},
                   {"objects": 3, "seconds": None, "stopped": "budget exceeded"}],
        "MLIRL": [{"objects": 1, "seconds": None, "stopped": "not available"}],
    }
    p = tmp_path / "scaling.png"
    plot_scaling(results, p, "Fig. 6")
    a = read_png(p)
    plot_scaling(results, p, "Fig. 6")
    np.testing.assert_array_equal(a, iio.imread(p))
    # the stopped learner is drawn, not dropped: the picture differs from one without it
    q = tmp_path / "scaling_nostop.png"
    trimmed = dict(results)
    trimmed["MaxEnt"] = results["MaxEnt"][:2]
    plot_scaling(trimmed, q, "Fig. 6")
    b = iio.imread(q)
    assert a.shape != b.shape or not np.array_equal(a, b)
