"""Blender Cycles' side of ``facerender bench convergence``: a script for Blender's Python.

Run by the bench as a subprocess of a virtualenv that has ``bpy`` (Blender 4.5 as a
module, never the project's own environment)::

    /tmp/bpy-venv/bin/python pipeline/bench/cycles_render.py SCENE.npz OUT_DIR [--threads N] [--serve] SPP:SEED...

SCENE.npz is what :func:`pipeline.bench.bench_convergence.export_scene` wrote from the
Mitsuba scene of the frame: every mesh part's world-space triangles, normals, UVs and
material inputs (a skin group's albedo and roughness maps), the curves (points on each
strand, radii and the hair BSDF's parameters), the camera and the lights.
The world stays in the shot's coordinates (Y up): Blender is only handed matrices, so
nothing is turned, except the dome's lookup, which maps Mitsuba's latlong onto Cycles'.
For each ``SPP:SEED`` it renders one image, ``OUT_DIR/cycles_<spp>_<seed>.exr`` (linear
Rec.709 RGBA, float), and prints one JSON line: ``{"spp", "seed", "seconds", "path"}``;
seconds are the render call's (the scene is synchronised once, before the first, by a
1-sample warm-up; persistent data keeps it between renders, as our scene is built once).
With ``--serve`` it then prints ``{"serving": true}`` and renders one ``SPP:SEED`` a line
from stdin, answering each with its JSON line, until stdin closes: the bench's interleaved
timing (ours, Cycles, ours, Cycles, …) renders through it.

Settings: CPU, a fixed thread count (``--threads``), no denoiser, no adaptive sampling,
no clamping and no glossy filter (both bias: ours has neither), a box pixel filter one
pixel wide (ours), ``max_bounces`` = facerender's max_depth − 2 (Mitsuba counts the camera
segment and the light segment as depths), transparent bounces as Cycles counts them
(separately, up to 8), its light tree and its default sampling pattern.

This module imports only bpy, mathutils and numpy: it never runs inside facerender.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

# Cycles' equirectangular lookup reads (u, v) = (0.5 − atan2(d.y, d.x)/2π, 1 − acos(d.z)/π);
# Mitsuba's envmap (u, v_top) = (atan2(l.x, −l.z)/2π, acos(l.y)/π) of the dome-local direction
# l. They agree for d = (l.z, l.x, l.y): this cyclic permutation (a rotation).
CYCLES_FROM_MITSUBA_LATLONG = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# Skin's mean free paths, R, G, B, in cm (the shot's units): Jensen et al. 2001, as ours
# (shading.materials.SKIN_MEAN_FREE_PATH_CM; not imported: this runs in Blender's Python).
SKIN_MEAN_FREE_PATH = (0.367, 0.137, 0.068)
# The per-vertex attributes' names: not "color", which Cycles' Attribute node read as black
# (the dark eyes of the first export: sclera and iris take their colour per vertex).
VERTEX_COLOUR = "fr_base_colour"
VERTEX_OPACITY = "fr_opacity"


def _clear(bpy) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _image(bpy, name: str, pixels: np.ndarray):
    """A float image from (H, W, C) top-row-first pixels (Blender stores the bottom row first)."""
    h, w, c = pixels.shape
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :min(c, 3)] = pixels[..., :3] if c >= 3 else pixels[..., :1]
    if c == 1:
        rgba[..., 1:3] = pixels[..., :1]
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"  # the data is linear already: no transfer function
    img.pixels.foreach_set(rgba[::-1].ravel())
    img.pack()
    return img


def _material(bpy, data, i: int):
    """Principled BSDF of part ``i``: base colour (constant, per-vertex ``color`` attribute or
    albedo map), roughness (constant or map), metallic, IOR, alpha (constant or per vertex)."""
    mat = bpy.data.materials.new(f"part{i}")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes["Principled BSDF"]
    key = f"p{i}_"
    bsdf.inputs["Base Color"].default_value = (*data[key + "base"].tolist(), 1.0)
    bsdf.inputs["Roughness"].default_value = float(data[key + "roughness"])
    bsdf.inputs["Metallic"].default_value = float(data[key + "metallic"])
    bsdf.inputs["IOR"].default_value = float(data[key + "ior"])
    if key + "albedo_map" in data:
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = _image(bpy, f"albedo{i}", data[key + "albedo_map"])
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        rough = nodes.new("ShaderNodeTexImage")
        rough.image = _image(bpy, f"roughness{i}", data[key + "roughness_map"])
        links.new(rough.outputs["Color"], bsdf.inputs["Roughness"])
    elif key + "color_attr" in data:
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_name = VERTEX_COLOUR
        links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    if float(data.get(key + "subsurface", 0.0)) > 0:  # final: a random walk under the skin
        bsdf.subsurface_method = "RANDOM_WALK"
        bsdf.inputs["Subsurface Weight"].default_value = 1.0
        bsdf.inputs["Subsurface Radius"].default_value = SKIN_MEAN_FREE_PATH
        bsdf.inputs["Subsurface Scale"].default_value = 1.0
    opacity = None
    if key + "opacity_attr" in data:
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_name = VERTEX_OPACITY
        opacity = attr.outputs["Fac"]
    if key + "refract" in data:  # final: the clear part refracts (glass), the rest is the surface
        glass = nodes.new("ShaderNodeBsdfGlass")
        glass.inputs["IOR"].default_value = float(data[key + "ior"])
        glass.inputs["Roughness"].default_value = 0.0
        mix = nodes.new("ShaderNodeMixShader")
        if opacity is not None:
            links.new(opacity, mix.inputs["Fac"])
        else:
            mix.inputs["Fac"].default_value = float(data[key + "opacity"])
        links.new(glass.outputs["BSDF"], mix.inputs[1])
        links.new(bsdf.outputs["BSDF"], mix.inputs[2])
        links.new(mix.outputs["Shader"], nodes["Material Output"].inputs["Surface"])
    elif opacity is not None:
        links.new(opacity, bsdf.inputs["Alpha"])
    else:
        bsdf.inputs["Alpha"].default_value = float(data[key + "opacity"])
    return mat


def _mesh(bpy, data, i: int):
    key = f"p{i}_"
    points = data[key + "positions"].astype(np.float32)
    faces = data[key + "faces"].astype(np.int32)
    mesh = bpy.data.meshes.new(f"part{i}")
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", points.ravel())
    mesh.loops.add(3 * len(faces))
    mesh.loops.foreach_set("vertex_index", faces.ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(faces), 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, np.int32))
    mesh.update()
    mesh.validate()
    mesh.polygons.foreach_set("use_smooth", np.ones(len(faces), bool))
    if len(data.get(key + "normals", ())):  # (an empty array: none authored)
        mesh.normals_split_custom_set_from_vertices(data[key + "normals"].astype(np.float32).tolist())
    if len(data.get(key + "uv", ())):
        uv = data[key + "uv"].astype(np.float32).copy()
        uv[:, 1] = 1.0 - uv[:, 1]  # Mitsuba's v runs down the image, Blender's up
        layer = mesh.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", uv[faces.ravel()].ravel())
    if key + "color_attr" in data:
        attr = mesh.attributes.new(VERTEX_COLOUR, "FLOAT_COLOR", "POINT")
        rgba = np.ones((len(points), 4), np.float32)
        rgba[:, :3] = data[key + "color_attr"]
        attr.data.foreach_set("color", rgba.ravel())
    if key + "opacity_attr" in data:
        attr = mesh.attributes.new(VERTEX_OPACITY, "FLOAT", "POINT")
        attr.data.foreach_set("value", data[key + "opacity_attr"].astype(np.float32).ravel())
    mesh.materials.append(_material(bpy, data, i))
    obj = bpy.data.objects.new(f"part{i}", mesh)
    bpy.context.scene.collection.objects.link(obj)


def _fibre_material(bpy, data, key: str):
    """Principled Hair BSDF, Chiang's model, with Mitsuba's absorption, roughnesses, tilt and η
    (:mod:`pipeline.bench.cycles_curves`); a bound material's colour as a Principled BSDF."""
    mat = bpy.data.materials.new(key + "fibre")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    if key + "colour" in data:
        nodes["Principled BSDF"].inputs["Base Color"].default_value = (*data[key + "colour"].tolist(), 1.0)
        return mat
    nodes.remove(nodes["Principled BSDF"])
    hair = nodes.new("ShaderNodeBsdfHairPrincipled")
    hair.model, hair.parametrization = "CHIANG", "ABSORPTION"
    hair.inputs["Absorption Coefficient"].default_value = tuple(float(v) for v in data[key + "sigma_a"])
    hair.inputs["Roughness"].default_value = float(data[key + "beta_m"])
    hair.inputs["Radial Roughness"].default_value = float(data[key + "beta_n"])
    hair.inputs["Offset"].default_value = float(np.radians(data[key + "tilt_degrees"]))  # radians in Cycles
    hair.inputs["IOR"].default_value = float(data[key + "eta"])
    for socket in hair.inputs:  # no coat, no per-strand randomness (ours has neither)
        if socket.name in ("Coat", "Random Roughness", "Random Color", "Random"):
            socket.default_value = 0.0
    links.new(hair.outputs["BSDF"], nodes["Material Output"].inputs["Surface"])
    return mat


