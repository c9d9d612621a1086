"""SPADE scene executor for Blender 3.4+ (run by spade-datagen; plans are made in Rust).

    blender --background --factory-startup --python render_scene.py -- PLAN.json OUTDIR

Builds the planned object, material, world, lights and camera path, then renders multilayer
EXRs (linear light): OUTDIR/specular_NNNN.exr (Combined, IndexOB, and Vector / glossy passes when
asked) and, unless the ground truth comes from passes, OUTDIR/diffuse_NNNN.exr (Combined). It
writes OUTDIR/blender.json with the Blender version and render timings. It decides nothing.
"""
import json
import math
import os
import sys
import time

import bpy

argv = sys.argv[sys.argv.index("--") + 1:]
plan = json.load(open(argv[0]))
out = argv[1]
t_start = time.time()

# --- empty scene ---------------------------------------------------------------------------
for o in list(bpy.data.objects):
    bpy.data.objects.remove(o, do_unlink=True)
scene = bpy.context.scene
coll = scene.collection


def select_only(objs):
    bpy.ops.object.select_all(action="DESELECT")
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0]


def finish_parts(parts, uniform=False):
    """Apply modifiers, join, centre on the bounding box, scale to the planned dimensions
    (or, for user assets, uniformly to a largest side of 2)."""
    select_only(parts)
    bpy.ops.object.convert(target="MESH")
    if len(parts) > 1:
        bpy.ops.object.join()
    obj = bpy.context.view_layer.objects.active
    obj.parent = None
    bpy.ops.object.transform_apply(location=False, rotation=True, scale=True)
    bpy.ops.object.origin_set(type="ORIGIN_GEOMETRY", center="BOUNDS")
    obj.location = (0, 0, 0)
    bpy.context.view_layer.update()
    if uniform:
        k = 2.0 / max(max(obj.dimensions), 1e-9)
        obj.scale = (k, k, k)
    else:
        obj.dimensions = plan["object"]["dims"]
    bpy.ops.object.transform_apply(location=True, rotation=True, scale=True)
    bpy.ops.object.shade_smooth()
    return obj


def lathe(profile, wall):
    verts = [(r, 0.0, z) for r, z in profile]
    mesh = bpy.data.meshes.new("profile")
    mesh.from_pydata(verts, [(i, i + 1) for i in range(len(verts) - 1)], [])
    obj = bpy.data.objects.new("lathe", mesh)
    coll.objects.link(obj)
    m = obj.modifiers.new("screw", "SCREW")
    m.axis = "Z"
    m.steps = 48
    m.render_steps = 48
    m.use_merge_vertices = True
    s = obj.modifiers.new("solid", "SOLIDIFY")
    s.thickness = wall
    sub = obj.modifiers.new("sub", "SUBSURF")
    sub.levels = 1
    sub.render_levels = 1
    return obj


def add(op, **kw):
    op(**kw)
    return bpy.context.view_layer.objects.active


def import_asset(path):
    """Geometry of a user's file; its own materials are replaced by the planned one."""
    before = set(bpy.data.objects)
    low = path.lower()
    if low.endswith(".obj"):
        bpy.ops.wm.obj_import(filepath=path)
    elif low.endswith((".glb", ".gltf")):
        bpy.ops.import_scene.gltf(filepath=path)
    elif low.endswith(".fbx"):
        bpy.ops.import_scene.fbx(filepath=path)
    elif low.endswith(".blend"):
        with bpy.data.libraries.load(path) as (src, dst):
            dst.objects = [n for n in src.objects]
        for o in dst.objects:
            if o is not None:
                coll.objects.link(o)
    else:
        raise SystemExit(f"unsupported asset type: {path}")
    meshes = [o for o in set(bpy.data.objects) - before if o.type == "MESH"]
    if not meshes:
        raise SystemExit(f"{path}: no mesh objects in the file")
    for o in set(bpy.data.objects) - before:
        if o.type != "MESH":
            bpy.data.objects.remove(o, do_unlink=True)
    for o in meshes:
        o.data.materials.clear()
    return finish_parts(meshes, uniform=True)


