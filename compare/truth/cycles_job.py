"""Inside Blender: one Cycles render of a scene's glTF export, as a job file describes it.

Run as ``python -m compare.truth.cycles_job JOB.json`` by :mod:`compare.truth.cycles` in a process of
its own (``bpy``, Blender as a Python module, is imported here and nowhere else, so a Blender crash
is one failed render). The job (written by :func:`compare.truth.cycles.job`) names:

``gltf``
    The scene's glTF 2.0 export (:func:`compare.engines.gltf.export_gltf`), read by Blender's own
    importer: the camera and the objects' triangles. Every material the importer builds is replaced
    (``objects``, below); the export's room walls (8-bit PNG, clipped at 1) are deleted and drawn
    again from ``walls`` at full range.
``objects``
    Per glTF node name, its surface (one-sided, as in Mitsuba: black from behind):

    - ``{"type": "mirror", "roughness": r}``: a ``Glossy BSDF`` (no Fresnel: Mitsuba's
      ``conductor`` with ``material = "none"``), white, ``GGX`` (single scattering, as Mitsuba's
      ``roughconductor``; not ``Multiscatter GGX``) at roughness r (Cycles squares it: alpha = r^2);
      r = 0 is a delta mirror. One difference stays: Cycles' GGX shadowing-masking is Smith's
      height-correlated ``1 / (1 + L(i) + L(o))``, Mitsuba's the separable ``G1(i) G1(o)``; the two
      give nearly the same albedo where both directions are steep and differ at grazing angles (r = 0.8
      at cos 0.2: 11 % brighter in Cycles; r = 0.25 at cos 0.08: 0.8 %; numpy integrations of both,
      tests/test_cycles.py test17), declared by :func:`compare.truth.cycles.rough_mirrors`;
    - ``{"type": "glass", "ior": n}``: a ``Glass BSDF``, white, roughness 0, ``ior`` n, two-sided. It
      does not scale the radiance a ray carries across by eta^2, as Mitsuba's ``dielectric`` does:
      through a closed object the factors cancel, through an open sheet they do not
      (:func:`compare.truth.cycles.open_glass`);
    - ``{"type": "texture", "image": path}``: an ``Emission`` of the linear float image (or, without
      ``image``, the importer's base-colour image), bilinear, extended at the edges, strength 1, and no
      reflection. Linear texels, because Cycles filters an 8-bit sRGB image before decoding it.
``walls``
    Emissive rectangles: each a 4x4 ``matrix`` taking the square ``[-1, 1]^2`` (z = 0, normal +z) to
    the project's world (+Y up) and a linear ``image`` (the padded cube face, float32 EXR) over its
    uv ``((x + 1) / 2, (y + 1) / 2)`` (image row 0 at v = 0), bilinear: a box environment's room, or
    a distant cube-face environment's walls far away (as the Mitsuba translation draws them).
``world``
    ``{"type": "equirect", "image": path}``: a lat-long image in Mitsuba's ``envmap`` convention,
    looked up with Mitsuba's own addressing (below); or ``{"type": "black"}``.
``resolution``, ``spp``, ``seed``, ``bounces``, ``output``
    The film (W, H), samples per pixel, Cycles' seed, its bounce limit, and the float32 EXR to write.

Conventions
-----------
- Normals: mirrors and glass shade with the export's own vertex normals, exactly (the corner
  attribute ``EXACT_NORMAL``, :func:`_exact_normals`), not the importer's custom normals, which
  Blender stores quantized (up to 0.037 deg off); and with Cycles' "bump map correction" off:
  Cycles would otherwise bend a smooth-shaded normal toward its face's wherever the mirror direction
  dips below the triangle (at a silhouette), where Mitsuba shades with the normal as given.
- Axes: the importer turns glTF's +Y-up world into Blender's +Z-up one: ``(x, y, z)`` becomes
  ``(x, -z, y)``. The walls' matrices and the world's lookup are converted the same way here.
- The world: Mitsuba's ``envmap`` reads a direction d (project axes) at ``u = atan2(d.x, -d.z) / 2 pi``
  (wrapped) and row ``v (H - 1)`` with ``v = acos(d.y) / pi`` (rows aligned to the corners: the
  poles lie on the first and last rows), bilinear and periodic in u. Blender's ``Environment
  Texture`` centres its rows instead, which would shift every row by up to half a texel, so the world
  shader computes Mitsuba's (u, v) from the ray's direction in math nodes and reads the image with an
  ``Image Texture`` node at the point whose texel-centred coordinate is that row.
- The film: box pixel filter one pixel wide, no clamping, no denoising, no adaptive sampling,
  ``Filter Glossy`` 0, caustics on, the ``Standard`` view transform, exposure 0; the EXR holds the
  linear scene-referred values (Blender's scene linear space is linear Rec. 709, the project's).
- Bounces: every kind of bounce (diffuse, glossy, transmission, transparent) is limited to
  ``bounces``, which :func:`compare.truth.cycles.blender_bounces` derives from Mitsuba's ``max_depth``.
"""

