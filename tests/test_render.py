"""Renderers: fast (moderngl) vs Blender Workbench agreement, boxes, mosaics, depth, distortion, bad input."""

import numpy as np
import pytest

from addon.body.body_mesh import default_body_mesh, tracking_body_mesh
from addon.body.cameras import Camera, CameraRig, default_ring
from addon.body.errors import InputError
from addon.body.skeleton import default_skeleton
from addon.body.skinning import skin
from addon.tracking.render import FastRenderer, closed_outward, pinhole_vertices, posed_vertices, view_boxes

bpy = pytest.importorskip("bpy")

from addon.blender.render_backend import BlenderRenderer, read_exr_channels

pytestmark = pytest.mark.bpy

SKELETON = default_skeleton()
MESH = default_body_mesh(SKELETON)


@pytest.fixture(scope="module")
def fast():
    renderer = FastRenderer()
    yield renderer
    renderer.release()


@pytest.fixture(scope="module")
def blender():
    renderer = BlenderRenderer()
    yield renderer
    renderer.close()


def ring(width, height):
    return default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=width, height_px=height)


def random_vertices(n, seed):
    poses = SKELETON.sample_poses(n, np.random.default_rng(seed))
    poses[:, 2] = 0.95
    return posed_vertices(poses, None, MESH, SKELETON)


def iou(a, b):
    return (a & b).sum(axis=(-2, -1)) / np.maximum((a | b).sum(axis=(-2, -1)), 1)


@pytest.mark.slow
@pytest.mark.parametrize("width, height", [(160, 120), (320, 240)])
def test_fast_backend_agrees_with_blender_workbench(fast, blender, width, height):
    rig = ring(width, height)
    vertices = random_vertices(6, seed=width)
    ours = fast.render_vertices(vertices, MESH.triangles, rig, depth=True)
    theirs = blender.render_vertices(vertices, MESH.triangles, rig, depth=True)
    scores = iou(ours.silhouettes, theirs.silhouettes)
    assert np.median(scores) >= 0.97 and np.percentile(scores, 5) >= 0.93
    both = ours.silhouettes & theirs.silhouettes
    assert np.median(np.abs(ours.depth[both] - theirs.depth[both])) < 0.01
    assert np.all(np.isinf(ours.depth[~ours.silhouettes])) and np.all(np.isinf(theirs.depth[~theirs.silhouettes]))


def test_depth_is_the_camera_frame_z_of_a_plane_facing_the_camera(fast, blender):
    camera = Camera.look_at("front", (0, -3, 1), (0, 0, 1), width=64, height=48, fov_deg=40)
    square = np.array([[-0.5, 0, 0.5], [0.5, 0, 0.5], [0.5, 0, 1.5], [-0.5, 0, 1.5]], dtype=np.float32)
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    for renderer in (fast, blender):
        result = renderer.render_vertices(square[None], triangles, CameraRig([camera]), depth=True)
        covered = result.silhouettes[0, 0]
        corners = camera.project(square)
        inside = ((np.arange(64) >= corners[:, 0].min()) & (np.arange(64) <= corners[:, 0].max()))[None] & \
                 ((np.arange(48) >= corners[:, 1].min()) & (np.arange(48) <= corners[:, 1].max()))[:, None]
        assert np.array_equal(covered, inside)  # pixel centres inside the projected square
        assert np.allclose(result.depth[0, 0][covered], 3.0, atol=1e-4)


def test_mosaic_tiles_are_independent_of_batching(fast):
    rig = ring(160, 120)
    vertices = random_vertices(7, seed=1)
    together = fast.render_vertices(vertices, MESH.triangles, rig, depth=True)
    small = FastRenderer(max_mosaic=400)  # 2×3 tiles per mosaic: several draws per view
    try:
        split = small.render_vertices(vertices, MESH.triangles, rig, depth=True)
    finally:
        small.release()
    alone = fast.render_vertices(vertices[3:4], MESH.triangles, rig, depth=True)
    assert np.array_equal(together.silhouettes, split.silhouettes)
    # float32 interpolation at other window positions: within 0.2 mm at grazing pixels
    np.testing.assert_allclose(together.depth, split.depth, atol=2e-4)
    assert np.array_equal(together.silhouettes[3], alone.silhouettes[0])
    again = fast.render_vertices(vertices, MESH.triangles, rig, depth=True)
    assert np.array_equal(together.depth, again.depth)  # deterministic


