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
      give the same albedo up to r = 0.25 and differ at grazing angles above (r = 0.8 at cos 0.2:
      11 % brighter in Cycles, a numpy integration of both): rough_spheres' r = 0.8 sphere alone is
      4 dB below the floors, the others agree;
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

__all__ = ["main"]

_YUP_TO_ZUP = ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    with open(argv[0], encoding="utf-8") as handle:
        job = json.load(handle)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=job["gltf"])
    scene = bpy.context.scene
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
            surface = _one_sided(tree, glossy.outputs["BSDF"])
        elif spec["type"] == "glass":
            glass = tree.nodes.new("ShaderNodeBsdfGlass")
            glass.distribution = "GGX"
            glass.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
            glass.inputs["Roughness"].default_value = 0.0
            glass.inputs["IOR"].default_value = float(spec["ior"])
            surface = glass.outputs["BSDF"]
        elif spec["type"] == "texture":
            surface = _emission(tree, _load_linear(spec["image"]) if "image" in spec else _base_colour_image(old))
        else:
            raise ValueError(f"unknown surface {spec['type']!r}")
        tree.links.new(surface, output.inputs["Surface"])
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
