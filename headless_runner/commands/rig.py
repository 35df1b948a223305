"""``rig``: rig a character mesh (OBJ, glTF/GLB or .blend) to a fitted Articula armature → a .blend,
the fit picture (front and side) and a JSON report (addon.blender.mesh.rig_selected)."""

from pathlib import Path

from headless_runner.arguments import OutputFolder
from headless_runner.cli import progress


def register(subparsers):
    rig = subparsers.add_parser("rig", help="mesh (.obj/.gltf/.glb/.blend) → rigged .blend, fit picture, report")
    rig.add_argument("mesh", type=Path, help="the character: .obj, .gltf, .glb or .blend")
    rig.add_argument("--object", help="the body mesh's name (default: the mesh with most vertices)")
    rig.add_argument("--weights", choices=("heat", "fallback"), default="heat",
                     help="Blender's heat weights (checked; the fallback when they fail) or the fallback at once")
    rig.add_argument("--body", action="store_true", help="also write the tracker's body (body.npz, for track --body)")
    rig.add_argument("--out", type=OutputFolder, required=True, help="folder for rigged.blend, fit.png, rig.json")
    rig.set_defaults(handler=run, command_parser=rig)


def run(args, parser):
    import json

    from addon.blender import commands, mesh
    from addon.body import mesh_fit
    from addon.body.fileio import write_text_atomic
    from addon.body.tracker_body import check_poses, save_tracker_body

    commands.current_scene(fresh_unless_open=True)
    progress(f"reading {args.mesh}")
    body_obj, others = mesh.load_mesh_file(args.mesh, args.object)
    progress(f"rigging {body_obj.name!r} ({len(body_obj.data.vertices)} vertices"
             + (f"; other objects left out: {', '.join(others)})" if others else ")"))
    poses = check_poses()
    with commands.rollback():
        armature_obj, fit, report = mesh.rig_selected(body_obj, method=args.weights, test_poses=poses)
    report["other_objects_left_out"] = others
    report["armature"] = armature_obj.name
    check = mesh_fit.check_rig(fit.body_mesh, fit.skeleton, fit.bone_lengths, poses)
    report["check"] = check
    report["cross_section_offset_mm"] = {k: round(1000 * v, 1) for k, v in mesh_fit.cross_section_offsets(fit).items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    blend = commands.save_blend(out / "rigged.blend")
    mesh_fit.fit_picture(fit, out / "fit.png")
    mesh_fit.pose_sheet(fit.body_mesh, fit.skeleton, fit.bone_lengths, poses, out / "poses.png")
    if args.body:
        save_tracker_body(fit, out / "body.npz")
    write_text_atomic(out / "rig.json", json.dumps(report, indent=1))
    progress(f"{report['unit']}, {report['up_axis']} up, facing {report['front_axis']}; arms "
             f"{report['rest_pose']['larm']['pose']}/{report['rest_pose']['rarm']['pose']}; "
             f"{report['weights']} weights; check {'passed' if check['ok'] else 'FAILED'} "
             f"(worst tear ratio {max(check['tear_ratio']):.2f})")
    parts = {}
    for entry in report.get("left_out", []):
        parts[entry["why"]] = parts.get(entry["why"], 0) + entry["vertices"]
    if parts:
        progress("left out of the body: " + ", ".join(f"{n} vertices of {why}" for why, n in parts.items()))
    progress(f"wrote {blend}, {out / 'fit.png'}, {out / 'poses.png'}, {out / 'rig.json'}")
    return 0 if check["ok"] else 1
