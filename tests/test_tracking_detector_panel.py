"""The detector-driven presets (DD-HPF…) from the Blender panel: Train Skin Colour, then Track with the
scene's skin model on the cameras' RGB footage (a small synthetic take), and the errors that name what
a DD preset is missing — with the scene left as it was."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import addon.ui  # noqa: E402
from addon.blender.tracking import TrackJob  # noqa: E402
from addon.body.errors import InputError  # noqa: E402
from ui_layout import FakeLayout  # noqa: E402

pytestmark = pytest.mark.bpy


@pytest.fixture(scope="module", autouse=True)
def registered():
    addon.ui.register()
    yield
    addon.ui.unregister()


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A 5-frame synthetic take through three 320×240 cameras, built once; each test reloads it."""
    folder = tmp_path_factory.mktemp("take")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.articula.add_synthetic_take(directory=str(folder / "take"), frames=5, cameras=3, width=320,
                                               height=240, training_take=False) == {"FINISHED"}
    blend = folder / "take.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return folder / "take", blend


@pytest.fixture
def scene(take):
    bpy.ops.wm.open_mainfile(filepath=str(take[1]))
    scene = bpy.context.scene
    bpy.context.view_layer.objects.active = scene.objects["Articula Body"]
    return scene


def scene_state(scene):
    objects = {}
    for obj in bpy.data.objects:
        data = obj.animation_data
        objects[obj.name] = (obj.type, sorted(obj.keys()), data.action.name if data and data.action else None,
                             {b.name: b.color.palette for b in obj.pose.bones} if obj.pose else {})
    return objects, sorted(bpy.data.actions.keys()), scene.articula_track.skin_model


@pytest.mark.slow
def test_train_skin_colour_then_a_dd_preset_tracks_with_detections(scene, tmp_path):
    model_path = tmp_path / "skin.npz"
    # no folders given: the synthetic take the scene's cameras show
    assert bpy.ops.articula.train_skin_colour(filepath=str(model_path), every=1) == {"FINISHED"}
    assert scene.articula_track.skin_model == str(model_path)
    with np.load(model_path) as model:
        assert model["skin"].sum() > 0 and model["nonskin"].sum() > 100 * model["skin"].sum()

    out = tmp_path / "track"
    assert bpy.ops.articula.track(preset="DD-HPF", evaluations=240, output=str(out)) == {"FINISHED"}
    body = scene.objects["Articula Body"]
    assert body.animation_data.action.name == "Articula Body track"
    detection = json.loads((out / "summary.json").read_text())["detection"]
    assert detection["frames_without_candidates"] == [] and detection["mean_candidates"] >= 2
    assert any(share is not None and share > 0 for share in detection["mean_ik_share_per_layer"])
    with np.load(out / "track.npz") as arrays:
        assert np.isfinite(arrays["candidates"][:, :, 0]).sum(axis=1).min() >= 1

    # the same take as plain HPF: no detection diagnostics at all
    plain = TrackJob(scene, body, tmp_path / "plain", preset_name="HPF", evaluations=60)
    assert plain.tracking.detector is None
    plain.release()