def build_object():
    fam = plan["object"]["family"]
    p = plan["object"]["params"]
    M = bpy.ops.mesh
    if fam == "asset":
        return import_asset(p["file"])
    if fam == "page":
        # A sheet (UV-mapped grid), thin, optionally bent out of its plane.
        o = add(M.primitive_grid_add, x_subdivisions=64, y_subdivisions=48, size=2.0)
        o.scale = (1.0, 1.0 / 1.414, 1.0)
        bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
        s = o.modifiers.new("solid", "SOLIDIFY")
        s.thickness = 0.01
        if p["bend_deg"] > 0:
            b = o.modifiers.new("bend", "SIMPLE_DEFORM")
            b.deform_method = "BEND"
            b.deform_axis = "Y" if p["bend_axis"] == "y" else "X"
            b.angle = math.radians(p["bend_deg"])
        return finish_parts([o])
    if fam in ("board", "phone"):
        o = add(M.primitive_cube_add)
        b = o.modifiers.new("bevel", "BEVEL")
        b.width = p["bevel"]
        b.segments = 3 if fam == "board" else 6
        return finish_parts([o])
    if fam in ("vessel", "cup"):
        radii = p["profile_radii"]
        prof = [(0.0, 0.0)] + [(r, i / (len(radii) - 1)) for i, r in enumerate(radii)]
        parts = [lathe(prof, p["wall"])]
        if fam == "cup":
            h = add(M.primitive_torus_add, major_radius=0.3, minor_radius=0.06, location=(max(radii) + 0.2, 0, 0.5), rotation=(math.pi / 2, 0, 0))
            parts.append(h)
    elif fam == "bottle":
        b, n, s = p["body"], p["neck_radius"], p["shoulder"]
        prof = [(0.0, 0.0), (b * 0.5, 0.0), (b * 0.5, 0.6), (n * 0.5, 0.6 + s), (n * 0.5, 1.0), (n * 0.55, 1.02)]
        parts = [lathe(prof, 0.02)]
    elif fam == "bevel_box":
        o = add(M.primitive_cube_add)
        m = o.modifiers.new("bevel", "BEVEL")
        m.width = p["bevel"]
        m.segments = p["segments"]
        parts = [o]
    elif fam == "blob":
        o = add(M.primitive_ico_sphere_add, subdivisions=4)
        tex = bpy.data.textures.new("blob", "CLOUDS")
        tex.noise_scale = p["noise_scale"]
        tex.noise_basis = "BLENDER_ORIGINAL"
        d = o.modifiers.new("disp", "DISPLACE")
        d.texture = tex
        d.strength = p["strength"]
        parts = [o]
    elif fam == "torus":
        parts = [add(M.primitive_torus_add, major_radius=1.0, minor_radius=p["minor"], major_segments=64, minor_segments=24)]
    elif fam == "suzanne":
        o = add(M.primitive_monkey_add)
        s = o.modifiers.new("sub", "SUBSURF")
        s.levels = p["subdivisions"]
        parts = [o]
    elif fam == "furniture":
        leg = p["leg"]
        parts = []
        if p["kind"] == "shelf":
            for x in (-1, 1):
                parts.append(add(M.primitive_cube_add, location=(x, 0, 1), scale=(0.05, 0.5, 1)))
            for z in (0.05, 1.0, 1.95):
                parts.append(add(M.primitive_cube_add, location=(0, 0, z), scale=(1, 0.5, 0.04)))
        else:
            top = add(M.primitive_cube_add, location=(0, 0, 1), scale=(1, 0.6, 0.05)) if p["kind"] == "table" else add(
                M.primitive_cylinder_add, location=(0, 0, 1), radius=0.8, depth=0.1)
            parts.append(top)
            for x, y in ((-0.85, -0.45), (0.85, -0.45), (-0.85, 0.45), (0.85, 0.45)):
                parts.append(add(M.primitive_cube_add, location=(x * 0.9, y * 0.9, 0.5), scale=(leg, leg, 0.5)))
        for o in parts:
            b = o.modifiers.new("bevel", "BEVEL")
            b.width = 0.02
    elif fam == "can":
        o = add(M.primitive_cylinder_add, vertices=64, radius=1.0, depth=2.0)
        b = o.modifiers.new("bevel", "BEVEL")
        b.width = p["bevel"]
        b.segments = 3
        parts = [o]
        if p["rim"]:
            parts.append(add(M.primitive_torus_add, major_radius=0.95, minor_radius=0.05, location=(0, 0, 1.0)))
    elif fam == "teapot":
        body = add(M.primitive_uv_sphere_add, segments=48, ring_count=24, radius=1.0)
        body.scale = (1.0, 1.0, 0.8)
        spout = add(M.primitive_cone_add, radius1=0.25, radius2=0.08, depth=p["spout"] * 1.5, location=(1.2, 0, 0.2), rotation=(0, math.radians(50), 0))
        handle = add(M.primitive_torus_add, major_radius=0.45, minor_radius=0.08, location=(-1.05, 0, 0.1), rotation=(math.pi / 2, 0, 0))
        lid = add(M.primitive_uv_sphere_add, radius=p["lid"], location=(0, 0, 0.8))
        parts = [body, spout, handle, lid]
        for o in parts:
            s = o.modifiers.new("sub", "SUBSURF")
            s.levels = 1
    else:
        raise SystemExit(f"unknown family {fam}")
    return finish_parts(parts)