def _curves(bpy, data) -> None:
    """Each curve shape as a Curves object (Catmull-Rom through the points, Cycles' round
    "thick" curves, the points' radius)."""
    for j in range(int(data.get("curve_count", 0))):
        key = f"c{j}_"
        curves = bpy.data.hair_curves.new(f"curves{j}")
        curves.add_curves(data[key + "counts"].astype(int).tolist())
        curves.points.foreach_set("position", data[key + "points"].astype(np.float32).ravel())
        curves.points.foreach_set("radius", data[key + "radius"].astype(np.float32).ravel())
        curves.materials.append(_fibre_material(bpy, data, key))
        obj = bpy.data.objects.new(f"curves{j}", curves)
        bpy.context.scene.collection.objects.link(obj)
    bpy.context.scene.cycles_curves.shape = "THICK"  # round fibres, as Mitsuba's curves


def _matrix(m):
    from mathutils import Matrix

    return Matrix([list(map(float, row)) for row in np.asarray(m)])


def _camera(bpy, data) -> None:
    cam = bpy.data.cameras.new("camera")
    cam.lens = float(data["camera_focal_mm"])
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = float(data["camera_aperture_mm"])
    cam.clip_start, cam.clip_end = (float(v) for v in data["camera_clip"])
    obj = bpy.data.objects.new("camera", cam)
    obj.matrix_world = _matrix(data["camera_world"])  # both look down local -Z with +Y up
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.scene.camera = obj