from __future__ import annotations

import json
import math
import os
import sys

import bpy
import mathutils
import mathutils.kdtree
import numpy as np

__all__ = ["main"]

_YUP_TO_ZUP = ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    with open(argv[0], encoding="utf-8") as handle:
        job = json.load(handle)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=job["gltf"])
    scene = bpy.context.scene
    _exact_normals(job["gltf"])
    _replace_materials(job["objects"])
    for wall in job["walls"]:
        _wall(wall)
    _world(scene, job["world"])
    _camera(scene, job)
    _settings(scene, job)
    bpy.ops.render.render(write_still=True)
    return 0


def _matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def _one_sided(tree, surface):
    """``surface`` from the front, black from behind (Mitsuba's one-sided conductors and emitters)."""
    nodes, links = tree.nodes, tree.links
    facing = nodes.new("ShaderNodeNewGeometry")
    black = nodes.new("ShaderNodeBsdfDiffuse")
    black.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    mix = nodes.new("ShaderNodeMixShader")
    links.new(facing.outputs["Backfacing"], mix.inputs["Fac"])
    links.new(surface, mix.inputs[1])
    links.new(black.outputs["BSDF"], mix.inputs[2])
    return mix.outputs["Shader"]


def _new_material(name: str):
    material = bpy.data.materials.new(name)
    material.use_nodes = True
    tree = material.node_tree
    for node in list(tree.nodes):
        tree.nodes.remove(node)
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.target = "CYCLES"
    return material, tree, output


def _load_linear(path: str):
    """A float image (EXR) as linear Rec. 709."""
    image = bpy.data.images.load(path)
    image.colorspace_settings.name = "Linear Rec.709"
    return image


def _emission(tree, image):
    """An emission of ``image`` over the mesh's uv (bilinear, extended), strength 1, one-sided."""
    texture = _image_texture(tree, image)
    uv = tree.nodes.new("ShaderNodeUVMap")
    tree.links.new(uv.outputs["UV"], texture.inputs["Vector"])
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    tree.links.new(texture.outputs["Color"], emission.inputs["Color"])
    return _one_sided(tree, emission.outputs["Emission"])


def _image_texture(tree, image):
    node = tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    node.interpolation = "Linear"
    node.extension = "EXTEND"
    return node


def _gltf_float_array(document: dict, blob: bytes, index: int) -> np.ndarray:
    accessor = document["accessors"][index]
    view = document["bufferViews"][accessor["bufferView"]]
    width = {"VEC2": 2, "VEC3": 3}[accessor["type"]]
    if accessor["componentType"] != 5126 or view.get("byteStride", 4 * width) != 4 * width:
        raise ValueError(f"accessor {index} is not tightly packed float32")
    offset = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    return np.frombuffer(blob, np.float32, accessor["count"] * width, offset).reshape(-1, width)


