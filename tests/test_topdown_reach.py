"""``Workspace(reach_m=…)`` (issue 26): the view limited to a square of table around the point
under the image centre, instead of running out to the far floor of an oblique camera.

Checked: on a rendered table the square is centred on the point the camera looks at (within
1 map pixel) and is 2·reach wide (within 2 px, the 0.2/99.8 % footprint bounds); it is the
same view as the equivalent ``box_m``; on the 10 shared Cornell images 0.4 m keeps every
labelled grasp centre inside the allowed region of a much smaller view and the frame
protocol's accuracy does not fall.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics, camera_pose
from egagrasp.topdown import Workspace, range_to_z, topdown_view


def _flat_table(k: CameraIntrinsics, T_world_camera: np.ndarray) -> np.ndarray:
    """z-depth of the table world z = 0 seen from ``T_world_camera``."""
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.shape)], -1)
    rays_w = rays @ T_world_camera[:3, :3].T
    t = -T_world_camera[2, 3] / rays_w[..., 2]
    return np.where(t > 0, t, np.nan).astype(np.float32)


@pytest.mark.parametrize("tilt", [0.0, 30.0, 50.0])
def test_the_reach_square_is_centred_under_the_image_centre(tilt):
    k = CameraIntrinsics(640, 480, 550.0, 550.0, 319.5, 239.5)
    T = camera_pose(0.7, tilt_deg=tilt, azimuth_deg=15.0)  # looks at the world origin
    depth = _flat_table(k, T)
    reach, res = 0.12, 0.0025
    full = topdown_view(depth, k, resolution=res)
    view = topdown_view(depth, k, resolution=res, workspace=Workspace(reach_m=reach))
    assert view.shape[0] < full.shape[0] or tilt == 0.0
    margin = 8
    for side in view.shape:  # 2·reach of table plus the margins
        assert abs((side - 1 - 2 * margin) * res - 2 * reach) <= 2 * res
    # the map's centre, on the table, is the point the image centre sees (world origin)
    h, w = view.shape
    p_camera = view.to_camera(np.array([(w - 1) / 2]), np.array([(h - 1) / 2]), np.zeros(1))
    p_world = T[:3, :3] @ p_camera[0] + T[:3, 3]
    assert np.hypot(p_world[0], p_world[1]) <= res


def test_reach_is_the_equivalent_table_box():
    from egagrasp import topdown

    k = CameraIntrinsics(640, 480, 550.0, 550.0, 319.5, 239.5)
    T = camera_pose(0.7, tilt_deg=40.0, azimuth_deg=-20.0)
    depth = _flat_table(k, T)
    depth[200:260, 300:360] -= 0.03  # something on the table
    a = topdown_view(depth, k, workspace=Workspace(reach_m=0.1), ground="local")
    xc, yc = topdown._centre_on_plane(k, depth.shape, a.plane, a.axes)
    b = topdown_view(depth, k, workspace=Workspace(box_m=(xc - 0.1, yc - 0.1, xc + 0.1,
                                                          yc + 0.1)), ground="local")
    assert a.shape == b.shape
    np.testing.assert_array_equal(a.origin, b.origin)
    np.testing.assert_array_equal(a.height, b.height)
    np.testing.assert_array_equal(a.allowed, b.allowed)


def test_bad_reach_and_a_camera_looking_past_the_table_are_refused():
    with pytest.raises(ValueError, match="reach_m"):
        Workspace(reach_m=0.0)
    with pytest.raises(ValueError, match="reach_m"):
        Workspace(reach_m=float("nan"))
    # principal point near the bottom: the optical axis 10° below the horizon, the image
    # centre's ray 12° above it; only the bottom rows of the frame see the table
    k = CameraIntrinsics(640, 480, 550.0, 550.0, 319.5, 460.0)
    T = camera_pose(0.5, tilt_deg=80.0)
    depth = _flat_table(k, T)
    depth[depth > 3.0] = np.nan
    with pytest.raises(ValueError, match="does not meet"):
        topdown_view(depth, k, workspace=Workspace(reach_m=0.2))


def test_cornell_reach_keeps_every_label_in_a_smaller_view(samples):
    from egagrasp.data.cornell import CornellDataset
    from egagrasp.preprocessing import topdown_preprocessing

    ds = CornellDataset(samples / "cornell", topdown_preprocessing("d"), cache=False)
    k = CameraIntrinsics.from_dict(CornellDataset.default_camera)
    assert len(ds) == 10
    for i in range(len(ds)):
        raw = ds.load_raw(i)
        full = topdown_view(raw.depth, k, depth_is_range=True, ground="local")
        view = topdown_view(raw.depth, k, depth_is_range=True, ground="local",
                            workspace=Workspace(reach_m=0.4))
        assert view.shape[0] * view.shape[1] < 0.35 * full.shape[0] * full.shape[1]
        g = view.grasps_from_source(raw.grasps, view.label_heights(
            raw.grasps, range_to_z(raw.depth, k)))
        u, v = np.rint(g[:, 0]).astype(int), np.rint(g[:, 1]).astype(int)
        h, w = view.shape
        assert ((u >= 0) & (u < w) & (v >= 0) & (v < h)).all(), ds.item_ids[i]
        assert view.allowed[v, u].all(), ds.item_ids[i]


def test_evaluate_with_reach_does_not_lower_the_cornell_score(samples, capsys):
    from egagrasp.cli.main import main

    scores = {}
    for extra in ([], ["--reach", "0.4"]):
        rc = main(["evaluate", "--dataset", "cornell", "--root", str(samples / "cornell"),
                   "--split", "all", "--top-k", "5", "--json", *extra])
        out = capsys.readouterr().out
        assert rc == 0
        scores[bool(extra)] = json.loads(out)["correct"]
    assert scores[True] >= scores[False]


def test_a_workspace_needs_the_frame_protocol_of_a_camera_aware_model(samples):
    from egagrasp import models
    from egagrasp.data.cornell import CornellDataset
    from egagrasp.engine.evaluate import evaluate

    net = models.open_model("ggcnn2-dr", log=None)
    ds = CornellDataset(samples / "cornell", net.preprocessing, cache=False)
    with pytest.raises(ValueError, match="protocol 'frame'"):
        evaluate(net, ds, [0], protocol="crop", workspace=Workspace(reach_m=0.4))