obj = build_object()
obj.pass_index = 1

# --- material ------------------------------------------------------------------------------
mp = plan["material"]
tx = mp["texture"]
mat = bpy.data.materials.new("spade")
mat.use_nodes = True
nt = mat.node_tree
bsdf = nt.nodes["Principled BSDF"]
coord = nt.nodes.new("ShaderNodeTexCoord")
mix = nt.nodes.new("ShaderNodeMixRGB")
mix.inputs["Color1"].default_value = (*tx["color_a"], 1.0)
mix.inputs["Color2"].default_value = (*tx["color_b"], 1.0)
kind = tx["kind"]
if kind == "image":
    im = tx["image"]
    path = im["file"] if os.path.isabs(im["file"]) else os.path.join(os.path.dirname(os.path.abspath(argv[0])), im["file"])
    t = nt.nodes.new("ShaderNodeTexImage")
    t.image = bpy.data.images.load(path)
    t.interpolation = "Cubic"
    mp_i = nt.nodes.new("ShaderNodeMapping")
    mp_i.inputs["Scale"].default_value = (im["scale"], im["scale"], im["scale"])
    mp_i.inputs["Location"].default_value = (im["offset"][0], im["offset"][1], 0.0)
    src = {"uv": "UV", "flat": "Generated", "tube": "Generated", "box": "Object"}[im["projection"]]
    if im["projection"] == "box":
        t.projection = "BOX"
        t.projection_blend = 0.2
    elif im["projection"] == "tube":
        t.projection = "TUBE"
    nt.links.new(coord.outputs[src], mp_i.inputs["Vector"])
    nt.links.new(mp_i.outputs["Vector"], t.inputs["Vector"])
    nt.links.new(t.outputs["Color"], bsdf.inputs["Base Color"])
    fac = None
elif kind == "noise":
    t = nt.nodes.new("ShaderNodeTexNoise")
    t.inputs["Scale"].default_value = tx["scale"]
    t.inputs["Detail"].default_value = tx["detail"]
    fac = t.outputs["Fac"]
elif kind == "voronoi":
    t = nt.nodes.new("ShaderNodeTexVoronoi")
    t.inputs["Scale"].default_value = tx["scale"]
    fac = t.outputs["Distance"]
elif kind == "wave":
    t = nt.nodes.new("ShaderNodeTexWave")
    t.wave_type = "RINGS"
    t.inputs["Scale"].default_value = tx["scale"] * 0.5
    t.inputs["Distortion"].default_value = tx["detail"] * 2.0
    t.inputs["Detail"].default_value = tx["detail"]
    fac = t.outputs["Fac"]
