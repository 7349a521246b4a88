"""Opens an animation in Blender the way docs/formats.md tells users to, and measures it.

    facetalk animate SPEECH.wav --id ID -o GLB_DIR --format gltf
    facetalk animate SPEECH.wav --id ID -o PC2_DIR --format pc2    # same flags and seed
    blender -b --factory-startup --python scripts/blender_import_check.py -- GLB_DIR PC2_DIR

Imports GLB_DIR/animation.glb (File > Import > glTF 2.0) and PC2_DIR/topology.obj (File >
Import > Wavefront, its default axes) with a Mesh Cache modifier (format PC2, its default
axes) on PC2_DIR/animation.pc2, plays both, and prints one JSON line: the shape keys and
action the glTF importer made, and for a few frames the largest difference between the world
position of every vertex in Blender and the same frame of animation.pc2 (Y up in the file,
Z up in Blender). Not run by the tests: it needs Blender (Debian package `blender`).
"""

import json
import struct
import sys

import bpy
import numpy

if not hasattr(numpy, "bool"):
    numpy.bool = bool  # Blender 3.4's glTF importer still uses this alias, gone in numpy 1.24

glb_dir, pc2_dir = sys.argv[sys.argv.index("--") + 1:]
scene = bpy.context.scene


def read_pc2(path):
    raw = open(path, "rb").read()
    magic, version, points, start, rate, frames = struct.unpack("<12siiffi", raw[:32])
    assert magic == b"POINTCACHE2\0" and version == 1, path
    return points, frames, struct.unpack("<%df" % (points * 3 * frames), raw[32:])


points, frames, cache = read_pc2(pc2_dir + "/animation.pc2")


def expected(frame, vertex):
    """The file's Y-up position in Blender's Z-up world: (x, -z, y)."""
    x, y, z = cache[3 * (frame * points + vertex):3 * (frame * points + vertex) + 3]
    return (x, -z, y)


def largest_error(obj, checked):
    errors = {}
    for frame in checked:
        scene.frame_set(frame)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        if len(mesh.vertices) != points:
            return "vertex count %d, cache %d" % (len(mesh.vertices), points)
        world = obj.matrix_world
        errors[frame] = max(
            abs(a - b)
            for i, v in enumerate(mesh.vertices)
            for a, b in zip(world @ v.co, expected(frame, i))
        )
        evaluated.to_mesh_clear()
    return errors


def clear():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)


checked = sorted({0, 1, frames // 2, frames - 1})
report = {"blender": bpy.app.version_string, "scene_fps": scene.render.fps,
          "vertices": points, "frames": frames}

clear()
bpy.ops.import_scene.gltf(filepath=glb_dir + "/animation.glb")
head = next(o for o in bpy.data.objects if o.type == "MESH")
keys = head.data.shape_keys
action = keys.animation_data.action if keys and keys.animation_data else None
report["gltf"] = {
    "shape_keys": len(keys.key_blocks) if keys else 0,
    "action": action.name if action else None,
    "action_frames": list(action.frame_range) if action else None,
    "largest_error": largest_error(head, checked),
}

clear()
bpy.ops.wm.obj_import(filepath=pc2_dir + "/topology.obj")
head = next(o for o in bpy.data.objects if o.type == "MESH")
cache_modifier = head.modifiers.new("facetalk", "MESH_CACHE")
cache_modifier.cache_format = "PC2"
cache_modifier.filepath = pc2_dir + "/animation.pc2"
report["pc2"] = {
    "modifier_axes": [cache_modifier.forward_axis, cache_modifier.up_axis],
    "object_rotation": list(head.rotation_euler),
    "largest_error": largest_error(head, checked),
}
print("RESULT " + json.dumps(report))