def _exact_normals(gltf: str) -> None:
    """Give every imported mesh the export's own vertex normals, exactly, as the corner attribute
    ``EXACT_NORMAL`` (object space, Blender's axes), which the mirror and glass surfaces read.

    Blender's importer keeps a glTF normal as a custom normal, which it stores quantized in a
    per-corner space: up to 0.037 deg off on sphere_distant's sphere. The reflected direction turns
    twice as far, which moves the sun's tiny image in the mirror by a few hundredths of a pixel:
    enough to split a 600-unit spot differently between two pixels. Each corner gets the normal of
    the export's vertex at its position (the one nearest its custom normal where vertices at one
    position differ, a hard edge); a position the export does not hold is an error.
    """
    with open(gltf, encoding="utf-8") as handle:
        document = json.load(handle)
    with open(os.path.join(os.path.dirname(gltf), document["buffers"][0]["uri"]), "rb") as handle:
        blob = handle.read()
    by_node = {node["name"]: node["mesh"] for node in document["nodes"] if "mesh" in node}
    for obj in bpy.data.objects:
        if obj.type != "MESH" or obj.name not in by_node:
            continue
        attributes = document["meshes"][by_node[obj.name]]["primitives"][0]["attributes"]
        # glTF's +Y-up (x, y, z) is Blender's (x, -z, y), in the mesh data as in the world
        swap = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
        positions = _gltf_float_array(document, blob, attributes["POSITION"]).astype(np.float64) @ swap.T
        normals = _gltf_float_array(document, blob, attributes["NORMAL"]).astype(np.float64) @ swap.T
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        mesh = obj.data
        tree = mathutils.kdtree.KDTree(len(positions))
        for i, position in enumerate(positions):
            tree.insert(position, i)
        tree.balance()
        extent = float(np.abs(positions).max()) if len(positions) else 1.0
        tolerance = 1.0e-5 * max(extent, 1.0)
        corner_vertices = np.empty(len(mesh.loops), np.int64)
        mesh.loops.foreach_get("vertex_index", corner_vertices)
        coordinates = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", coordinates)
        coordinates = coordinates.reshape(-1, 3)
        imported = np.empty(3 * len(mesh.loops))
        mesh.corner_normals.foreach_get("vector", imported)
        imported = imported.reshape(-1, 3)
        exact = np.empty((len(mesh.loops), 3))
        for corner, vertex in enumerate(corner_vertices):
            found = tree.find_range(coordinates[vertex], tolerance)
            if not found:
                raise ValueError(f"{obj.name}: vertex {vertex} of the imported mesh is not in the export")
            candidates = normals[[index for _, index, _ in found]]
            exact[corner] = candidates[int(np.argmax(candidates @ imported[corner]))]
        attribute = mesh.attributes.new("EXACT_NORMAL", "FLOAT_VECTOR", "CORNER")
        attribute.data.foreach_set("vector", exact.astype(np.float32).reshape(-1))


def _exact_normal(tree):
    """The surface's shading normal from ``EXACT_NORMAL`` (interpolated, world space, facing the ray as
    Cycles' own normal does: flipped on a back face)."""
    nodes, links = tree.nodes, tree.links
    attribute = nodes.new("ShaderNodeAttribute")
    attribute.attribute_type = "GEOMETRY"
    attribute.attribute_name = "EXACT_NORMAL"
    transform = nodes.new("ShaderNodeVectorTransform")
    transform.vector_type = "NORMAL"
    transform.convert_from, transform.convert_to = "OBJECT", "WORLD"
    links.new(attribute.outputs["Vector"], transform.inputs["Vector"])
    facing = nodes.new("ShaderNodeNewGeometry")
    sign = _math(tree, "SUBTRACT", 1.0, _math(tree, "MULTIPLY", facing.outputs["Backfacing"], 2.0))
    scale = nodes.new("ShaderNodeVectorMath")
    scale.operation = "SCALE"
    links.new(transform.outputs["Vector"], scale.inputs[0])
    links.new(sign, scale.inputs["Scale"])
    return scale.outputs["Vector"]