elif kind == "two_tone":
    # A glazed vessel: color_b where the surface faces the vessel's (vertical) axis, its inside and
    # the rim facing up, color_a outside. The shading normal faces the viewer, so the test holds on
    # whichever shell of the solidified wall is seen.
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    flat = nt.nodes.new("ShaderNodeVectorMath")
    flat.operation = "MULTIPLY"
    flat.inputs[1].default_value = (1.0, 1.0, 0.0)
    nt.links.new(geo.outputs["Position"], flat.inputs[0])
    d = nt.nodes.new("ShaderNodeVectorMath")
    d.operation = "DOT_PRODUCT"
    nt.links.new(geo.outputs["Normal"], d.inputs[0])
    nt.links.new(flat.outputs["Vector"], d.inputs[1])
    t = nt.nodes.new("ShaderNodeMath")
    t.operation = "LESS_THAN"
    t.inputs[1].default_value = 0.02
    nt.links.new(d.outputs["Value"], t.inputs[0])
    fac = t.outputs[0]
elif kind == "checker":
    t = nt.nodes.new("ShaderNodeTexChecker")
    t.inputs["Scale"].default_value = tx["scale"]
    fac = t.outputs["Fac"]
else:  # stripes: a sine wave thresholded
    t = nt.nodes.new("ShaderNodeTexWave")
    t.inputs["Scale"].default_value = tx["scale"]
    t.inputs["Distortion"].default_value = 0.0
    g = nt.nodes.new("ShaderNodeMath")
    g.operation = "GREATER_THAN"
    g.inputs[1].default_value = 0.5
    nt.links.new(t.outputs["Fac"], g.inputs[0])
    fac = g.outputs[0]
if fac is not None:
    if kind != "two_tone":
        nt.links.new(coord.outputs["Object"], t.inputs["Vector"])
    nt.links.new(fac, mix.inputs["Fac"])
    nt.links.new(mix.outputs["Color"], bsdf.inputs["Base Color"])
spec_name = "Specular" if "Specular" in bsdf.inputs else "Specular IOR Level"
obj.data.materials.append(mat)


def set_bsdf(b, coat=None):
    """One variant of the material; a clear coat (SPADE-2) only on the input."""
    bsdf.inputs["Metallic"].default_value = b["metallic"]
    bsdf.inputs[spec_name].default_value = b["specular"]
    bsdf.inputs["Roughness"].default_value = b["roughness"]
    if "Clearcoat" in bsdf.inputs:
        bsdf.inputs["Clearcoat"].default_value = coat["clearcoat"] if coat else 0.0
        bsdf.inputs["Clearcoat Roughness"].default_value = coat["roughness"] if coat else 0.03


# --- table (SPADE-2): matte in both renders, not in the mask -------------------------------------
if plan.get("table"):
    tp = plan["table"]
    bpy.ops.mesh.primitive_plane_add(size=60.0, location=(0, 0, tp["z"] - 0.002))
    table = bpy.context.view_layer.objects.active
    tm = bpy.data.materials.new("table")
    tm.use_nodes = True
    tb = tm.node_tree.nodes["Principled BSDF"]
    tb.inputs[spec_name].default_value = 0.0
    tb.inputs["Roughness"].default_value = 1.0
    tn = tm.node_tree.nodes.new("ShaderNodeTexNoise")
    tn.inputs["Scale"].default_value = tp["scale"]
    tn.inputs["Detail"].default_value = 4.0
    tmix = tm.node_tree.nodes.new("ShaderNodeMixRGB")
    tmix.inputs["Color1"].default_value = (*tp["color_a"], 1.0)
    tmix.inputs["Color2"].default_value = (*tp["color_b"], 1.0)
    tm.node_tree.links.new(tn.outputs["Fac"], tmix.inputs["Fac"])
    tm.node_tree.links.new(tmix.outputs["Color"], tb.inputs["Base Color"])
    table.data.materials.append(tm)
    table.pass_index = 0


