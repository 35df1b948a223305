"""Learned person masks of one target among several people (issue 16 item 9): the views kept on the
target through the calibration, with a stand-in for the pose model (MediaPipe is an optional extra)."""

import numpy as np
import pytest

from addon.body.cameras import CameraRig, default_ring
from addon.body.errors import InputError
from addon.tracking.keypoints import JOINTS
from addon.tracking.person_views import TargetPerson, look_at_point, search_box

# a stick figure's joints (metres from its feet's centre: x right, y forward, z up), JOINTS order
FIGURE = np.array([(0, 0, 1.65), (0.2, 0, 1.45), (-0.2, 0, 1.45), (0.25, 0, 1.15), (-0.25, 0, 1.15),
                   (0.28, 0, 0.9), (-0.28, 0, 0.9), (0.29, 0, 0.82), (-0.29, 0, 0.82), (0.1, 0, 0.95),
                   (-0.1, 0, 0.95), (0.11, 0, 0.5), (-0.11, 0, 0.5), (0.12, 0, 0.08), (-0.12, 0, 0.08)])
RADIUS = 7  # pixels: each joint is drawn as a disc of this radius


class DrawnPeople:
    """Images of stick people (person k's discs have value 40·(k + 1) in the red channel, the view's
    index in the green one) and a pose model stand-in that returns the person covering most pixels of
    its search region, with that person's true joints — as a real model returns the most prominent one."""

    def __init__(self, rig, people):
        self.rig, self.people = rig, people  # people: K × J × 3 world joints
        self.calls = 0

    def images(self):
        out = []
        for c, camera in enumerate(self.rig):
            image = np.zeros((camera.height, camera.width, 3), np.uint8)
            image[..., 1] = c
            ys, xs = np.mgrid[:camera.height, :camera.width]
            depths = [camera.project_with_depth(p)[1].mean() for p in self.people]
            for k in np.argsort(depths)[::-1]:  # far first: the nearer person covers the farther
                for x, y in camera.project(self.people[k]):
                    image[(xs - x) ** 2 + (ys - y) ** 2 <= RADIUS ** 2, 0] = 40 * (k + 1)
            out.append(image)
        return out

    def __call__(self, image, box=None):
        self.calls += 1
        c = int(image[0, 0, 1])
        camera = self.rig[c]
        x0, y0, x1, y1 = (0, 0, camera.width, camera.height) if box is None else box
        region = image[y0:y1, x0:x1, 0]
        areas = [np.sum(region == 40 * (k + 1)) for k in range(len(self.people))]
        if max(areas) < 10:
            return np.zeros((len(JOINTS), 2)), np.zeros(len(JOINTS)), None
        k = int(np.argmax(areas))
        mask = np.zeros(image.shape[:2], np.float32)
        mask[y0:y1, x0:x1] = region == 40 * (k + 1)
        return camera.project(self.people[k]), np.full(len(JOINTS), 0.9), mask


def _rig():
    return CameraRig(list(default_ring(4, width=320, height_px=240)))


def test_the_person_nearest_where_the_cameras_look_is_kept_in_every_view():
    rig = _rig()
    assert np.allclose(look_at_point(rig)[:2], 0, atol=1e-6)
    target, other = FIGURE + (0.1, 0, 0), FIGURE + (1.1, -1.2, 0)  # the other stands nearer cam_0
    scene = DrawnPeople(rig, np.stack([target, other]))
    person = TargetPerson(rig, scene)
    first = person.frame(scene.images())
    assert first.agreed.all()
    assert np.nanmax(np.linalg.norm(first.joints - target, axis=1)) < 0.01
    assert scene.calls > len(rig)  # the first frame searched more than one person per view
    for step in range(1, 8):  # the other walks across, in front of the target in some views
        scene.people = np.stack([target + (0.02 * step, 0, 0), other + (-0.3 * step, 0.1 * step, 0)])
        result = person.frame(scene.images())
        assert result.agreed.sum() >= 3
        assert np.nanmax(np.linalg.norm(result.joints - scene.people[0], axis=1)) < 0.01, step
        for c, mask in enumerate(result.masks):
            drawn = scene.images()[c][..., 0] == 40
            if result.agreed[c]:
                found = mask > 0.5
                assert np.sum(found & drawn) / np.sum(found | drawn) > 0.95  # the target's mask, not the other's


def test_a_user_point_chooses_the_other_person():
    rig = _rig()
    target, other = FIGURE + (0.1, 0, 0), FIGURE + (1.1, -1.2, 0)
    scene = DrawnPeople(rig, np.stack([target, other]))
    result = TargetPerson(rig, scene, near=(1.1, -1.2, 0)).frame(scene.images())
    assert np.nanmax(np.linalg.norm(result.joints - other, axis=1)) < 0.01