@pytest.mark.slow
def test_boxes_crop_the_full_render_in_both_backends(fast, blender):
    rig = ring(160, 120)
    vertices = random_vertices(2, seed=2)
    boxes = np.array([[40, 10, 120, 110], [0, 0, 160, 120], [50.5, 20.2, 99.6, 80], [150, 100, 200, 200]])
    clipped = view_boxes(rig, boxes)
    assert clipped.tolist()[2:] == [[50, 20, 100, 80], [150, 100, 160, 120]]
    odd = default_ring(4, width=97, height_px=61)  # sizes where border × size falls just short in float32
    odd_boxes = np.array([[1, 0, 25, 29], [7, 45, 16, 53], [13, 1, 97, 60], [2, 57, 14, 61]])
    for renderer in (fast, blender):
        full = renderer.render_vertices(vertices, MESH.triangles, odd)
        cropped = renderer.render_vertices(vertices, MESH.triangles, odd, boxes=odd_boxes)
        for c, (x0, y0, x1, y1) in enumerate(odd_boxes):
            assert np.array_equal(cropped.silhouettes[:, c, :y1 - y0, :x1 - x0], full.silhouettes[:, c, y0:y1, x0:x1])
    for renderer in (fast, blender):
        full = renderer.render_vertices(vertices, MESH.triangles, rig, depth=True)
        cropped = renderer.render_vertices(vertices, MESH.triangles, rig, depth=True, boxes=boxes)
        assert cropped.silhouettes.shape == (2, 4, 120, 160)
        for c, (x0, y0, x1, y1) in enumerate(clipped):
            h, w = cropped.sizes[c]
            assert (h, w) == (y1 - y0, x1 - x0)
            assert np.array_equal(cropped.silhouettes[:, c, :h, :w], full.silhouettes[:, c, y0:y1, x0:x1])
            assert not cropped.silhouettes[:, c, h:].any() and not cropped.silhouettes[:, c, :, w:].any()
            np.testing.assert_allclose(cropped.depth[:, c, :h, :w], full.depth[:, c, y0:y1, x0:x1], atol=1e-4)


def test_lens_distortion_is_applied_at_the_vertices_in_both_backends(fast, blender):
    base = ring(160, 120)[0]
    camera = Camera(base.name, 160, 120, base.K, [-0.25, 0.08, 0.002, -0.001, 0.0], base.R, base.t)
    rig = CameraRig([camera])
    vertices = random_vertices(3, seed=3)
    ours = fast.render_vertices(vertices, MESH.triangles, rig, depth=True)
    theirs = blender.render_vertices(vertices, MESH.triangles, rig, depth=True)
    assert np.median(iou(ours.silhouettes, theirs.silhouettes)) >= 0.97
    pinhole = CameraRig([Camera(base.name, 160, 120, base.K, np.zeros(5), base.R, base.t)])
    moved = np.stack([pinhole_vertices(camera, v) for v in vertices])
    assert not np.array_equal(ours.silhouettes, fast.render_vertices(vertices, MESH.triangles, pinhole).silhouettes)
    assert np.median(iou(ours.silhouettes, fast.render_vertices(moved, MESH.triangles, pinhole).silhouettes)) > 0.99


def test_cameras_of_different_sizes_share_one_padded_array(fast):
    small = ring(160, 120)[1].scaled(80, 60)
    rig = CameraRig([ring(160, 120)[0], small])
    result = fast.render_vertices(random_vertices(1, seed=4), MESH.triangles, rig)
    assert result.silhouettes.shape == (1, 2, 120, 160)
    assert result.sizes.tolist() == [[120, 160], [60, 80]]
    assert result.silhouettes[0, 1, :60, :80].any() and not result.silhouettes[0, 1, 60:].any()


@pytest.mark.slow
def test_blender_worker_processes_render_the_same_images(blender):
    rig = CameraRig([ring(160, 120)[0]])
    vertices = random_vertices(3, seed=5)
    pool = BlenderRenderer(workers=2)
    try:
        spread = pool.render_vertices(vertices, MESH.triangles, rig, depth=True)
    finally:
        pool.close()
    here = blender.render_vertices(vertices, MESH.triangles, rig, depth=True)
    assert np.array_equal(spread.silhouettes, here.silhouettes)
    np.testing.assert_allclose(spread.depth, here.depth)


def test_render_poses_skins_the_mesh_and_culls_only_closed_meshes(fast):
    assert closed_outward(MESH.rest_vertices, MESH.triangles)
    assert not closed_outward(MESH.rest_vertices, MESH.triangles[:-1])
    assert not closed_outward(MESH.rest_vertices, MESH.triangles[:, ::-1])
    rig = ring(160, 120)
    poses = SKELETON.sample_poses(2, np.random.default_rng(6))
    poses[:, 2] = 0.95
    by_pose = fast.render(poses, None, MESH, SKELETON, rig, depth=True)
    open_mesh = fast.render_vertices(posed_vertices(poses, None, MESH, SKELETON), MESH.triangles[:, ::-1], rig,
                                     depth=True)  # inward faces: drawn without culling, same images
    assert np.array_equal(by_pose.silhouettes, open_mesh.silhouettes)
    covered = by_pose.silhouettes
    assert np.median(np.abs(by_pose.depth[covered] - open_mesh.depth[covered])) < 1e-5