# --- world ---------------------------------------------------------------------------------
wp = plan["world"]
world = bpy.data.worlds.new("spade")
scene.world = world
world.use_nodes = True
wn = world.node_tree
bg = wn.nodes["Background"]
bg.inputs["Strength"].default_value = wp["strength"]
if wp["kind"].startswith("hdri:"):
    env = wn.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(wp["kind"][len("hdri:"):])
    tc = wn.nodes.new("ShaderNodeTexCoord")
    mp_ = wn.nodes.new("ShaderNodeMapping")
    mp_.inputs["Rotation"].default_value = (0.0, 0.0, math.radians(wp["sun_rotation_deg"]))
    wn.links.new(tc.outputs["Generated"], mp_.inputs["Vector"])
    wn.links.new(mp_.outputs["Vector"], env.inputs["Vector"])
    wn.links.new(env.outputs["Color"], bg.inputs["Color"])
elif wp["kind"] == "sky":
    sky = wn.nodes.new("ShaderNodeTexSky")
    sky.sky_type = "NISHITA"
    sky.sun_disc = False
    sky.sun_elevation = math.radians(wp["sun_elevation_deg"])
    sky.sun_rotation = math.radians(wp["sun_rotation_deg"])
    wn.links.new(sky.outputs["Color"], bg.inputs["Color"])
else:
    tc = wn.nodes.new("ShaderNodeTexCoord")
    sep = wn.nodes.new("ShaderNodeSeparateXYZ")
    rng = wn.nodes.new("ShaderNodeMapRange")
    rng.inputs["From Min"].default_value = -1.0
    rng.inputs["From Max"].default_value = 1.0
    m = wn.nodes.new("ShaderNodeMixRGB")
    m.inputs["Color1"].default_value = (*wp["bottom"], 1.0)
    m.inputs["Color2"].default_value = (*wp["top"], 1.0)
    wn.links.new(tc.outputs["Generated"], sep.inputs["Vector"])
    wn.links.new(sep.outputs["Z"], rng.inputs["Value"])
    wn.links.new(rng.outputs["Result"], m.inputs["Fac"])
    wn.links.new(m.outputs["Color"], bg.inputs["Color"])
world.cycles.sample_map_resolution = 256  # the default rebuild cost seconds a frame (STACK.md)

# --- lights and camera ---------------------------------------------------------------------
target = bpy.data.objects.new("target", None)
coll.objects.link(target)


def track(o):
    c = o.constraints.new("TRACK_TO")
    c.target = target
    c.track_axis = "TRACK_NEGATIVE_Z"
    c.up_axis = "UP_Y"


glossy_only_lights = []