def _replace_materials(objects: dict) -> None:
    for obj in list(bpy.data.objects):
        if obj.type != "MESH":
            continue
        if obj.name.startswith("environment_"):
            bpy.data.objects.remove(obj, do_unlink=True)
            continue
        spec = objects[obj.name]
        old = obj.material_slots[0].material if obj.material_slots else None
        material, tree, output = _new_material(f"truth:{obj.name}")
        if spec["type"] == "mirror":
            glossy = tree.nodes.new("ShaderNodeBsdfAnisotropic")      # Blender 4.x's Glossy BSDF
            glossy.distribution = "GGX"
            glossy.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
            glossy.inputs["Roughness"].default_value = float(spec["roughness"])
            glossy.inputs["Anisotropy"].default_value = 0.0
            tree.links.new(_exact_normal(tree), glossy.inputs["Normal"])
            surface = _one_sided(tree, glossy.outputs["BSDF"])
        elif spec["type"] == "glass":
            glass = tree.nodes.new("ShaderNodeBsdfGlass")
            glass.distribution = "GGX"
            glass.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
            glass.inputs["Roughness"].default_value = 0.0
            glass.inputs["IOR"].default_value = float(spec["ior"])
            tree.links.new(_exact_normal(tree), glass.inputs["Normal"])
            surface = glass.outputs["BSDF"]
        elif spec["type"] == "texture":
            surface = _emission(tree, _load_linear(spec["image"]) if "image" in spec else _base_colour_image(old))
        else:
            raise ValueError(f"unknown surface {spec['type']!r}")
        tree.links.new(surface, output.inputs["Surface"])
        # no bending of the shading normal toward the face's where its mirror direction would dip
        # below the triangle (Cycles' "bump map correction"): Mitsuba shades with the normal as given
        material.cycles.use_bump_map_correction = False
        obj.data.materials.clear()
        obj.data.materials.append(material)


def _base_colour_image(material):
    for node in material.node_tree.nodes:
        if node.type == "TEX_IMAGE" and node.image is not None:
            return node.image
    raise ValueError(f"material {material.name!r} has no image")


def _wall(wall: dict) -> None:
    index = len([o for o in bpy.data.objects if o.name.startswith("truth_wall")])
    mesh = bpy.data.meshes.new(f"truth_wall{index}")
    corners = [(-1.0, -1.0, 0.0), (1.0, -1.0, 0.0), (1.0, 1.0, 0.0), (-1.0, 1.0, 0.0)]
    mesh.from_pydata(corners, [], [(0, 1, 2, 3)])
    layer = mesh.uv_layers.new(name="UVMap")
    for loop, corner in zip(layer.data, corners):
        # Blender's image v runs up from the last row: the project's v = 0 is the first row
        loop.uv = ((corner[0] + 1.0) / 2.0, 1.0 - (corner[1] + 1.0) / 2.0)
    obj = bpy.data.objects.new(f"truth_wall{index}", mesh)
    obj.matrix_world = mathutils.Matrix(_matmul(_YUP_TO_ZUP, wall["matrix"]))     # rows
    bpy.context.scene.collection.objects.link(obj)
    material, tree, output = _new_material(f"truth:wall{index}")
    material.cycles.emission_sampling = "FRONT"
    tree.links.new(_emission(tree, _load_linear(wall["image"])), output.inputs["Surface"])
    mesh.materials.append(material)


def _math(tree, operation, a, b=None):
    node = tree.nodes.new("ShaderNodeMath")
    node.operation = operation
    for slot, value in zip(node.inputs, (a, b)):
        if value is None:
            continue
        if isinstance(value, (int, float)):
            slot.default_value = float(value)
        else:
            tree.links.new(value, slot)
    return node.outputs["Value"]


