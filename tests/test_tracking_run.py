"""One tracking run: the body the renderer draws is the run's own, the command registry, and the
runner's ``track`` and the Track operator giving the same track on one synthetic take."""

import argparse

import numpy as np
import pytest

from addon.body.body_mesh import tracking_body_mesh
from addon.body.cameras import CameraRig, default_ring
from addon.body.pose_files import read_pose_file
from addon.body.skeleton import default_skeleton
from addon.tracking.observations import scaled_views
from addon.tracking.presets import preset
from addon.tracking.run import (
    TRACKING_PIXELS,
    RunSettings,
    build_run,
    default_tracking_width,
    filter_config,
    scaled_rig,
)
from headless_runner.commands import command_modules

SKELETON = default_skeleton()


def test_the_mesh_is_built_at_the_bodys_lengths():
    pytest.importorskip("moderngl")
    rig = default_ring(2, width=80, height_px=60)
    lengths = SKELETON.default_lengths * 1.1
    settings = RunSettings(filter_config(SKELETON, "HPF", 60))
    with build_run(rig, np.zeros((1, 2, 60, 80), bool), SKELETON, np.zeros(SKELETON.n_dofs), settings,
                   bone_lengths=lengths, renderer="fast") as run:
        np.testing.assert_allclose(run.body.mesh.rest_vertices, tracking_body_mesh(SKELETON, lengths).rest_vertices)
        np.testing.assert_allclose(run.body.bone_lengths, lengths)
    with build_run(rig, np.zeros((1, 2, 60, 80), bool), SKELETON, np.zeros(SKELETON.n_dofs), settings) as run:
        assert run.body.mesh is None and run.checkpoint is None
        np.testing.assert_allclose(run.body.bone_lengths, SKELETON.default_lengths)
    assert repr(settings.config) == repr(preset("HPF", SKELETON, 60))


def test_every_command_module_registers_its_command_with_a_handler():
    for module in command_modules():
        subparsers = argparse.ArgumentParser().add_subparsers()
        module.register(subparsers)
        assert subparsers.choices, module.__name__
        for name, parser in subparsers.choices.items():
            assert callable(parser.get_default("handler")) and parser.get_default("command_parser") is parser, name


def test_pose_files_name_the_file_when_the_frame_is_missing(tmp_path):
    from addon.body.errors import InputError

    np.save(tmp_path / "pose.npy", np.zeros(SKELETON.n_dofs))
    assert read_pose_file(tmp_path / "pose.npy").shape == (SKELETON.n_dofs,)
    with pytest.raises(InputError, match="pose.npy.*frame 1 outside its 1 poses"):
        read_pose_file(tmp_path / "pose.npy", 1)


@pytest.mark.bpy
@pytest.mark.slow
def test_the_runner_and_the_operator_give_the_same_track(tmp_path):
    """One small take written as a .blend (armature 8 % taller than the default body, cameras with their
    footage); the runner's ``track --blend --armature`` and the Track operator on the opened file."""
    bpy = pytest.importorskip("bpy")
    pytest.importorskip("moderngl")
    import addon.ui
    from headless_runner.cli import main

    take, blend = tmp_path / "take", tmp_path / "take.blend"
    assert main(["synth", "--out", str(take), "--actions", "walk:3", "--cameras", "2", "--width", "120",
                 "--height", "90", "--scale", "1.08", "--blend", str(blend)]) == 0
    options = {"preset": "HPF", "evaluations": 60, "renderer": "fast"}
    assert main(["track", "--blend", str(blend), "--armature", "Articula Body", "--out", str(tmp_path / "cli"),
                 "--workers", "0", "--no-blend", *[f"--{k}={v}" for k, v in options.items()]]) == 0

    addon.ui.register()
    try:
        bpy.ops.wm.open_mainfile(filepath=str(blend))
        bpy.context.view_layer.objects.active = bpy.context.scene.objects["Articula Body"]
        assert bpy.ops.articula.track(output=str(tmp_path / "operator"), **options) == {"FINISHED"}
    finally:
        addon.ui.unregister()
    with np.load(tmp_path / "cli" / "track.npz") as cli, np.load(tmp_path / "operator" / "track.npz") as operator:
        assert int(cli["frames"]) == 3
        np.testing.assert_allclose(cli["bone_lengths"], 1.08 * SKELETON.default_lengths, rtol=1e-5)
        for name in ("poses", "joint_positions", "spread_mm", "bone_lengths"):
            np.testing.assert_array_equal(cli[name], operator[name], err_msg=name)


def test_a_rig_of_several_sizes_is_scaled_until_no_camera_is_over_the_pixel_count():
    cameras = list(default_ring(2, width=640, height_px=480))
    rig = CameraRig([cameras[0], cameras[1].scaled(1280, 720)])
    scaled = scaled_rig(rig, default_tracking_width(rig))
    assert [(c.width, c.height) for c in scaled] == [(640, 480), (640, 360)]  # the 640×480 view is not shrunk
    assert max(c.width * c.height for c in scaled) <= TRACKING_PIXELS


@pytest.mark.bpy
@pytest.mark.slow
def test_the_runner_scales_a_scenes_rgb_footage_with_its_cameras(tmp_path):
    """Footage attached to a .blend's cameras is background-subtracted at the calibrated size, then
    resized to the tracking width like the cameras (it was compared unscaled: 'scaled alike')."""
    import shutil

    pytest.importorskip("bpy")
    from headless_runner.cli import main

    take, blend = tmp_path / "take", tmp_path / "take.blend"
    assert main(["synth", "--out", str(take), "--actions", "walk:2", "--cameras", "2", "--width", "120",
                 "--height", "90", "--blend", str(blend)]) == 0
    for folder in take.glob("*/silhouette"):
        shutil.rmtree(folder)  # the cameras keep their RGB footage and plates only
    assert main(["track", "--blend", str(blend), "--armature", "Articula Body", "--out", str(tmp_path / "out"),
                 "--width", "60", "--preset", "HPF", "--evaluations", "30", "--no-blend"]) == 0
    with np.load(tmp_path / "out" / "track.npz") as track:
        assert int(track["frames"]) == 2


def test_large_images_are_tracked_at_640_by_480s_pixel_count_by_default():
    portrait = CameraRig(list(default_ring(2, width=1088, height_px=1920)))
    scaled = scaled_rig(portrait, default_tracking_width(portrait))
    assert 0.95 * TRACKING_PIXELS <= scaled[0].width * scaled[0].height <= TRACKING_PIXELS
    assert abs(scaled[0].height / scaled[0].width - 1920 / 1088) < 0.01  # aspect kept
    assert default_tracking_width(scaled) is None  # a rig within 640×480's count is tracked as it is
    masks = np.zeros((2, 2, 1920, 1088), bool)
    masks[:, :, 480:1440, 272:816] = True  # the middle half of each side
    small = scaled_views(masks, portrait, scaled)
    assert small.shape == (2, 2, scaled[0].height, scaled[0].width)
    assert abs(small.mean() - 0.25) < 0.01