def test_xor_counts_equal_the_mismatch_of_the_rendered_silhouettes(fast):
    rig = ring(320, 240)
    rng = np.random.default_rng(4)
    poses = SKELETON.sample_poses(40, rng)
    poses[:, 2] = 0.95
    boxes = np.array([[100, 0, 225, 240], [90, 20, 230, 200], [0, 0, 0, 0], [150, 100, 320, 240]])
    observed = [(rng.random((y1 - y0, x1 - x0)) < 0.2).astype(np.uint8) for x0, y0, x1, y1 in boxes]
    silhouettes = fast.render(poses, None, MESH, SKELETON, rig, boxes=boxes).silhouettes
    expected = np.stack([(silhouettes[:, c, :y1 - y0, :x1 - x0] ^ (observed[c] > 0)).sum(axis=(1, 2))
                         for c, (x0, y0, x1, y1) in enumerate(boxes)], axis=1)
    counts = fast.xor_counts(poses, None, MESH, SKELETON, rig, boxes, observed)
    assert np.array_equal(counts, expected) and counts[:, 2].max() == 0 and expected[:, 0].min() > 0
    with pytest.raises(InputError, match="observed crop"):
        fast.xor_counts(poses, None, MESH, SKELETON, rig, boxes, observed[::-1])


@pytest.mark.slow
def test_worker_processes_share_the_views_and_give_the_same_counts(fast):
    rig = ring(320, 240)
    rng = np.random.default_rng(6)
    poses = SKELETON.sample_poses(30, rng)
    poses[:, 2] = 0.95
    boxes = np.array([[100, 0, 225, 240], [90, 20, 230, 200], [0, 0, 320, 240], [150, 100, 320, 240]])
    observed = [(rng.random((y1 - y0, x1 - x0)) < 0.2).astype(np.uint8) for x0, y0, x1, y1 in boxes]
    pooled = FastRenderer(workers=1)
    try:
        # 20 poses, then 30 (the shared vertex file grows), then one (counted in-process)
        for part in (slice(0, 20), slice(None), slice(0, 1)):
            assert np.array_equal(pooled.xor_counts(poses[part], None, MESH, SKELETON, rig, boxes, observed),
                                  fast.xor_counts(poses[part], None, MESH, SKELETON, rig, boxes, observed))
    finally:
        pooled.release()


@pytest.mark.slow
def test_tracking_mesh_keeps_the_silhouettes_of_the_default_body(fast):
    rig = ring(320, 240)
    poses = SKELETON.sample_poses(60, np.random.default_rng(5))
    poses[:, 2] = 0.95
    coarse = tracking_body_mesh(SKELETON)
    fine = fast.render(poses, None, MESH, SKELETON, rig).silhouettes
    ours = fast.render(poses, None, coarse, SKELETON, rig).silhouettes
    assert len(coarse.triangles) * 5 <= len(MESH.triangles)
    assert np.median(iou(ours, fine)) >= 0.95


def test_bad_boxes_and_exr_files_raise_input_errors(fast, tmp_path):
    rig = ring(160, 120)
    with pytest.raises(InputError, match="boxes"):
        fast.render_vertices(random_vertices(1, seed=7), MESH.triangles, rig, boxes=[[0, 0, 10, 10]])
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr")
    with pytest.raises(InputError, match="OpenEXR"):
        read_exr_channels(bad)


def test_posed_vertices_follow_other_bone_lengths():
    """The mesh is fitted to the lengths it is posed at (rest_fit): a subject ×1.1 posed with the
    default body equals the body generated at ×1.1; unfitted, the hands sat 9 cm off."""
    poses = SKELETON.sample_poses(6, np.random.default_rng(8))
    taller = SKELETON.default_lengths * 1.1
    fitted = posed_vertices(poses, taller, MESH, SKELETON)
    generated = posed_vertices(poses, taller, default_body_mesh(SKELETON, taller), SKELETON)
    assert np.abs(fitted - generated).max() < 1e-5  # float32
    assert np.abs(posed_vertices(poses, None, MESH, SKELETON) - skin(MESH, SKELETON, SKELETON.forward_kinematics(
        poses).bone_transforms)).max() < 1e-5  # the lengths the mesh was made for: unchanged
    longer_arm = SKELETON.default_lengths.copy()
    for joint in ("lelbow", "lwrist"):
        longer_arm[SKELETON.joint_index[joint]] *= 1.3
    hand = MESH.vertex_parts == MESH.part_names.index("lhand")
    joints = SKELETON.joint_positions(poses, longer_arm)
    centre = posed_vertices(poses, longer_arm, MESH, SKELETON)[:, hand].mean(axis=1)
    between = 0.5 * (joints[:, SKELETON.joint_index["lwrist"]] + joints[:, SKELETON.joint_index["lhand"]])
    assert np.linalg.norm(centre - between, axis=1).max() < 0.03
