"""Import a USD stage into Blender (the ``bpy`` module, headless) and write what Blender made of it.

Run as a script in its own process, so that Blender's own USD libraries never meet pxr's::

    python tests/blender_probe.py STAGE OUT.npz FRAME [FRAME ...]

``OUT.npz`` holds ``report`` (a JSON text: scene frame rate and range, objects, bones with their rest
heads and tails in the armature's space, each mesh's vertex groups, the images its materials use,
which inputs they feed and whether they loaded, its Principled BSDFs' base colour and emission
strength, each armature's action range) and, per mesh ``i`` and frame ``f``,
``points_<i>_<f>``: the evaluated (armature-deformed) vertices in the stage's own coordinates, that is
with the transforms of the importer's top-level object (the up-axis and units conversion) undone.
"""

from __future__ import annotations

import json
import sys

import bpy
import numpy as np


def _matrix(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


def _top(ob):
    while ob.parent is not None:
        ob = ob.parent
    return ob


def _images(mesh) -> list:
    found = []
    for mat in mesh.data.materials:
        if mat is None or mat.node_tree is None:
            continue
        for node in mat.node_tree.nodes:
            if node.type == "TEX_IMAGE" and node.image is not None:
                img = node.image
                found.append(
                    {
                        "material": mat.name,
                        "feeds": sorted(link.to_socket.name for link in node.outputs["Color"].links),
                        "file": bpy.path.abspath(img.filepath),
                        "packed": img.packed_file is not None,
                        "size": list(img.size),
                        "has_data": bool(img.has_data) or img.size[0] > 0,
                    }
                )
    return found


def _base_colours(mesh) -> list:
    """Each Principled BSDF's unconnected Base Color and its Emission Strength."""
    found = []
    for mat in mesh.data.materials:
        for node in mat.node_tree.nodes if mat is not None and mat.node_tree is not None else []:
            if node.type == "BSDF_PRINCIPLED":
                base = node.inputs["Base Color"]
                found.append(
                    {
                        "material": mat.name,
                        "base": None if base.is_linked else list(base.default_value)[:3],
                        "emission_strength": float(node.inputs["Emission Strength"].default_value),
                    }
                )
    return found


def main(stage: str, out: str, frames: list) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=stage)
    scene = bpy.context.scene
    report = {
        "result": sorted(result),
        "fps": scene.render.fps / scene.render.fps_base,
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
        "objects": {ob.name: ob.type for ob in bpy.data.objects},
        "armatures": [],
        "meshes": [],
    }
    for ob in bpy.data.objects:
        if ob.type != "ARMATURE":
            continue
        ad = ob.animation_data
        report["armatures"].append(
            {
                "name": ob.name,
                "bones": [
                    {
                        "name": b.name,
                        "parent": b.parent.name if b.parent else None,
                        "head": list(b.head_local),
                        "tail": list(b.tail_local),
                    }
                    for b in ob.data.bones
                ],
                "action_range": list(ad.action.frame_range) if ad and ad.action else None,
            }
        )
    meshes = [ob for ob in bpy.data.objects if ob.type == "MESH"]
    arrays = {}
    for i, ob in enumerate(meshes):
        report["meshes"].append(
            {
                "name": ob.name,
                "vertex_groups": [g.name for g in ob.vertex_groups],
                "modifiers": [m.type for m in ob.modifiers],
                "images": _images(ob),
                "base_colours": _base_colours(ob),
                "vertices": len(ob.data.vertices),
            }
        )
        to_stage = np.linalg.inv(_matrix(_top(ob).matrix_world)) @ _matrix(ob.matrix_world)
        for f in frames:
            scene.frame_set(f)
            evaluated = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mesh = evaluated.to_mesh()
            co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
            mesh.vertices.foreach_get("co", co)
            evaluated.to_mesh_clear()
            co = co.reshape(-1, 3)
            arrays[f"points_{i}_{f}"] = co @ to_stage[:3, :3].T + to_stage[:3, 3]
    np.savez(out, report=json.dumps(report), **arrays)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [int(f) for f in sys.argv[3:]])