def test_dd_preset_without_a_skin_model_or_rgb_footage_names_what_is_missing(scene, take, tmp_path):
    from addon.ui.tracking import detector_driven

    assert [n for n in ("HPF", "HPF+LocalOpt", "DD-HPF", "DD-HPF+", "DD-HPF+5+1+LocalOpt") if detector_driven(n)] \
        == ["DD-HPF", "DD-HPF+", "DD-HPF+5+1+LocalOpt"]  # the presets whose dialog shows the detector inputs
    before = scene_state(scene)
    with pytest.raises(RuntimeError, match="DD-HPF\\+ is detector-driven and needs a skin colour model"):
        bpy.ops.articula.track(preset="DD-HPF+", evaluations=60, output=str(tmp_path / "out"))
    assert scene_state(scene) == before
    assert not (tmp_path / "out" / "summary.json").exists()

    body = scene.objects["Articula Body"]
    with pytest.raises(InputError, match="skin colour model"):
        TrackJob(scene, body, tmp_path / "job", preset_name="DD-HPF+5+1", evaluations=60)

    # a model, but the first camera shows silhouettes only (no RGB footage beside them) and no RGB folder
    from addon.tracking.skin_colour import SkinColourModel

    model = SkinColourModel()
    model.add(np.full((2, 2, 3), 200, np.uint8), np.array([[True, False], [False, False]]))
    model.save(tmp_path / "skin.npz")
    camera = scene.objects["cam_0"]
    masks_only = tmp_path / "silhouettes_only" / "cam_0" / "silhouette"
    masks_only.mkdir(parents=True)
    camera["articula_footage"] = str(masks_only)
    with pytest.raises(InputError, match="needs RGB footage") as error:
        TrackJob(scene, body, tmp_path / "job", silhouettes_dir=take[0], preset_name="DD-HPF", evaluations=60,
                 skin_model=tmp_path / "skin.npz")
    assert "cam_0" in str(error.value)
    del camera["articula_footage"]
    before = scene_state(scene)
    with pytest.raises(RuntimeError, match="needs RGB footage: the camera has none attached"):
        bpy.ops.articula.track(preset="DD-HPF", evaluations=60, skin_model=str(tmp_path / "skin.npz"),
                               silhouettes=str(take[0]), output=str(tmp_path / "out"))
    assert scene_state(scene) == before


def test_the_detector_inputs_show_for_dd_presets_only(scene):
    from addon.ui import tracking as ui_tracking

    def dialog(preset):
        log = []
        operator = type("Operator", (), {"layout": FakeLayout(log), "preset": preset})()
        for name in ("silhouettes", "keypoints", "keypoint_weight", "evaluations", "renderer", "estimate_lengths",
                     "estimate_shape", "output", "seed", "skin_model", "rgb"):
            setattr(operator, name, "")
        ui_tracking.ARTICULA_OT_track.draw(operator, bpy.context)
        return [entry[1] for entry in log if entry[0] == "prop"]

    assert "skin_model" in dialog("DD-HPF+") and "rgb" in dialog("DD-HPF+")
    assert "skin_model" not in dialog("HPF+LocalOpt") and "rgb" not in dialog("HPF+LocalOpt")
    assert dialog("HPF")[:3] == ["silhouettes", "keypoints", "preset"]
    log = []
    ui_tracking.ARTICULA_PT_track_detector.draw(type("Panel", (), {"layout": FakeLayout(log)})(), bpy.context)
    assert ("prop", "skin_model") in log and ("operator", "articula.train_skin_colour") in [e[:2] for e in log]


def test_train_skin_colour_from_marked_frames_adds_to_the_current_model(scene, take, tmp_path):
    import cv2

    from addon.tracking.synth import SKIN_BGR

    images, masks = tmp_path / "frames", tmp_path / "masks"
    images.mkdir(), masks.mkdir()
    for camera in ("cam_0", "cam_1"):
        frame = take[0] / camera / "composite" / "000001.png"
        (images / f"{camera}.png").write_bytes(frame.read_bytes())
        skin = np.all(cv2.imread(str(take[0] / camera / "rgb" / "000001.png")) == SKIN_BGR, axis=2)
        cv2.imwrite(str(masks / f"{camera}.png"), np.where(skin, 255, 0).astype(np.uint8))
    first = tmp_path / "marked.npz"
    assert bpy.ops.articula.train_skin_colour(filepath=str(first), images=str(images), masks=str(masks)) \
        == {"FINISHED"}
    with np.load(first) as model:
        skin_pixels = model["skin"].sum()
    assert skin_pixels > 0 and scene.articula_track.skin_model == str(first)
    both = tmp_path / "both.npz"
    assert bpy.ops.articula.train_skin_colour(filepath=str(both), images=str(images), masks=str(masks),
                                              add_to_current=True) == {"FINISHED"}
    with np.load(both) as model:
        assert model["skin"].sum() == 2 * skin_pixels

    (images / "unmarked.png").write_bytes((images / "cam_0.png").read_bytes())
    with pytest.raises(RuntimeError, match="no mask for unmarked.png"):
        bpy.ops.articula.train_skin_colour(filepath=str(tmp_path / "bad.npz"), images=str(images), masks=str(masks))
    assert not (tmp_path / "bad.npz").exists() and scene.articula_track.skin_model == str(both)