def test_a_view_that_loses_the_target_keeps_its_last_mask_and_is_counted():
    rig = _rig()
    scene = DrawnPeople(rig, FIGURE[None] + (0.1, 0, 0))
    person = TargetPerson(rig, scene)
    first = person.frame(scene.images())
    images = scene.images()
    images[2][..., 0] = 0  # nobody in view 2
    second = person.frame(images)
    assert not second.agreed[2] and second.agreed[[0, 1, 3]].all()
    assert second.masks[2] is first.masks[2] and np.all(second.confidences[2] == 0)


def test_search_boxes_hold_the_projected_joints_with_a_margin():
    camera = _rig()[0]
    box = search_box(FIGURE, camera)
    pixels = camera.project(FIGURE)
    assert box[0] <= pixels[:, 0].min() and box[2] >= pixels[:, 0].max()
    assert box[1] <= pixels[:, 1].min() and box[3] >= pixels[:, 1].max()
    assert search_box(np.full((3, 3), np.nan), camera) is None


def test_person_masks_without_the_extra_name_the_install_line(tmp_path, monkeypatch):
    import sys

    for module in ("mediapipe", "mediapipe.python", "mediapipe.python.solutions", "mediapipe.python.solutions.pose"):
        monkeypatch.setitem(sys.modules, module, None)  # as if the extra were not installed
    from addon.tracking.person_views import MediaPipePerson

    with pytest.raises(InputError, match="articula\\[keypoints\\]"):
        MediaPipePerson()


def test_the_person_method_on_silhouette_folders_says_it_needs_footage():
    from addon.tracking.observations import subtractor

    with pytest.raises(InputError, match="--footage"):
        subtractor("person")


def test_the_body_band_cuts_off_a_person_beside_the_target():
    from addon.tracking.person_views import body_band

    rig = _rig()
    camera = rig[0]
    target, other = FIGURE + (0.0, 0, 0), FIGURE + (0.9, 0, 0)
    scene = DrawnPeople(rig, np.stack([target, other]))
    image = scene.images()[0][..., 0]
    both = (image > 0).astype(np.float32)  # a pose model's mask that took the neighbour too
    band = body_band(camera.project(target), np.full(len(JOINTS), 0.9), target, camera)
    kept = both * band
    assert np.sum(kept * (image == 40)) == np.sum(image == 40)  # all of the target stays
    assert np.sum(kept * (image == 80)) < 0.05 * np.sum(image == 80)  # the neighbour, hand to hand 0.3 m away, goes
    unsure = np.full(len(JOINTS), 0.9)
    unsure[3] = 0.2  # an unsure elbow is taken from its 3D joint; unknown both ways, the mask stays whole
    assert np.array_equal(body_band(camera.project(target), unsure, target, camera), band)
    unknown = target.copy()
    unknown[3] = np.nan
    assert body_band(camera.project(target), unsure, unknown, camera) is None


