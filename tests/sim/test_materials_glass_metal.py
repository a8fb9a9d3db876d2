"""Glass and metal as the camera sees them (sim.materials v2): the statistics of
docs/simulation.md on a handful of deterministic frames, and determinism."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.camera import CameraIntrinsics, camera_pose  # noqa: E402
from egagrasp.sim.camera import SimCamera  # noqa: E402
from egagrasp.sim.scenes import ScenePlan, build_scene  # noqa: E402
from egagrasp.sim.world import World  # noqa: E402

K = CameraIntrinsics(200, 150, 250.0, 250.0, 99.5, 74.5)
#: test objects of the default kinds, each under its own view (distance, tilt, azimuth)
CASES = [("box_010", (0.5, 0, 0)), ("cyl_030", (0.55, 25, 60)), ("urdf_040", (0.5, 45, 200)),
         ("box_100", (0.6, 0, 90)), ("cyl_120", (0.5, 35, 300)), ("urdf_210", (0.45, 15, 150))]


@pytest.fixture(scope="module")
def frames():
    """material → [(frame, object mask, background rgb rendered without the object, tilt)]"""
    out = {}
    with World() as w:
        for material in ("transparent", "specular", "opaque"):
            rows = []
            for i, (name, (d, tilt, az)) in enumerate(CASES):
                scene = build_scene(w, ScenePlan(i, 5, "isolated", [name], [material]),
                                    settle_time=0.8)
                (b,) = scene.bodies
                cam = SimCamera(K, camera_pose(d, tilt, az, tuple(w.position(b) * [1, 1, 0])),
                                renderer="tiny")
                f = cam.capture(w, scene.materials, np.random.default_rng(100 + i))
                pos, orn = w.p.getBasePositionAndOrientation(b)
                w.p.resetBasePositionAndOrientation(b, [5, 5, -5], [0, 0, 0, 1])
                bg_rgb = cam.render_raw(w)[0]
                w.p.resetBasePositionAndOrientation(b, pos, orn)
                rows.append((f, f.seg == b, bg_rgb, tilt, cam.table_depth()))
            out[material] = rows
    return out


def _depth_classes(f, m):
    d, p = f.depth[m], f.perfect_depth[m]
    hole = np.isnan(d)
    behind = ~hole & (d - p > 0.01)  # farther than the surface: the background through it
    surface = ~hole & (np.abs(d - p) <= 0.01)
    return hole.mean(), behind.mean(), surface.mean()


def test_glass_depth_holes_and_background_through_the_object(frames):
    stats = []
    for f, m, _, tilt, table in frames["transparent"]:
        hole, behind, surface = _depth_classes(f, m)
        stats.append((hole, behind, surface))
        assert 0.35 <= hole <= 0.75 and 0.15 <= behind <= 0.55 and 0.02 <= surface <= 0.25, \
            (hole, behind, surface)
        if tilt == 0:  # what shows through is the table behind: its plane's depth (a flat
            d = f.depth[m]  # table seen straight down is the same depth after refraction)
            sel = np.isfinite(d) & (d - f.perfect_depth[m] > 0.01)
            np.testing.assert_allclose(d[sel], table[m][sel], atol=0.008)
        off = ~m & np.isfinite(table)  # the table around it keeps its depth
        assert np.isnan(f.depth[off]).mean() < 0.02
    hole, behind, surface = np.mean(stats, axis=0)
    assert 0.45 <= hole <= 0.65 and 0.25 <= behind <= 0.45 and surface <= 0.2


def test_glass_colour_is_the_background_through_it_with_visible_edges(frames):
    for f, m, bg, _, _ in frames["transparent"]:
        core = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        rim = m & ~(cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
        seen = np.abs(f.rgb[core].astype(float) - bg[core]).mean()
        painted = np.abs(f.clean_rgb[core].astype(float) - bg[core]).mean()
        assert seen < 0.6 * painted, (seen, painted)  # see-through, tinted, refracted
        assert seen > 5  # not invisible: tint, refraction, reflections
        assert np.abs(f.rgb[rim].astype(float) - bg[rim]).mean() > 50  # the outline
        assert (f.rgb[m].min(1) >= 240).mean() <= 0.1  # highlights are small


def test_metal_highlights_saturate_and_are_depth_holes(frames):
    sats = []
    for (f, m, _, _, table), (fo, mo, _, _, _) in zip(frames["specular"], frames["opaque"],
                                                       strict=True):
        white = f.rgb[m].min(1) >= 240
        sats.append(white.mean())
        assert 0.02 <= white.mean() <= 0.15, white.mean()
        assert (fo.rgb[mo].min(1) >= 240).mean() < 0.005  # the same object, opaque: none
        # a saturated spot blinds the stereo matcher: (almost) every one is a hole
        assert np.isnan(f.depth[m][white]).mean() >= 0.95
        hole, _, surface = _depth_classes(f, m)
        assert 0.15 <= hole <= 0.45 and surface >= 0.5, (hole, surface)
        assert hole > 5 * np.isnan(f.depth[~m & np.isfinite(table)]).mean()
    assert 0.03 <= np.mean(sats) <= 0.1


def _capture(names, materials, index):
    with World() as w:
        scene = build_scene(w, ScenePlan(index, 8, "nonclutter", names, materials),
                            settle_time=0.6)
        cam = SimCamera(K, camera_pose(0.55, 30, 40, (0.0, 0.0, 0.0)), renderer="tiny")
        return cam.capture(w, scene.materials, np.random.default_rng(index))


def test_the_same_scene_seed_renders_the_same_arrays(tmp_path, monkeypatch):
    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path))
    names = ["thin_000", "thin_070", "box_010", "cyl_030"]
    mats = ["transparent", "specular", "specular", "transparent"]
    a, b = _capture(names, mats, 3), _capture(names, mats, 3)
    for key in ("rgb", "depth", "perfect_depth", "seg"):
        assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), key
    c = _capture(names, mats, 4)  # another seed: other noise, holes and highlights
    assert not np.array_equal(a.depth, c.depth, equal_nan=True)
