"""The one bpy adapter: body model <-> armature, cameras, meshes, keyframes."""
