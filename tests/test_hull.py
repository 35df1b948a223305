"""The visual hull: carved from two people's silhouettes, it holds each one's joints, splits them into two
components, gives the floor, and masks the other person out of every view."""

import numpy as np
import pytest

from addon.body.body_mesh import default_body_mesh
from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.body.procedural import crouch, walk
from addon.body.skeleton import default_skeleton
from addon.tracking.hull import carve, choose_component, floor_height, follow_person, keep_component, people
from addon.tracking.observations import silhouette_views
from addon.tracking.synth import read_ground_truth, synthesise

SKELETON = default_skeleton()
FRAMES = 6


@pytest.fixture(scope="module")
def two_people(tmp_path_factory):
    """A walker at x = −0.7 m and a croucher at x = +0.8 m in one 4-camera ring, rendered apart and merged."""
    pytest.importorskip("moderngl")
    from addon.tracking.render import FastRenderer

    rig = default_ring(4, radius=3.5, width=240, height_px=180)
    mesh = default_body_mesh(SKELETON)
    folder = tmp_path_factory.mktemp("hull")
    renderer = FastRenderer()
    truths, views = [], []
    try:
        for name, poses, offset in (("walker", walk(SKELETON, FRAMES, speed=0.6), (-0.7, 0.0)),
                                    ("croucher", crouch(SKELETON, FRAMES), (0.8, 0.3))):
            poses = poses.copy()
            poses[:, :2] += np.array(offset) - poses[:1, :2]
            synthesise(folder / name, poses, SKELETON, mesh, rig, renderer)
            truths.append(read_ground_truth(folder / name))
            views.append(silhouette_views(folder / name, rig))
    finally:
        renderer.release()
    return rig, truths, views


def _covered(points, hull, reach):
    """Share of ``points`` within ``reach`` metres of a hull voxel."""
    distances = np.linalg.norm(points[:, None, :] - hull[None, :, :], axis=-1).min(axis=1)
    return np.mean(distances <= reach)


@pytest.mark.slow
def test_the_hull_holds_each_person_and_splits_them(two_people):
    rig, (walker, croucher), (walker_views, croucher_views) = two_people
    t = FRAMES // 2
    hull = carve(walker_views[t] | croucher_views[t], rig, voxel=0.03)
    found = people(hull, rig, walker_views[t] | croucher_views[t])
    assert len(found) == 2
    near_walker = choose_component(hull, near=walker.joint_positions[t, 0, :2], candidates=found)
    near_croucher = choose_component(hull, near=croucher.joint_positions[t, 0, :2], candidates=found)
    assert {near_walker, near_croucher} == set(found)
    assert choose_component(hull, candidates=found) == found[0]  # by default: the largest
    for truth, k, other in ((walker, near_walker, near_croucher), (croucher, near_croucher, near_walker)):
        joints = truth.joint_positions[t]
        # every joint inside the body lies inside its own component, none inside the other's
        assert _covered(joints, hull.component(k), reach=hull.voxel * 2) > 0.9
        assert _covered(joints, hull.component(other), reach=hull.voxel * 2) == 0
    summary = hull.summary()[near_walker]
    assert summary["z_max"] == pytest.approx(walker.joint_positions[t, :, 2].max(), abs=0.08)
    # the feet are 2–3 px tall at 240×180: a strict hull carves most of them, so its floor sits a few cm high
    assert floor_height(hull, near_walker) == pytest.approx(0.0, abs=0.1)


@pytest.mark.slow
def test_keeping_one_component_masks_the_other_person_out_of_every_view(two_people):
    rig, (walker, _), (walker_views, croucher_views) = two_people
    t = FRAMES // 2
    both = walker_views[t] | croucher_views[t]
    hull = carve(both, rig, voxel=0.03)
    k = choose_component(hull, near=walker.joint_positions[t, 0, :2], candidates=people(hull, rig, both))
    kept = keep_component(both, rig, hull, k)
    only_croucher = croucher_views[t] & ~walker_views[t]
    for c in range(len(rig)):
        assert (kept[c] & walker_views[t][c]).sum() / walker_views[t][c].sum() > 0.97  # the walker stays
        if only_croucher[c].sum() > 50:
            assert (kept[c] & only_croucher[c]).sum() / only_croucher[c].sum() < 0.05  # the croucher goes


def test_bad_views_are_refused():
    rig = default_ring(2, width=80, height_px=60)
    with pytest.raises(InputError, match="need one silhouette per camera .2."):
        carve(np.zeros((3, 60, 80), bool), rig)
    with pytest.raises(InputError, match="the silhouette of cam_1 is 40×30, the camera 80×60"):
        carve([np.zeros((60, 80), bool), np.zeros((30, 40), bool)], rig)
    with pytest.raises(InputError, match="no person-sized component"):
        choose_component(carve(np.zeros((2, 60, 80), bool), rig), candidates=[])


@pytest.mark.slow
def test_following_a_person_keeps_them_and_drops_the_other_in_every_frame(two_people):
    rig, (walker, _), (walker_views, croucher_views) = two_people
    kept, centres = follow_person(walker_views | croucher_views, rig, near=walker.joint_positions[0, 0, :2])
    np.testing.assert_allclose(centres, walker.joint_positions[:, 0, :2], atol=0.15)
    only_croucher = croucher_views & ~walker_views
    assert (kept & only_croucher).sum() < 0.05 * only_croucher.sum()
    assert (kept & walker_views).sum() > 0.97 * walker_views.sum()