def _world(scene, spec: dict) -> None:
    world = bpy.data.worlds.new("truth")
    scene.world = world
    world.use_nodes = True
    tree = world.node_tree
    for node in list(tree.nodes):
        tree.nodes.remove(node)
    output = tree.nodes.new("ShaderNodeOutputWorld")
    background = tree.nodes.new("ShaderNodeBackground")
    background.inputs["Strength"].default_value = 1.0
    tree.links.new(background.outputs["Background"], output.inputs["Surface"])
    if spec["type"] == "black":
        background.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        world.cycles.sampling_method = "NONE"
        return
    image = _load_linear(spec["image"])
    width, height = image.size
    coordinates = tree.nodes.new("ShaderNodeTexCoord")
    direction = tree.nodes.new("ShaderNodeVectorMath")
    direction.operation = "NORMALIZE"
    tree.links.new(coordinates.outputs["Generated"], direction.inputs[0])
    split = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(direction.outputs["Vector"], split.inputs["Vector"])
    # project axes from Blender's: x = bx, y = bz, z = -by
    bx, by, bz = split.outputs["X"], split.outputs["Y"], split.outputs["Z"]
    # Mitsuba: u = atan2(d.x, -d.z) / 2 pi = atan2(bx, by) / 2 pi, wrapped to [0, 1)
    u = _math(tree, "FRACT", _math(tree, "MULTIPLY", _math(tree, "ARCTAN2", bx, by), 1.0 / (2.0 * math.pi)))
    # Mitsuba: row (H - 1) acos(d.y) / pi from the top; Blender's texel-centred v from the bottom
    row = _math(tree, "MULTIPLY", _math(tree, "ARCCOSINE", bz), (height - 1) / math.pi)
    v = _math(tree, "DIVIDE", _math(tree, "SUBTRACT", height - 0.5, row), float(height))
    uv = tree.nodes.new("ShaderNodeCombineXYZ")
    tree.links.new(u, uv.inputs["X"])
    tree.links.new(v, uv.inputs["Y"])
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    texture.interpolation = "Linear"
    texture.extension = "REPEAT"
    tree.links.new(uv.outputs["Vector"], texture.inputs["Vector"])
    tree.links.new(texture.outputs["Color"], background.inputs["Color"])
    world.cycles.sampling_method = "MANUAL"
    world.cycles.sample_map_resolution = max(1024, 2 * width)


def _camera(scene, job: dict) -> None:
    cameras = [o for o in bpy.data.objects if o.type == "CAMERA"]
    if len(cameras) != 1:
        raise ValueError(f"the export holds {len(cameras)} cameras")
    camera = cameras[0]
    scene.camera = camera
    camera.data.clip_end = float(job["clip_end"])


def _settings(scene, job: dict) -> None:
    width, height = job["resolution"]
    render = scene.render
    render.engine = "CYCLES"
    render.resolution_x, render.resolution_y = int(width), int(height)
    render.resolution_percentage = 100
    render.pixel_aspect_x = render.pixel_aspect_y = 1.0
    render.film_transparent = False
    render.use_persistent_data = False
    render.threads_mode = "FIXED" if job.get("threads") else "AUTO"
    if job.get("threads"):
        render.threads = int(job["threads"])
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = int(job["spp"])
    cycles.seed = int(job["seed"])
    cycles.use_animated_seed = False
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.pixel_filter_type = "BOX"
    cycles.filter_width = 1.0
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0
    cycles.blur_glossy = 0.0
    cycles.caustics_reflective = True
    cycles.caustics_refractive = True
    cycles.light_sampling_threshold = 0.0
    bounces = int(job["bounces"])
    cycles.max_bounces = bounces
    cycles.diffuse_bounces = cycles.glossy_bounces = cycles.transmission_bounces = bounces
    cycles.transparent_max_bounces = bounces
    cycles.volume_bounces = 0
    cycles.min_light_bounces = 0
    cycles.min_transparent_bounces = 0
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    settings = render.image_settings
    settings.file_format = "OPEN_EXR"
    settings.color_mode = "RGB"
    settings.color_depth = "32"
    settings.exr_codec = "ZIP"
    render.filepath = job["output"]
    render.use_file_extension = False


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # bpy 4.2 crashes in its own teardown at interpreter exit (SIGSEGV after the file is written):
    # leave without it; the caller checks the output file, not only the status
    os._exit(status)
