"""Renderer figures: renders/s of the fast and Blender backends (one and two processes) and their agreement.

A render is one silhouette (+ depth) image of one pose in one camera; the silhouette-only rows are
what the tracking likelihood asks for.  200 random valid poses
(``Skeleton.sample_poses``) of the default body, pelvis 0.95 m up, seen by a 4-camera ring at 3.5 m,
at 160×120 and 320×240; both backends get the same skinned vertices, so the figures are those of
rasterisation and read-back.  Agreement: silhouette IoU per pose and camera, depth difference
where both cover.  Renders/s are wall-clock (best of ``--repeats``); "CPU ms/render" is this
process's CPU time (llvmpipe's threads included) — the fairer figure on a shared machine.

Run: .venv/bin/python benchmarks/bench_render.py [--poses 200] [--repeats 2]
"""

import argparse
import multiprocessing
import time

import numpy as np

from addon.body.body_mesh import default_body_mesh
from addon.body.cameras import default_ring
from addon.body.skeleton import default_skeleton
from addon.tracking.render import FastRenderer, posed_vertices


def timed(fn, repeats):
    best_wall, best_cpu, result = np.inf, np.inf, None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        result = fn()
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return best_wall, best_cpu, result


def _fast_in_worker(vertices, triangles, rig):
    renderer = FastRenderer()
    try:
        result = renderer.render_vertices(vertices, triangles, rig, depth=True)
        return result.silhouettes, result.depth
    finally:
        renderer.release()


class TwoFastProcesses:
    """The fast backend split over two worker processes (each with its own EGL context)."""

    def __init__(self):
        self.pool = multiprocessing.get_context("spawn").Pool(2)

    def render_vertices(self, vertices, triangles, rig, depth=True):
        halves = np.array_split(vertices, 2)
        return self.pool.starmap(_fast_in_worker, [(h, triangles, rig) for h in halves])

    def close(self):
        self.pool.close()
        self.pool.join()


def report(name, size, renders, wall, cpu):
    cpu_text = f", CPU {1000 * cpu / renders:6.2f} ms/render" if cpu is not None else ""
    print(f"{name:24s} {size:8s} {renders / wall:8.1f} renders/s{cpu_text}", flush=True)
    return renders / wall


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--no-workers", action="store_true", help="skip the two-process figures")
    args = parser.parse_args()

    from addon.blender.render_backend import BlenderRenderer

    skeleton = default_skeleton()
    mesh = default_body_mesh(skeleton)
    poses = skeleton.sample_poses(args.poses, np.random.default_rng(0))
    poses[:, 2] = 0.95
    vertices = posed_vertices(poses, None, mesh, skeleton)
    print(f"{args.poses} poses × 4 cameras, {mesh.n_vertices} vertices, {len(mesh.triangles)} triangles", flush=True)
    fast, blender = FastRenderer(), BlenderRenderer()
    pools = {} if args.no_workers else {"fast, 2 processes": TwoFastProcesses(),
                                        "blender, 2 processes": BlenderRenderer(workers=2)}
    try:
        for width, height in ((160, 120), (320, 240)):
            rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=width, height_px=height)
            size, renders = f"{width}x{height}", 4 * args.poses
            for pool in pools.values():  # start the workers (imports, contexts) outside the timing
                pool.render_vertices(vertices[:2], mesh.triangles, rig, depth=True)
            wall, cpu, ours = timed(lambda rig=rig: fast.render_vertices(vertices, mesh.triangles, rig, depth=True),
                                    args.repeats)
            fast_rate = report("fast, 1 process", size, renders, wall, cpu)
            wall, cpu, theirs = timed(
                lambda rig=rig: blender.render_vertices(vertices, mesh.triangles, rig, depth=True), 1)
            blender_rate = report("blender, 1 process", size, renders, wall, cpu)
            for name, pool in pools.items():
                wall, _, _ = timed(
                    lambda pool=pool, rig=rig: pool.render_vertices(vertices, mesh.triangles, rig, depth=True), 1)
                report(name, size, renders, wall, None)
            print(f"{'speed-up (1 process)':24s} {size:8s} {fast_rate / blender_rate:8.1f}×")
            # silhouettes only: what the tracking likelihood asks for
            wall, cpu, _ = timed(lambda rig=rig: fast.render_vertices(vertices, mesh.triangles, rig), args.repeats)
            fast_sil = report("fast, silhouettes only", size, renders, wall, cpu)
            wall, cpu, _ = timed(lambda rig=rig: blender.render_vertices(vertices, mesh.triangles, rig), 1)
            blender_sil = report("blender, silhouettes only", size, renders, wall, cpu)
            print(f"{'speed-up (silhouettes)':24s} {size:8s} {fast_sil / blender_sil:8.1f}×")
            a, b = ours.silhouettes, theirs.silhouettes
            iou = (a & b).sum(axis=(2, 3)) / np.maximum((a | b).sum(axis=(2, 3)), 1)
            both = a & b
            depth = np.abs(ours.depth[both] - theirs.depth[both])
            print(f"{'agreement':24s} {size:8s} IoU median {np.median(iou):.4f}, 5th pct {np.percentile(iou, 5):.4f}, "
                  f"min {iou.min():.4f}; depth |Δ| median {1000 * np.median(depth):.3f} mm, "
                  f"95th pct {1000 * np.percentile(depth, 95):.3f} mm, max {1000 * depth.max():.1f} mm", flush=True)
    finally:
        fast.release()
        blender.close()
        for pool in pools.values():
            pool.close()


if __name__ == "__main__":
    main()