def _lights(bpy, data) -> None:
    """Rect lights: Cycles' area-light power P gives radiance P / (π A), so P = π A L."""
    for j in range(int(data["rect_count"])):
        key = f"rect{j}_"
        width, height = (float(v) for v in data[key + "size"])
        rgb = data[key + "radiance"].astype(np.float64)
        scale = float(rgb.max()) or 1.0
        light = bpy.data.lights.new(f"rect{j}", "AREA")
        light.shape = "RECTANGLE"
        light.size, light.size_y = width, height
        light.color = tuple(rgb / scale)
        light.energy = float(np.pi * width * height * scale)
        obj = bpy.data.objects.new(f"rect{j}", light)
        obj.matrix_world = _matrix(data[key + "world"])  # both emit along local -Z
        bpy.context.scene.collection.objects.link(obj)
    world = bpy.data.worlds.new("world")
    bpy.context.scene.world = world
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    background = nodes["Background"]
    background.inputs["Strength"].default_value = 1.0
    if "dome_texture" not in data:
        background.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        return
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.vector_type = "VECTOR"
    # d_cycles = P · Rᵀ · d_world, R the envmap's world rotation.
    rotation = CYCLES_FROM_MITSUBA_LATLONG @ np.asarray(data["dome_rotation"])[:3, :3].T
    mapping.inputs["Rotation"].default_value = _matrix(rotation).to_euler("XYZ")
    env = nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(str(data["dome_texture"]))
    env.image.colorspace_settings.name = "Linear Rec.709"
    tint = nodes.new("ShaderNodeMix")
    tint.data_type, tint.blend_type = "RGBA", "MULTIPLY"
    tint.inputs["Factor"].default_value = 1.0
    tint.inputs[7].default_value = (*data["dome_rgb"].tolist(), 1.0)  # B of the colour mix
    links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    links.new(env.outputs["Color"], tint.inputs[6])  # A of the colour mix
    links.new(tint.outputs[2], background.inputs["Color"])


