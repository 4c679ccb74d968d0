"""Headless renderer (real OpenGL: Mesa llvmpipe through EGL): drawn pixels sit where the camera
projects the joints and the background is untouched elsewhere; several actors keep their colours
and order; overlay text and labels change pixels only where they are drawn; shadows darken the
floor under the feet; the same input gives the same image."""

from __future__ import annotations

import math

import numpy as np
import pytest

from morphostyle.motion.skeleton import PARENTS
from morphostyle.viewer.camera import CameraConfig, OrbitCamera
from morphostyle.viewer.procedural import procedural_clip
from morphostyle.viewer.renderer import RenderConfig, Renderer, skeleton_radii
from morphostyle.viewer.scene import Actor, Overlay, side_by_side

W, H = 320, 240
PLAIN = RenderConfig(shadows=False, labels=False)


@pytest.fixture(scope="module")
def pose() -> np.ndarray:
    return procedural_clip(3.0, seed=0, actions=("walk",))[45]  # (22, 3) mid-stride


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(W, H, headless=True, config=PLAIN)
    yield r
    r.release()


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(np.int32) - b.astype(np.int32)).sum(-1)  # (H, W)


def _footprint(camera: OrbitCamera, actors, margin: float = 3.0) -> np.ndarray:
    """(H, W) bool: pixels within a joint's or bone's projected radius (plus margin) of the actors."""
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    mask = np.zeros((H, W), bool)
    f_px = (H / 2) / math.tan(math.radians(camera.config.fov_y) / 2)
    for a in actors:
        jr, br = skeleton_radii(a.parents)
        xy, depth = camera.project(a.positions, W, H)
        rad = jr * f_px / depth + margin  # (J,) pixels
        for j in range(len(a.parents)):
            mask |= (xx - xy[j, 0]) ** 2 + (yy - xy[j, 1]) ** 2 < rad[j] ** 2
            p = a.parents[j]
            if p >= 0:  # distance to the projected bone segment
                d = xy[j] - xy[p]
                t = np.clip(((xx - xy[p, 0]) * d[0] + (yy - xy[p, 1]) * d[1]) / max(d @ d, 1e-9), 0, 1)
                r = max(rad[j], rad[p])
                mask |= (xx - xy[p, 0] - t * d[0]) ** 2 + (yy - xy[p, 1] - t * d[1]) ** 2 < r**2
    return mask


def test_pixels_are_drawn_at_projected_joints_and_background_elsewhere(renderer, pose):
    cam = renderer.camera
    cam.reset()
    cam.follow(pose[0], None, height=0.9)
    empty = renderer.render_frame([])
    actor = Actor(pose, color=(0.1, 0.3, 0.95))
    img = renderer.render_frame([actor])
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    xy, depth = cam.project(pose, W, H)
    assert np.all(depth > 0) and np.all((xy >= 0) & (xy < [W, H]))
    diff = _diff(img, empty)
    for j, (x, y) in enumerate(xy.astype(int)):
        assert diff[y, x] > 60, f"joint {j} at pixel ({x}, {y}) is not drawn"
        r, g, b = img[y, x].astype(int)
        assert b > r + 20, f"joint {j} at ({x}, {y}) is not the actor's blue: {img[y, x]}"
    # far from every projected joint and bone, the image is exactly the empty scene
    near = _footprint(cam, [actor])
    assert near.mean() < 0.2
    assert np.array_equal(img[~near], empty[~near])
    # and the actor is really there: most of its footprint's core is drawn
    core = _footprint(cam, [actor], margin=-1.0)
    assert (diff[core] > 30).mean() > 0.8


def test_moving_the_actor_moves_the_pixels(renderer, pose):
    cam = renderer.camera
    cam.reset()
    cam.follow(np.zeros(3), None, height=0.9)
    empty = renderer.render_frame([])
    pose0 = pose - [pose[0, 0], 0.0, pose[0, 2]]
    left = renderer.render_frame([Actor(pose0 - [1.0, 0, 0])])
    right = renderer.render_frame([Actor(pose0 + [1.0, 0, 0])])
    col = lambda img: np.nonzero(_diff(img, empty).max(0) > 60)[0].mean()  # noqa: E731
    assert col(left) + 40 < col(right)  # +X is screen right for the default camera


def test_several_actors_side_by_side_keep_colour_and_order(renderer, pose):
    cam = renderer.camera
    cam.reset()
    cam.follow(np.array([0.0, 0.0, pose[0, 2]]), None, height=0.9)
    cam.distance = 6.0
    colours = [(0.9, 0.15, 0.1), (0.1, 0.8, 0.15), (0.1, 0.2, 0.95)]
    base = pose - [pose[0, 0], 0.0, 0.0]
    actors = side_by_side([Actor(base, color=c) for c in colours], spacing=1.2)
    img = renderer.render_frame(actors)
    xs = []
    for a, c in zip(actors, colours, strict=True):
        xy, _ = cam.project(a.positions[[3, 6, 9]], W, H)  # the spine
        for x, y in xy.astype(int):
            assert int(np.argmax(img[y, x])) == int(np.argmax(c)), f"spine pixel {img[y, x]} is not {c}"
        xs.append(xy[:, 0].mean())
    assert xs[0] < xs[1] < xs[2]
    empty = renderer.render_frame([])
    assert np.array_equal(img[~_footprint(cam, actors)], empty[~_footprint(cam, actors)])