def test_person_silhouettes_of_footage_with_a_narrower_camera(tmp_path):
    import cv2

    from addon.body.cameras import Camera
    from addon.tracking.footage import Footage
    from addon.tracking.person_views import person_silhouettes

    cameras = list(_rig())
    c = cameras[1]
    K = c.K.copy()
    K[0, 2] -= 4  # the frames are a centred crop, 8 px narrower
    cameras[1] = Camera(c.name, c.width - 8, c.height, K, c.dist, c.R, c.t)
    rig = CameraRig(cameras)
    target, other = FIGURE + (0.1, 0, 0), FIGURE + (1.1, -1.2, 0)
    scene = DrawnPeople(rig, np.stack([target, other]))
    footage = {}
    for t in range(3):
        scene.people = np.stack([target + (0.03 * t, 0, 0), other])
        for camera, image in zip(rig, scene.images()):
            folder = tmp_path / camera.name
            folder.mkdir(exist_ok=True)
            cv2.imwrite(str(folder / f"{t:04d}.png"), image[..., ::-1])
    footage = {camera.name: Footage.open(tmp_path / camera.name) for camera in rig}
    half = CameraRig([camera.scaled(camera.width // 2, camera.height // 2) for camera in rig])
    silhouettes, ratios, keypoints = person_silhouettes(footage, half, detector=scene, cleanup=False)
    assert silhouettes.shape == (3, 4, 120, 160) and not silhouettes[:, 1, :, 156:].any()
    assert keypoints["agreed"].all() and keypoints["pixels"].shape == (3, 4, len(JOINTS), 2)
    drawn = cv2.resize((scene.images()[0][..., 0] == 40).astype(np.uint8), (160, 120), interpolation=cv2.INTER_AREA)
    found = silhouettes[-1, 0]
    assert np.sum(found & (drawn > 0)) / np.sum(found | (drawn > 0)) > 0.7  # the target's mask at the tracking size
    assert np.allclose(ratios[:, 1], silhouettes[:, 1, :, :156].reshape(3, -1).mean(axis=1))  # its own size


def test_auto_is_person_masks_only_where_the_extra_is_installed(monkeypatch):
    import importlib.util
    import sys

    from addon.tracking.observations import resolved_method

    monkeypatch.setitem(sys.modules, "mediapipe", None)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None if name == "mediapipe" else object())
    assert resolved_method("auto") == "gaussian" and resolved_method("mog2") == "mog2"
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: object())
    assert resolved_method("auto") == "person"


def test_the_other_views_cut_off_a_person_behind_the_target():
    from addon.tracking.person_views import consistent_masks

    rig = _rig()
    target, behind = FIGURE, FIGURE + (0.45, 0.8, 0)  # behind the target and to its left, as cam_0 (at −y) sees it
    scene = DrawnPeople(rig, np.stack([target, behind]))
    images = [image[..., 0] for image in scene.images()]
    drawn = [DrawnPeople(rig, target[None]).images()[c][..., 0] > 0 for c in range(len(rig))]
    masks = [d.astype(np.float32) for d in drawn]
    masks[0] = (images[0] > 0).astype(np.float32)  # view 0's pose model took the person behind as well
    other_only = (images[0] == 80) & ~drawn[0]
    assert other_only.sum() > 100
    kept = consistent_masks(masks, rig, target)
    assert np.sum((kept[0] > 0.5) & drawn[0]) >= 0.95 * drawn[0].sum()  # the target stays whole
    assert np.sum((kept[0] > 0.5) & other_only) < 0.3 * other_only.sum()  # most of the one behind goes (measured 15 %)
    for c in range(1, len(rig)):
        assert np.sum((kept[c] > 0.5) & drawn[c]) >= 0.95 * drawn[c].sum()
    lost = list(masks)
    lost[1] = lost[2] = None  # two views without a fresh mask: nothing to check against, masks unchanged
    assert all(a is b for a, b in zip(consistent_masks(lost, rig, target), lost))


def test_a_view_the_pose_model_misses_is_filled_from_the_other_views_and_its_plate_subtraction():
    rig = _rig()
    target = FIGURE + (0.1, 0, 0)
    scene = DrawnPeople(rig, target[None])

    def blind_in_view_2(image, box=None):  # the pose model finds nobody in view 2 (crowded, blurred)
        return (np.zeros((len(JOINTS), 2)), np.zeros(len(JOINTS)), None) if image[0, 0, 1] == 2 else scene(image, box)

    drawn = scene.images()[2][..., 0] > 0
    subtracted = []

    def plate_subtraction(c, image):  # the target and a blob far from him, as a plate subtraction sees them
        subtracted.append(c)
        mask = (image[..., 0] > 0).astype(np.float32)
        mask[:40, :60] = 1.0
        return mask

    person = TargetPerson(rig, blind_in_view_2, background=plate_subtraction)
    first = person.frame(scene.images())
    assert not first.agreed[2] and first.filled[2] and not first.filled[[0, 1, 3]].any()
    assert subtracted == [2]  # only the view that lost the target is subtracted
    found = first.masks[2] > 0.5
    assert np.sum(found & drawn) >= 0.9 * drawn.sum()  # the target, whole
    assert not found[:40, :60].any()  # the blob lies outside his hull's projection: cut off
    stale = TargetPerson(rig, blind_in_view_2, background=lambda c, image: np.zeros(image.shape[:2], np.float32))
    second = stale.frame(scene.images())
    assert second.masks[2] is None and not second.filled.any()  # nothing usable: no mask made up


def test_the_plate_subtraction_of_a_lost_view_fills_the_holes_of_a_torso_the_walls_colour():
    from addon.tracking.person_views import PlateSubtraction

    plate = np.full((120, 160, 3), 90, np.uint8)
    image = plate.copy()
    image[30:90, 60:100] = 200
    image[50:70, 75:85] = 90  # skin of the wall's colour: a hole in the subtracted torso
    mask = PlateSubtraction({}, ["cam_0"], plates={"cam_0": plate})(0, image) > 0.5
    assert mask[50:70, 75:85].all() and mask[30:90, 60:100].mean() > 0.95
    assert not mask[:25].any() and not mask[:, :50].any()