def _settings(bpy, data, threads: int) -> None:
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    scene.render.resolution_x, scene.render.resolution_y = (int(v) for v in data["resolution"])
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True  # alpha is coverage, as ours (emitters hidden from the camera)
    scene.render.use_persistent_data = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.color_mode = "RGBA"
    scene.view_settings.view_transform = "Standard"
    c = scene.cycles
    c.use_denoising = False
    c.use_adaptive_sampling = False
    c.sample_clamp_direct = 0.0
    c.sample_clamp_indirect = 0.0
    c.blur_glossy = 0.0
    c.pixel_filter_type = "BOX"
    c.filter_width = 1.0
    # final is unbounded in ours (Russian roulette ends the walks): Cycles' 64 is as good as that here
    bounces = max(int(data["max_depth"]) - 2, 0) if int(data["max_depth"]) > 0 else 64
    c.max_bounces = bounces
    c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = bounces
    c.transparent_max_bounces = 8
    c.use_light_tree = True
    c.use_animated_seed = False


def _render(scene, out: Path, job: str) -> dict:
    """Render one ``SPP:SEED`` job: {"spp", "seed", "seconds", "path"} (seconds: the render call's)."""
    import bpy

    spp, seed = (int(v) for v in job.split(":"))
    scene.cycles.samples = spp
    scene.cycles.seed = seed
    scene.render.filepath = str(out / f"cycles_{spp}_{seed}.exr")
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return {"spp": spp, "seed": seed, "seconds": time.perf_counter() - t0, "path": scene.render.filepath}


def main(argv) -> int:
    import bpy

    threads, serve = 2, "--serve" in argv
    argv = [a for a in argv if a != "--serve"]
    if "--threads" in argv:
        k = argv.index("--threads")
        threads = int(argv[k + 1])
        argv = argv[:k] + argv[k + 2:]
    scene_path, out_dir, *jobs = argv
    data = dict(np.load(scene_path, allow_pickle=False))
    _clear(bpy)
    for i in range(int(data["part_count"])):
        _mesh(bpy, data, i)
    _curves(bpy, data)
    _camera(bpy, data)
    _lights(bpy, data)
    _settings(bpy, data, threads)
    out = Path(out_dir)
    scene = bpy.context.scene
    print(json.dumps({"blender": bpy.app.version_string}), flush=True)
    _render(scene, out, "1:0")  # warm-up: synchronises the scene
    for job in jobs:
        print(json.dumps(_render(scene, out, job)), flush=True)
    if serve:  # then one job a line from stdin, answered as it is done, until stdin closes
        print(json.dumps({"serving": True}), flush=True)
        for line in sys.stdin:
            if line.strip():
                print(json.dumps(_render(scene, out, line.strip())), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