def window_pane(lp):
    """A window pane: an emitting rectangle seen only in glossy reflection. A mesh rather than
    a lamp, so that it is reached only by the glossy rays that see it (emission sampling off, no
    shadow rays): a lamp of any kind takes a share of every surface point's light samples,
    grain on the key's diffuse light that the target does not have."""
    w, h = lp["size"], lp["size_y"]
    me = bpy.data.meshes.new(lp["name"])
    me.from_pydata([(-w / 2, -h / 2, 0), (w / 2, -h / 2, 0), (w / 2, h / 2, 0), (-w / 2, h / 2, 0)], [], [(0, 1, 2, 3)])
    mat = bpy.data.materials.new(lp["name"])
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*lp["color"], 1.0)
    # The lamp's power over its area: the radiance of an area lamp of that power and size.
    em.inputs["Strength"].default_value = lp["energy_w"] / (w * h)
    nt.links.new(em.outputs["Emission"], nt.nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    mat.cycles.sample_as_light = False
    me.materials.append(mat)
    o = bpy.data.objects.new(lp["name"], me)
    for ray in ("camera", "diffuse", "transmission", "volume_scatter", "shadow"):
        setattr(o, "visible_" + ray, False)
    return o


for lp in plan["lights"]:
    if lp.get("size_y") is not None:
        lo = window_pane(lp)
    else:
        ld = bpy.data.lights.new(lp["name"], "AREA")
        ld.energy = lp["energy_w"]
        ld.size = lp["size"]
        ld.color = lp["color"]
        lo = bpy.data.objects.new(lp["name"], ld)
        if lp.get("glossy_only"):
            # A glint lamp: seen only in glossy reflection, so the target (and the exposure
            # metered on it) is the scene's without it.
            lo.visible_diffuse = False
            lo.visible_transmission = False
            lo.visible_volume_scatter = False
    if lp.get("glossy_only"):
        glossy_only_lights.append(lo)
    a, e, d = math.radians(lp["azimuth_deg"]), math.radians(lp["elevation_deg"]), lp["distance"]
    lo.location = (d * math.cos(e) * math.cos(a), d * math.cos(e) * math.sin(a), d * math.sin(e))
    coll.objects.link(lo)
    track(lo)

cp = plan["camera"]
cam_data = bpy.data.cameras.new("cam")
cam_data.lens = cp["lens_mm"]
cam_data.sensor_width = cp["sensor_mm"]
cam_data.sensor_fit = "HORIZONTAL"
cam = bpy.data.objects.new("cam", cam_data)
coll.objects.link(cam)
track(cam)
scene.camera = cam
for f, pos in enumerate(cp["positions"]):
    cam.location = pos
    cam.keyframe_insert("location", frame=f + 1)
for fc in cam.animation_data.action.fcurves:
    for k in fc.keyframe_points:
        k.interpolation = "LINEAR"  # the Bezier path is sampled per frame in the plan

# --- render settings -----------------------------------------------------------------------
rp = plan["render"]
r = scene.render
r.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = rp["samples"]
scene.cycles.use_denoising = False
scene.cycles.seed = rp["seed"]
# Fixed grain: one seed for every frame and both renders, so the grain stays put on the screen.
# Independent: Cycles' animated seed (a new one each frame) and another seed for the target.
independent = rp.get("grain", "fixed") == "independent"
scene.cycles.use_animated_seed = independent
scene.cycles.max_bounces = rp["max_bounces"]
scene.cycles.diffuse_bounces = rp["diffuse_bounces"]
scene.cycles.glossy_bounces = rp["glossy_bounces"]
scene.cycles.transmission_bounces = rp["transmission_bounces"]
scene.cycles.volume_bounces = rp["volume_bounces"]
scene.cycles.transparent_max_bounces = 0
scene.cycles.caustics_reflective = False
scene.cycles.caustics_refractive = False
r.use_persistent_data = True
r.use_motion_blur = False
r.dither_intensity = 0.0
scene.view_settings.view_transform = "Standard"
r.resolution_x = rp["width"]
r.resolution_y = rp["height"]
r.resolution_percentage = 100
r.fps = rp["fps"]
scene.frame_start = 1
scene.frame_end = plan["frames"]
r.image_settings.file_format = "OPEN_EXR_MULTILAYER"
r.image_settings.color_depth = "32"
r.image_settings.exr_codec = "ZIP"
vl = scene.view_layers[0]
vl.name = "ViewLayer"
vl.use_pass_object_index = True
vl.use_pass_vector = bool(rp["flow"])
passes = rp["gt"] == "passes"
vl.use_pass_glossy_direct = passes
vl.use_pass_glossy_indirect = passes
vl.use_pass_z = False

timings = {}
set_bsdf(mp["specular_bsdf"], mp.get("coat"))
r.filepath = f"{out}/specular_"
t0 = time.time()
bpy.ops.render.render(animation=True)
timings["specular_s"] = time.time() - t0
if not passes:
    # The target needs only the beauty pass: leave the others out.
    vl.use_pass_object_index = False
    vl.use_pass_vector = False
    set_bsdf(mp["target_bsdf"])
    # Glint lamps and window panes left out of the target altogether: invisible to its diffuse surface already, they
    # would still take a share of its light samples (grain, and an exposure metered on it).
    for o in glossy_only_lights:
        o.hide_render = True
    if independent:
        scene.cycles.seed = (rp["seed"] + 0x2545F491) % 0x7FFFFFFF
    r.filepath = f"{out}/diffuse_"
    t0 = time.time()
    bpy.ops.render.render(animation=True)
    timings["diffuse_s"] = time.time() - t0
timings["total_s"] = time.time() - t_start
json.dump({"blender_version": bpy.app.version_string, "timings": timings}, open(f"{out}/blender.json", "w"))
