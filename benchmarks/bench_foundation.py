"""Foundation figures: FK poses/s (one core), LBS skinning, keyframe bake, numpy vs Blender skinning,
and the CMU ASF/AMC reader on ../shared/data/mocap6 (seconds per capture, when the data is there).

Run: .venv/bin/python benchmarks/bench_foundation.py
"""

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from pathlib import Path  # noqa: E402

from addon.body.body_mesh import default_body_mesh  # noqa: E402
from addon.body.motion_io import read_amc, read_asf  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.body.skinning import skin  # noqa: E402


def best_of(fn, repeats=5):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    skeleton = default_skeleton()
    rng = np.random.default_rng(0)
    for P in (500, 10_000, 50_000):
        poses = skeleton.sample_poses(P, rng)
        t = best_of(lambda: skeleton.forward_kinematics(poses))
        print(f"FK  {skeleton.n_dofs} DOF, {skeleton.n_joints} joints, P={P:6d}: {P / t:10.0f} poses/s")
    mesh = default_body_mesh(skeleton)
    poses = skeleton.sample_poses(500, rng)
    transforms = skeleton.forward_kinematics(poses).bone_transforms
    t = best_of(lambda: skin(mesh, skeleton, transforms), repeats=3)
    print(f"LBS {mesh.n_vertices} vertices, P=500: {500 / t:8.0f} meshes/s")

    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    asf = shared / "cmu_asf" / "13.asf"
    for amc in sorted((shared / "mocap6" / "amc").glob("*.amc")) if asf.is_file() else []:
        subject = read_asf(asf)
        t = best_of(lambda: read_amc(amc, subject), repeats=3)
        print(f"read_amc {amc.name}: {t:.3f} s")

    import bpy

    from addon.blender import armature

    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = armature.create_armature(skeleton)
    poses = skeleton.sample_poses(1000, rng, spread=0.8)
    poses[:, 2] = 0.95
    t = best_of(lambda: armature.bake_poses(obj, poses), repeats=3)
    print(f"bake 1000 frames x {len(skeleton.bone_names)} bones: {t:.3f} s")


if __name__ == "__main__":
    main()