def test_overlay_text_changes_only_the_panel(renderer, pose):
    renderer.camera.reset()
    actors = [Actor(pose - [pose[0, 0], 0, pose[0, 2]])]
    plain = renderer.render_frame(actors)
    a = renderer.render_frame(actors, Overlay.status(style="old", body="tall", alpha=0.8, fps=60.0, latency_ms=12))
    b = renderer.render_frame(actors, Overlay.status(style="proud", body="short", alpha=0.3, fps=59.0, latency_ms=40))
    changed = np.nonzero(_diff(a, plain) > 0)
    assert changed[0].size > 500
    assert changed[0].max() < H // 2 and changed[1].max() < W // 2  # only the top-left panel
    d_ab = _diff(a, b) > 0
    assert d_ab.sum() > 50 and not d_ab[H // 2:].any()  # other text, other pixels, same place
    warn = renderer.render_frame(actors, Overlay(message="stream stalled"))
    rows = np.nonzero((_diff(warn, plain) > 0).any(1))[0]
    assert rows.size and rows.max() < 40  # the warning plate at the top
    red = warn[rows.min() + 2, W // 2]
    assert red[0] > 150 and red[1] < 100  # on a red plate


def test_labels_are_drawn_above_the_actor(pose):
    with Renderer(W, H, config=RenderConfig(shadows=False, labels=True)) as r:
        p = pose - [pose[0, 0], 0, pose[0, 2]]
        r.camera.follow(np.zeros(3), None, height=0.9)
        plain = r.render_frame([Actor(p)])
        labelled = r.render_frame([Actor(p, label="input")])
        ys, xs = np.nonzero(_diff(labelled, plain) > 0)
        head_xy, _ = r.camera.project(p[15], W, H)
        assert ys.size > 100
        assert ys.max() < head_xy[1]  # above the head
        assert abs(xs.mean() - head_xy[0]) < 20  # centred on the actor


def test_contact_shadows_darken_the_floor_under_the_feet(pose):
    p = pose - [pose[0, 0], 0, pose[0, 2]]
    cam = CameraConfig(yaw=28.0, pitch=35.0, distance=3.5)
    imgs = {}
    for shadows in (False, True):
        with Renderer(W, H, config=RenderConfig(shadows=shadows, labels=False), camera=OrbitCamera(cam)) as r:
            imgs[shadows] = r.render_frame([Actor(p)]).astype(int)
            camera = r.camera
    foot = int(np.argmin(p[[10, 11], 1]))  # the planted toe
    toe = p[[10, 11][foot]]
    ground = np.array([toe[0], 0.0, toe[2]]) + np.array([0.12, 0.0, 0.0])  # beside the foot, on the floor
    (x, y), _ = camera.project(ground, W, H)
    x, y = int(x), int(y)
    lit, dark = imgs[False][y, x].sum(), imgs[True][y, x].sum()
    assert dark < lit - 20, f"floor beside the planted foot: {lit} without shadows, {dark} with"
    far_xy, _ = camera.project(np.array([toe[0] + 3.0, 0.0, toe[2] - 2.0]), W, H)
    fx, fy = np.clip(far_xy.astype(int), 0, [W - 1, H - 1])
    assert imgs[False][fy, fx].sum() == imgs[True][fy, fx].sum()  # no shadow far away


def test_same_input_gives_identical_images(pose):
    actors = side_by_side([Actor(pose, "a"), Actor(pose, "b")])
    ov = Overlay.status(style="old", alpha=0.5)
    with Renderer(W, H, config=RenderConfig(supersample=2)) as r1:
        a = r1.render_frame(actors, ov)
        b = r1.render_frame(actors, ov)
    with Renderer(W, H, config=RenderConfig(supersample=2)) as r2:
        c = r2.render_frame(actors, ov)
    assert np.array_equal(a, b) and np.array_equal(a, c)


def test_non_finite_actor_draws_nothing_and_other_skeletons_draw(renderer, pose):
    renderer.camera.reset()
    empty = renderer.render_frame([])
    bad = pose.copy()
    bad[4] = np.nan
    assert np.array_equal(renderer.render_frame([Actor(bad)]), empty)
    # a 3-joint chain (any parent array) draws too
    chain = Actor(np.array([[0, 0.2, 0], [0, 1.0, 0], [0.4, 1.4, 0]]), parents=(-1, 0, 1))
    assert (_diff(renderer.render_frame([chain]), empty) > 60).sum() > 100
    assert tuple(PARENTS) == Actor(pose).parents


def test_bad_sizes_are_refused():
    from morphostyle.errors import MorphoStyleError

    with pytest.raises(MorphoStyleError):
        Renderer(8, 8)
    with pytest.raises(MorphoStyleError):
        Renderer(64, 64, config=RenderConfig(supersample=9))
