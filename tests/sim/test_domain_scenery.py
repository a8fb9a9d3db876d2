"""Raised-edge scenery of the randomised domain (boards, tray rims, mats, a low floor): its
geometry, its probabilities, and that it never intersects an object."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from egagrasp.sim.domain import (
    BIN_XY,
    DOMAIN_VERSION,
    REACH,
    SCENERY_KINDS,
    TABLE_XY,
    draw_domain,
)

RAISED = ("board", "tray rim", "mat")


def _rect(box):
    (hx, hy, hz), (x, y, z), _ = box
    return (x - hx, y - hy, x + hx, y + hy), (z - hz, z + hz)


def _overlap(a, b, tol: float = 1e-9) -> bool:
    return (a[0] < b[2] - tol and b[0] < a[2] - tol and a[1] < b[3] - tol
            and b[1] < a[3] - tol)


def _beyond(q, f, side: int) -> bool:
    """Does rectangle ``q`` lie beyond side ``side`` (+x, −x, +y, −y) of ``f``, facing it
    (a covered side; not a corner piece)?"""
    x0, y0, x1, y1 = f
    return [q[0] >= x1 and q[1] < y1 and q[3] > y0, q[2] <= x0 and q[1] < y1 and q[3] > y0,
            q[1] >= y1 and q[0] < x1 and q[2] > x0,
            q[3] <= y0 and q[0] < x1 and q[2] > x0][side]


def _random_footprints(rng):
    out = []
    for _ in range(int(rng.integers(1, 5))):
        cx, cy = rng.uniform(-0.18, 0.18, 2)
        hx, hy = rng.uniform(0.005, 0.12, 2)
        out.append((cx - hx, cy - hy, cx + hx, cy + hy))
    return out


def test_scenery_keeps_clear_of_the_objects_and_stays_on_the_table():
    n_raised = collections.Counter()
    for seed in range(1500):
        rng = np.random.default_rng(seed)
        fps = _random_footprints(rng)
        centre = np.mean([[(a + c) / 2, (b + d) / 2] for a, b, c, d in fps], axis=0)
        dom = draw_domain(np.random.default_rng(seed + 10**6), (*centre, 0.0), len(fps),
                          footprints=fps)
        assert len(dom.scenery) == len(dom.scenery_kind)
        assert set(dom.scenery_kind) <= set(SCENERY_KINDS)
        for box, role in zip(dom.scenery, dom.scenery_kind, strict=True):
            (r, (z0, z1)) = _rect(box)
            if role in ("floor", "low floor"):
                assert z1 <= 0.0  # below the table top: the objects' support is untouched
                continue
            assert z0 >= 0.0, role  # standing on the table (or on a board/mat)
            for f in fps:  # never where an object is (a 5 mm margin round its AABB)
                grown = (f[0] - 0.004, f[1] - 0.004, f[2] + 0.004, f[3] + 0.004)
                assert not _overlap(r, grown), (seed, role, r, f)
            if role in RAISED:
                n_raised[role] += 1
                assert not _overlap(r, BIN_XY), (seed, role)  # out of the gripper's bin
                assert (TABLE_XY[0] - 1e-9 <= r[0] and r[2] <= TABLE_XY[2] + 1e-9
                        and TABLE_XY[1] - 1e-9 <= r[1] and r[3] <= TABLE_XY[3] + 1e-9)
    assert min(n_raised[r] for r in RAISED) > 100


def test_without_footprints_it_keeps_clear_of_where_objects_can_be():
    for seed in range(600):
        n = 1 + seed % 3
        centre = (0.02, -0.03, 0.0) if n == 1 else (0.05, 0.05, 0.0)
        dom = draw_domain(np.random.default_rng(seed), centre, n)
        # one object: within REACH of its CoM; several: CoMs within ±0.18 m of the origin
        k = ((centre[0] - REACH, centre[1] - REACH, centre[0] + REACH, centre[1] + REACH)
             if n == 1 else (-0.18 - REACH, -0.18 - REACH, 0.18 + REACH, 0.18 + REACH))
        for box, role in zip(dom.scenery, dom.scenery_kind, strict=True):
            if role not in ("floor", "low floor"):
                assert not _overlap(_rect(box)[0], k), (seed, role)


def test_probabilities_and_sizes_are_the_documented_ones():
    n = 4000
    seen = collections.Counter()
    two_sided, heights = 0, collections.defaultdict(list)
    fps = [(-0.04, -0.05, 0.05, 0.03)]
    for seed in range(n):
        dom = draw_domain(np.random.default_rng(seed), (0.0, 0.0, 0.0), 1, footprints=fps)
        roles = set(dom.scenery_kind)
        seen.update(roles)
        for box, role in zip(dom.scenery, dom.scenery_kind, strict=True):
            _, (z0, z1) = _rect(box)
            heights[role].append(z1 if role == "low floor" else z1 - z0)
        if "board" in roles:  # an L: boards beyond two sides of the objects
            rects = [_rect(b)[0] for b, r in zip(dom.scenery, dom.scenery_kind, strict=True)
                     if r == "board"]
            sides = sum(any(_beyond(q, fps[0], side) for q in rects) for side in range(4))
            assert sides in (1, 2)
            two_sided += sides == 2
    p = {k: v / n for k, v in seen.items()}
    expect = {"floor": 0.6 * 0.6, "low floor": 0.6 * 0.4, "board": 0.3, "tray rim": 0.2,
              "bin wall": 0.25, "mat": 0.35 * (0.3 + 0.25), "block": 0.4}
    for role, q in expect.items():
        assert p.get(role, 0.0) == pytest.approx(q, abs=0.025), (role, p.get(role))
    assert two_sided / seen["board"] == pytest.approx(0.35, abs=0.05)
    lo_hi = {"low floor": (-0.03, -0.01), "board": (0.01, 0.03), "tray rim": (0.01, 0.03),
             "mat": (0.002, 0.005), "bin wall": (0.05, 0.15)}
    for role, (lo, hi) in lo_hi.items():
        h = np.asarray(heights[role])
        assert lo - 1e-9 <= h.min() and h.max() <= hi + 1e-9, role
        assert h.min() < lo + 0.1 * (hi - lo) and h.max() > hi - 0.1 * (hi - lo), role


def test_footprints_only_move_the_scenery_and_the_version_is_recorded():
    for seed in range(50):
        a = draw_domain(np.random.default_rng(seed), (0.0, 0.0, 0.0), 1).to_dict()
        b = draw_domain(np.random.default_rng(seed), (0.0, 0.0, 0.0), 1,
                        footprints=[(-0.02, -0.02, 0.02, 0.03)]).to_dict()
        for key in a:
            if key not in ("scenery", "scenery_kind"):
                assert a[key] == b[key], key
        assert a["version"] == DOMAIN_VERSION == 2


# ------------------------------------------------------------------------- with physics


def _scenes_with(roles_wanted, layouts, kinds, tries=400):
    """Scene plans whose domain (drawn from their seed, with a guess of the objects'
    footprints) holds each wanted scenery role — found without physics."""
    from egagrasp.sim.scenes import plan_scene

    found = {}
    for i in range(tries):
        layout = layouts[i % len(layouts)]
        plan = plan_scene(i, seed=9, layout=layout, split="test", kinds=kinds)
        guess = [(-0.05, -0.05, 0.05, 0.05)] if layout != "nonclutter" else \
            [(-0.16, -0.16, 0.16, 0.16)]  # where the objects will about be
        dom = draw_domain(plan.rng("domain"), (0.0, 0.0, 0.0), len(plan.objects),
                          footprints=guess)
        for role in set(dom.scenery_kind) & set(roles_wanted):
            found.setdefault((role, layout), plan)
        if len(found) == len(roles_wanted) * len(layouts):
            break
    return list({id(p): p for p in found.values()}.values())


def test_scenery_added_to_built_scenes_never_touches_an_object():
    pytest.importorskip("pybullet")
    from egagrasp.sim.domain import object_footprints
    from egagrasp.sim.scenes import build_scene
    from egagrasp.sim.world import World

    plans = _scenes_with(("board", "tray rim", "mat", "low floor"),
                         ("isolated", "nonclutter", "clutter"),
                         kinds=("thin", "box", "cyl", "can"))
    assert len(plans) >= 6
    checked = collections.Counter()
    with World() as w:
        for n, plan in enumerate(plans):
            for with_footprints in (True, False) if n < 3 else (True,):
                scene = build_scene(w, plan, settle_time=0.6)
                if not scene.bodies:
                    continue
                c = np.mean([w.position(b) for b in scene.bodies], axis=0)
                fps = object_footprints(w, scene.bodies) if with_footprints else None
                dom = draw_domain(plan.rng("domain"), (float(c[0]), float(c[1]), 0.0),
                                  len(scene.bodies), footprints=fps)
                state = w.save_state()
                w.step(60)  # 0.25 s without the scenery ...
                free = [w.pose(b) for b in scene.bodies]
                w.restore_state(state)
                boxes = [w.add_box(tuple(h), tuple(p), mass=0.0, rgba=tuple(rgba),
                                   register=False) for h, p, rgba in dom.scenery]
                for box, role in zip(boxes, dom.scenery_kind, strict=True):
                    for b in scene.bodies:  # nothing within 2 mm, let alone inside
                        assert not w.p.getClosestPoints(b, box, 0.002), (plan.index, role)
                    checked[role] += 1
                w.step(60)  # ... and with it: an intersecting box would push objects away
                for b, T in zip(scene.bodies, free, strict=True):
                    assert np.abs(w.pose(b)[:3, 3] - T[:3, 3]).max() < 5e-4, plan.index
                w.remove_state(state)
    assert all(checked[r] > 0 for r in ("board", "tray rim", "mat", "low floor")), checked


def test_a_board_shows_its_thickness_as_a_depth_step():
    pytest.importorskip("pybullet")
    from egagrasp.camera import CameraIntrinsics, camera_pose
    from egagrasp.sim.camera import SimCamera
    from egagrasp.sim.world import World

    fps = [(-0.03, -0.03, 0.03, 0.03)]
    for seed in range(300):
        dom = draw_domain(np.random.default_rng(seed), (0.0, 0.0, 0.0), 1, footprints=fps)
        if "board" in dom.scenery_kind and "block" not in dom.scenery_kind:
            break
    edges = []  # (distance from the objects, point on the edge, board thickness)
    for (h, p, _), r in zip(dom.scenery, dom.scenery_kind, strict=True):
        if r == "board":
            (hx, hy, hz), (x, y, _) = h, p
            cy, cx = np.clip(0.0, y - hy, y + hy), np.clip(0.0, x - hx, x + hx)
            edges += [(abs(x - hx), (x - hx, cy), 2 * hz), (abs(x + hx), (x + hx, cy), 2 * hz),
                      (abs(y - hy), (cx, y - hy), 2 * hz), (abs(y + hy), (cx, y + hy), 2 * hz)]
    _, edge, thickness = min(edges)
    k = CameraIntrinsics(160, 120, 200.0, 200.0, 79.5, 59.5)
    with World() as w:
        for h, p, rgba in dom.scenery:
            w.add_box(tuple(h), tuple(p), mass=0.0, rgba=tuple(rgba), register=False)
        # straight down at the board's edge nearest the objects, 0.5 m above it
        cam = SimCamera(k, camera_pose(0.5, 0.0, 0.0, (*edge, 0.0)), noise=None,
                        renderer="tiny")
        d = cam.capture(w, {}).perfect_depth
    # patches 15 px (3.75 cm) either side of the centre pixel: board on one, table on the other
    patches = [np.median(d[55:65, 60:70]), np.median(d[55:65, 90:100]),
               np.median(d[40:50, 75:85]), np.median(d[70:80, 75:85])]
    assert 0.010 <= thickness <= 0.030
    assert max(abs(patches[0] - patches[1]), abs(patches[2] - patches[3])) == \
        pytest.approx(thickness, abs=0.002)
    assert np.median(d) == pytest.approx(0.5, abs=0.035)  # the edge is in the middle


def test_version_2_draws_everything_but_the_scenery_as_version_1_did():
    """Recorded from the version-1 code (git HEAD before the raised edges): the camera
    azimuth, the texture seed and the sensor's bend of scenes 0–3 (two objects)."""
    v1 = {0: (140.01171263247736, 704750837, 0.0036110226304275905),
          1: (41.71162048947731, 1803631832, 0.011278209917187181),
          2: (213.63966639212623, 1507425022, -0.0022429824557871243),
          3: (335.3269877068876, 825886285, -0.009819534875897812)}
    for seed, (azimuth, texture_seed, bend) in v1.items():
        d = draw_domain(np.random.default_rng(seed), (0.0, 0.0, 0.0), 2)
        assert (d.azimuth_deg, d.texture_seed, d.sensor["bend"]) == (azimuth, texture_seed,
                                                                     bend)


def test_the_block_never_stands_between_a_tilted_camera_and_the_objects():
    from egagrasp.camera import camera_pose

    n_blocks = 0
    for seed in range(1500):
        dom = draw_domain(np.random.default_rng(seed), (0.02, 0.01, 0.0), 1,
                          footprints=[(-0.03, -0.04, 0.07, 0.06)])
        if dom.tilt_deg <= 15.0:
            continue
        T = camera_pose(dom.distance, dom.tilt_deg, dom.azimuth_deg, dom.target)
        to_cam = T[:2, 3] - np.asarray(dom.target[:2])
        to_cam /= np.linalg.norm(to_cam)
        for (_, p, _), role in zip(dom.scenery, dom.scenery_kind, strict=True):
            if role == "block":
                n_blocks += 1
                to_block = np.asarray(p[:2]) - (0.02, 0.01)
                assert to_block @ to_cam / np.linalg.norm(to_block) <= 0.5 + 1e-9, seed
    assert n_blocks > 300
