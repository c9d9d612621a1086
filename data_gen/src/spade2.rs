//! The SPADE-2 recipe: real light (Blender's own environment maps, key lights that clip), real
//! texture (photographs, generated print), scene families where glare over detail is the
//! everyday case, camera paths that uncover what the glare hides, and camera artefacts on the
//! input. Like SPADE-mini's, every choice is made here from (seed, index) and saved in the plan.
//!
//! Held out: a quarter of every pool (sorted, every fourth from the fourth: 2 of Blender's 8
//! worlds, 3 of 12 photographs, a quarter of the fonts) is only ever used by the `heldout` split,
//! whose sequences use only those; train, val and test use the other three quarters.

use crate::artefacts::ArtefactPlan;
use crate::plan::*;
use crate::print::{PrintKind, PrintPlan};
use spade_core::dataset::{MaterialClass, Split};
use spade_core::rng::Rng;

/// The scene families and their shares of SPADE-2.
pub const SCENES: [(&str, f64); 6] = [
    ("print", 0.25),
    ("picture", 0.15),
    ("packaging", 0.20),
    ("lacquer", 0.10),
    ("screen", 0.10),
    ("object", 0.20),
];

/// Share of sequences whose key light is set to clip (the rest can still clip on bright worlds).
pub const GLARE_SHARE: f64 = 0.7;

/// The held-out quarter of a sorted pool (or the rest); a pool too small to split is shared.
pub fn pool(items: &[String], heldout: bool) -> Vec<String> {
    if items.len() < 4 {
        return items.to_vec();
    }
    items
        .iter()
        .enumerate()
        .filter(|(i, _)| (i % 4 == 3) == heldout)
        .map(|(_, s)| s.clone())
        .collect()
}

/// Split by object from a seeded permutation of all indices: 70/10/10/10 train, val, test, heldout.
pub fn split_of(seed: u64, total: usize, index: usize) -> Split {
    let mut order: Vec<usize> = (0..total).collect();
    let mut rng = Rng::new(seed ^ 0x5ADE_0002);
    for i in (1..order.len()).rev() {
        let j = rng.below(i + 1);
        order.swap(i, j);
    }
    let pos = order.iter().position(|&o| o == index).unwrap_or(0);
    let tenth = ((total as f64 * 0.1).round() as usize).max(if total >= 4 { 1 } else { 0 });
    if pos < tenth {
        Split::Test
    } else if pos < 2 * tenth {
        Split::Val
    } else if pos < 3 * tenth {
        Split::Heldout
    } else {
        Split::Train
    }
}

fn pick_scene(rng: &mut Rng) -> &'static str {
    let u = rng.f64();
    let mut acc = 0.0;
    for (name, share) in SCENES {
        acc += share;
        if u < acc {
            return name;
        }
    }
    SCENES[SCENES.len() - 1].0
}

fn flat(family: Family) -> bool {
    matches!(family, Family::Page | Family::Board | Family::Phone)
}

fn object_of(family: Family, rng: &mut Rng) -> ObjectPlan {
    let a = family.aspect();
    let mut raw: Vec<f64> = a.iter().map(|v| v * rng.range(0.9, 1.1)).collect();
    let bend_deg = if rng.f64() < 0.5 { 0.0 } else { rng.range(15.0, 70.0) };
    let bend_axis = *rng.pick(&["x", "y"]);
    if family == Family::Page && bend_deg > 0.0 {
        // A sheet of length L bent by angle t: chord 2 (L/t) sin(t/2), rise (L/t)(1 - cos(t/2)).
        let i = if bend_axis == "y" { 0 } else { 1 };
        let (l, t) = (raw[i], bend_deg.to_radians());
        raw[i] = 2.0 * l / t * (t / 2.0).sin();
        raw[2] = l / t * (1.0 - (t / 2.0).cos()) + a[2];
    }
    let m = raw[0].max(raw[1]).max(raw[2]);
    let dims = [2.0 * raw[0] / m, 2.0 * raw[1] / m, 2.0 * raw[2] / m];
    let params = match family {
        Family::Page => serde_json::json!({"bend_deg": bend_deg, "bend_axis": bend_axis}),
        Family::Board => serde_json::json!({"bevel": rng.range(0.005, 0.02)}),
        Family::Phone => serde_json::json!({"bevel": rng.range(0.03, 0.08)}),
        _ => unreachable!("only flat families are planned here"),
    };
    ObjectPlan {
        family,
        category: family.category().into(),
        dims,
        params,
    }
}

fn photo_texture(rng: &mut Rng, photos: &[String], projection: &str) -> Option<ImagePlan> {
    if photos.is_empty() {
        return None;
    }
    Some(ImagePlan {
        file: rng.pick(photos).clone(),
        projection: projection.into(),
        scale: if matches!(projection, "flat" | "uv") {
            1.0
        } else {
            rng.range(0.5, 1.2)
        },
        offset: [rng.f64(), rng.f64()],
    })
}

fn print_plan(rng: &mut Rng, fonts: &[String], kind: PrintKind) -> Option<PrintPlan> {
    if fonts.is_empty() {
        return None;
    }
    let (width, height) = match kind {
        PrintKind::Page => (768, 1086),
        PrintKind::Receipt => (512, 1024),
        _ => (1024, 768),
    };
    let light = rng.range(0.82, 0.97);
    let tint = [light, light * rng.range(0.96, 1.0), light * rng.range(0.9, 1.0)];
    let ink_v = rng.range(0.02, 0.15);
    let h = rng.f64();
    Some(PrintPlan {
        kind,
        font: rng.pick(fonts).clone(),
        heading_font: rng.pick(fonts).clone(),
        width,
        height,
        paper: tint,
        ink: [ink_v, ink_v, ink_v * rng.range(1.0, 2.0)],
        accent: hsv(h, rng.range(0.5, 0.95), rng.range(0.35, 0.8)),
        body_px: rng.range(14.0, 28.0),
        seed: rng.next_u64(),
    })
}

fn print_image(projection: &str) -> ImagePlan {
    ImagePlan {
        file: "print.png".into(),
        projection: projection.into(),
        scale: 1.0,
        offset: [0.0, 0.0],
    }
}

fn bsdf(metallic: f64, specular: f64, roughness: f64) -> BsdfPlan {
    BsdfPlan {
        metallic,
        specular,
        roughness,
    }
}

fn image_material(
    class: MaterialClass,
    image: ImagePlan,
    print: Option<PrintPlan>,
    spec: BsdfPlan,
    coat: Option<CoatPlan>,
    lum: f64,
) -> MaterialPlan {
    MaterialPlan {
        class,
        texture: TexturePlan {
            kind: "image".into(),
            scale: image.scale,
            detail: 0.0,
            color_a: [0.5; 3],
            color_b: [0.5; 3],
            image: Some(image),
        },
        target_bsdf: bsdf(0.0, 0.0, spec.roughness),
        specular_bsdf: spec,
        albedo_luminance: lum,
        coat,
        print,
    }
}

/// The material of a scene family; `photos` and `fonts` are the split's pools.
fn plan_scene_material(rng: &mut Rng, scene: &str, family: Family, photos: &[String], fonts: &[String]) -> MaterialPlan {
    match scene {
        "print" => {
            let kind = *rng.pick(&[PrintKind::Page, PrintKind::Page, PrintKind::Receipt, PrintKind::Ticket]);
            let gloss = bsdf(0.0, rng.range(0.5, 0.9), rng.range(0.06, 0.22));
            match (rng.f64() < 0.35, photo_texture(rng, photos, "uv")) {
                (true, Some(img)) => image_material(MaterialClass::Other, img, None, gloss, None, 0.4),
                _ => match print_plan(rng, fonts, kind) {
                    Some(p) => image_material(MaterialClass::Other, print_image("uv"), Some(p), gloss, None, 0.85),
                    None => plan_material(rng, spade_core::dataset::GtMode::SameRoughness),
                },
            }
        }
        "picture" => {
            let coat = Some(CoatPlan {
                clearcoat: 1.0,
                roughness: rng.range(0.01, 0.06),
            });
            let base = bsdf(0.0, rng.range(0.2, 0.5), rng.range(0.3, 0.6));
            match photo_texture(rng, photos, "flat") {
                Some(img) => image_material(MaterialClass::Other, img, None, base, coat, 0.4),
                None => plan_material(rng, spade_core::dataset::GtMode::SameRoughness),
            }
        }
        "packaging" => {
            let projection = if matches!(family, Family::Can | Family::Bottle) {
                "tube"
            } else {
                "box"
            };
            let gloss = bsdf(0.0, rng.range(0.6, 1.0), rng.range(0.04, 0.18));
            let kind = *rng.pick(&[PrintKind::Label, PrintKind::Label, PrintKind::Ticket]);
            match print_plan(rng, fonts, kind) {
                Some(p) => image_material(MaterialClass::Plastic, print_image(projection), Some(p), gloss, None, 0.6),
                None => plan_material(rng, spade_core::dataset::GtMode::SameRoughness),
            }
        }
        "lacquer" => {
            let a = hsv(rng.range(0.05, 0.1), rng.range(0.5, 0.8), rng.range(0.35, 0.65));
            let b = a.map(|v| v * rng.range(0.45, 0.7));
            let roughness = rng.range(0.25, 0.5);
            MaterialPlan {
                class: MaterialClass::WoodOrganic,
                texture: TexturePlan {
                    kind: "wave".into(),
                    scale: rng.range(1.5, 5.0),
                    detail: rng.range(2.0, 6.0),
                    color_a: a,
                    color_b: b,
                    image: None,
                },
                specular_bsdf: bsdf(0.0, 0.3, roughness),
                target_bsdf: bsdf(0.0, 0.0, roughness),
                albedo_luminance: 0.3,
                coat: Some(CoatPlan {
                    clearcoat: 1.0,
                    roughness: rng.range(0.02, 0.08),
                }),
                print: None,
            }
        }
        "screen" => {
            let v = rng.range(0.01, 0.04);
            MaterialPlan {
                class: MaterialClass::Other,
                texture: TexturePlan {
                    kind: "noise".into(),
                    scale: rng.range(20.0, 60.0),
                    detail: 2.0,
                    color_a: [v, v, v * 1.2],
                    color_b: [v * 0.8, v * 0.8, v],
                    image: None,
                },
                specular_bsdf: bsdf(0.0, 0.5, rng.range(0.02, 0.08)),
                target_bsdf: bsdf(0.0, 0.0, 0.05),
                albedo_luminance: v,
                coat: Some(CoatPlan {
                    clearcoat: 1.0,
                    roughness: 0.01,
                }),
                print: None,
            }
        }
        _ => {
            // Today's procedural library, metals included; a photograph on a share of the rest.
            let mut m = plan_material(rng, spade_core::dataset::GtMode::SameRoughness);
            if m.class != MaterialClass::Metallic
                && rng.f64() < 0.4
                && let Some(img) = photo_texture(rng, photos, "box")
            {
                m.texture.kind = "image".into();
                m.texture.scale = img.scale;
                m.texture.image = Some(img);
            }
            m
        }
    }
}

/// A camera path that uncovers: orbit (steady turn), arc (turn and rise), handheld (drift with
/// shake); every one with a smooth hand-held shake on top. Flat objects are seen from above.
fn plan_path(rng: &mut Rng, frames: usize, is_flat: bool) -> (String, f64, Vec<[f64; 2]>) {
    let (pmin, pmax) = if is_flat { (12.0, 62.0) } else { (POLAR_MIN_DEG, POLAR_MAX_DEG) };
    let az0 = rng.range(0.0, 360.0);
    let p0 = if is_flat { rng.range(20.0, 50.0) } else { rng.range(60.0, 110.0) };
    let sign = if rng.f64() < 0.5 { -1.0 } else { 1.0 };
    let kind = *rng.pick(&["orbit", "orbit", "arc", "handheld"]);
    let (daz, dp, shake) = match kind {
        "orbit" => (sign * rng.range(1.5, 4.0), rng.range(-0.3, 0.3), rng.range(0.1, 0.4)),
        "arc" => (
            sign * rng.range(0.8, 2.5),
            if rng.f64() < 0.5 { -1.0 } else { 1.0 } * rng.range(0.8, 1.8),
            rng.range(0.1, 0.4),
        ),
        _ => (sign * rng.range(1.0, 2.5), rng.range(-0.5, 0.5), rng.range(0.4, 1.0)),
    };
    let (f1, f2) = (rng.range(0.04, 0.12), rng.range(0.18, 0.33));
    let ph: [f64; 4] = std::array::from_fn(|_| rng.range(0.0, std::f64::consts::TAU));
    let mut out = Vec::with_capacity(frames);
    let mut polar = p0;
    for t in 0..frames {
        let tf = t as f64;
        let wob = |a: f64, b: f64| {
            shake * (0.65 * (std::f64::consts::TAU * f1 * tf + a).sin() + 0.35 * (std::f64::consts::TAU * f2 * tf + b).sin())
        };
        let az = az0 + daz * tf + wob(ph[0], ph[1]);
        let p = (polar + wob(ph[2], ph[3])).clamp(pmin, pmax);
        out.push([az, p]);
        polar = (polar + dp).clamp(pmin + 2.0, pmax - 2.0);
    }
    (kind.into(), shake, out)
}

fn plan_lights2(rng: &mut Rng, cam: [f64; 2], is_flat: bool, glare: bool) -> Vec<LightPlan> {
    let mut lights = plan_lights(rng, cam[0], 90.0 - cam[1]);
    let key = &mut lights[0];
    if is_flat {
        // The key where a flat surface mirrors it into the first view, a little off so the
        // highlight starts on the surface and the path carries it across.
        key.azimuth_deg = cam[0] + 180.0 + rng.range(-12.0, 12.0);
        key.elevation_deg = (90.0 - cam[1] + rng.range(-8.0, 8.0)).clamp(20.0, 80.0);
    }
    if glare {
        // A small source: the same light on the diffuse surface, a far brighter mirror image
        // (radiance grows as 1/size^2), so the highlight clips while the target does not.
        key.energy_w *= rng.range(0.8, 1.5);
        key.size = rng.range(0.1, 0.3);
    }
    lights
}

/// The glint lamps of sequence `index`, with probability `share`: one to three small (0.03-0.15
/// wide) area lights within 50 degrees of the first view's direction (so that their mirror points
/// face the camera), each of a black body's colour at 2500-10000 K (drawn log-uniformly, linear
/// RGB, largest channel 1) and 1-3 times the key's power. They are seen only in glossy reflection
/// (`LightPlan::glossy_only`): their mirror images on glossy curved surfaces are bright, often
/// clipped glints of their colour, while the target and the auto exposure are the scene's
/// without them, as for a small bright source whose light on a diffuse surface is slight. These
/// are the glints over coloured surfaces, with the surface under them known, that the renders
/// otherwise lack. Drawn from their own random stream: the rest of the plan is the same with and
/// without them. `cam` is the first view's [azimuth, polar angle] in degrees.
pub fn glint_lights(seed: u64, index: usize, share: f64, key: &LightPlan, cam: [f64; 2]) -> Vec<LightPlan> {
    let mut rng = Rng::for_sequence(seed ^ 0x6C1_7A4D, index as u64);
    if rng.f64() >= share {
        return Vec::new();
    }
    let n = 1 + (rng.f64() * 3.0) as usize;
    let (lo, hi) = spade_core::frame::LAMP_KELVIN;
    (0..n.min(3))
        .map(|_| {
            let kelvin = lo as f64 * (hi as f64 / lo as f64).powf(rng.f64());
            let colour = spade_core::frame::black_body_linear(kelvin as f32).map(f64::from);
            LightPlan {
                name: "glint".into(),
                azimuth_deg: cam[0] + rng.range(-50.0, 50.0),
                elevation_deg: (90.0 - cam[1] + rng.range(-15.0, 35.0)).clamp(5.0, 85.0),
                distance: rng.range(3.0, 5.0),
                energy_w: key.energy_w * rng.range(1.0, 3.0),
                size: rng.range(0.03, 0.15),
                color: colour,
                glossy_only: true,
                size_y: None,
            }
        })
        .collect()
}

/// The colour temperatures of window light, kelvin: from lamp-lit rooms (and sunsets) to overcast
/// daylight.
pub const WINDOW_KELVIN: (f64, f64) = (2700.0, 7500.0);
/// The radiance of a window pane against the key's at its nominal 1.2 side (the key of a glare
/// scene is smaller, and brighter per area; the window is not), drawn log-uniformly.
pub const WINDOW_RADIANCE: (f64, f64) = (0.04, 0.4);

/// The window of sequence `index`, with probability `share`: a grid of one to six upright
/// rectangular panes (1-3 columns, 1-2 rows, each 0.5-1.2 wide and 1-2 times as tall, bars of
/// 6-15% of a pane's width between them) 2-3.5 away, its centre within 40 degrees of the first
/// view's direction in azimuth and from 10 below to 30 above it in elevation, one colour of a
/// black body at `WINDOW_KELVIN`, each pane's radiance `WINDOW_RADIANCE` times the key's
/// nominal. Seen only in glossy reflection (`LightPlan::glossy_only`), like the glint lamps: the
/// window's mirror image on a glossy body is a large, soft sheet of light, mostly unclipped,
/// crossed by the bars, over a surface whose colour the target keeps; the target and the exposure
/// are those of the scene without it. The real clips' glare is mostly of this kind (a room's window
/// on a glazed cup). Drawn from its own random stream.
pub fn window_lights(seed: u64, index: usize, share: f64, key: &LightPlan, cam: [f64; 2]) -> Vec<LightPlan> {
    let mut rng = Rng::for_sequence(seed ^ 0x91D_0775, index as u64);
    if rng.f64() >= share {
        return Vec::new();
    }
    let (cols, rows) = *rng.pick(&[(1, 1), (2, 1), (3, 1), (1, 2), (2, 2), (3, 2)]);
    let w = rng.range(0.5, 1.2);
    let h = w * rng.range(1.0, 2.0);
    let bar = w * rng.range(0.06, 0.15);
    let distance = rng.range(2.0, 3.5);
    let az = cam[0] + rng.range(-40.0, 40.0);
    let el = 90.0 - cam[1] + rng.range(-10.0, 30.0);
    // Every pane above the horizon and short of the zenith.
    let half = ((rows - 1) as f64 / 2.0 * (h + bar) / distance).atan().to_degrees();
    let el = el.clamp(5.0 + half, 80.0 - half);
    let (lo, hi) = WINDOW_KELVIN;
    let kelvin = lo * (hi / lo).powf(rng.f64());
    let colour = spade_core::frame::black_body_linear(kelvin as f32).map(f64::from);
    let (rlo, rhi) = WINDOW_RADIANCE;
    let radiance = key.energy_w / (1.2 * 1.2) * rlo * (rhi / rlo).powf(rng.f64());
    let mut panes = Vec::with_capacity(cols * rows);
    for j in 0..rows {
        for i in 0..cols {
            // Each pane's centre, as the angles it is seen at from the object's centre.
            let dx = (i as f64 - (cols - 1) as f64 / 2.0) * (w + bar);
            let dy = (j as f64 - (rows - 1) as f64 / 2.0) * (h + bar);
            let e = el + (dy / distance).atan().to_degrees();
            panes.push(LightPlan {
                name: "window".into(),
                azimuth_deg: az + (dx / (distance * e.to_radians().cos())).atan().to_degrees(),
                elevation_deg: e,
                distance,
                energy_w: radiance * w * h,
                size: w,
                color: colour,
                glossy_only: true,
                size_y: Some(h),
            });
        }
    }
    panes
}

pub fn plan(settings: &Settings, index: usize) -> Result<ScenePlan, PlanError> {
    let mut rng = Rng::for_sequence(settings.seed, index as u64);
    let split = split_of(settings.seed, settings.sequences, index);
    let heldout = split == Split::Heldout;
    let (worlds, photos, fonts) = (
        pool(&settings.worlds, heldout),
        pool(&settings.photos, heldout),
        pool(&settings.fonts, heldout),
    );
    let scene = pick_scene(&mut rng);
    let family = match scene {
        "print" => Family::Page,
        "picture" | "lacquer" => Family::Board,
        "screen" => Family::Phone,
        "packaging" => *rng.pick(&[Family::BevelBox, Family::Can, Family::Bottle]),
        _ => *rng.pick(&Family::ALL),
    };
    let mut object = if flat(family) {
        object_of(family, &mut rng)
    } else {
        plan_object(&mut rng)
    };
    if !flat(family) && object.family != family {
        // Packaging: today's generator, for the chosen family.
        let mut r2 = Rng::new(rng.next_u64());
        loop {
            let o = plan_object(&mut r2);
            if o.family == family {
                object = o;
                break;
            }
        }
    }
    let is_flat = flat(object.family);
    let material = plan_scene_material(&mut rng, scene, object.family, &photos, &fonts);
    let user_hdri = !settings.hdris.is_empty() && rng.f64() < 0.3;
    let mut world = if user_hdri {
        let mut w = plan_world(&mut rng, &settings.hdris);
        w.source = Some("user".into());
        w
    } else if !worlds.is_empty() && rng.f64() < 0.75 {
        WorldPlan {
            kind: format!("hdri:{}", rng.pick(&worlds)),
            strength: rng.range(0.25, 0.9),
            sun_elevation_deg: 0.0,
            sun_rotation_deg: rng.range(0.0, 360.0),
            top: [0.0; 3],
            bottom: [0.0; 3],
            source: Some("blender-studiolight".into()),
        }
    } else {
        plan_world(&mut rng, &[])
    };
    if world.kind == "sky" {
        world.strength = rng.range(0.04, 0.1);
    }
    let (path, shake, frames) = plan_path(&mut rng, settings.frames.max(1), is_flat);
    let half_fov_tan = SENSOR_MM / 2.0 / LENS_MM;
    let (distance, fill_first, fill_min, fill_max, framing_factor) = frame_camera(object.dims, &frames, half_fov_tan)?;
    let positions = positions(&frames, distance);
    let glare = rng.f64() < GLARE_SHARE;
    let mut lights = plan_lights2(&mut rng, frames[0], is_flat, glare);
    if settings.glint_lights > 0.0 {
        let glints = glint_lights(settings.seed, index, settings.glint_lights, &lights[0], frames[0]);
        lights.extend(glints);
    }
    if settings.window_lights > 0.0 {
        let window = window_lights(settings.seed, index, settings.window_lights, &lights[0], frames[0]);
        lights.extend(window);
    }
    let table = (is_flat || rng.f64() < 0.3).then(|| {
        let g = rng.range(0.15, 0.6);
        let c = hsv(rng.range(0.0, 0.15), rng.range(0.1, 0.5), g);
        TablePlan {
            color_a: c,
            color_b: c.map(|v| v * rng.range(0.6, 0.9)),
            scale: rng.range(2.0, 8.0),
            z: -object.dims[2] / 2.0,
        }
    });
    let keys: Vec<CameraKeyPlan> = frames
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 4 == 0 || *i + 1 == frames.len())
        .map(|(i, f)| CameraKeyPlan {
            time: i as f64,
            azimuth_deg: f[0],
            polar_deg: f[1],
        })
        .collect();
    let camera = CameraPlan {
        lens_mm: LENS_MM,
        sensor_mm: SENSOR_MM,
        distance,
        keys,
        angular_displacement_deg: angular_displacement(&frames),
        path_length_deg: path_length(&frames),
        frames,
        positions,
        fill_first,
        fill_min,
        fill_max,
        framing_factor,
        path: Some(path),
        shake_deg: Some(shake),
    };
    let exposure = rng.range(-0.4, 0.15);
    let artefacts = ArtefactPlan::random(&mut rng);
    let render = render_plan(settings, &mut rng, Some(exposure));
    Ok(ScenePlan {
        id: format!("seq_{index:05}"),
        index: index as u64,
        seed: settings.seed,
        frames: settings.frames,
        split,
        object_id: format!("obj_{index:05}"),
        object,
        material,
        world,
        lights,
        camera,
        render,
        scene: Some(scene.into()),
        table,
        glare_light: Some(glare),
        artefacts: settings.artefacts.then_some(artefacts),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        Settings {
            sequences: 200,
            frames: 24,
            res: 256,
            samples: 16,
            seed: 0,
            gt: spade_core::dataset::GtMode::SameRoughness,
            engine: Engine::Cycles,
            flow: true,
            exr: false,
            fps: 30,
            keyframes: 16,
            assets: vec![],
            hdris: vec![],
            recipe: Recipe::Spade2,
            artefacts: true,
            worlds: (0..8).map(|i| format!("/w/world{i}.exr")).collect(),
            photos: (0..12).map(|i| format!("/p/photo{i:02}.jpg")).collect(),
            fonts: (0..20).map(|i| format!("/f/font{i:02}.ttf")).collect(),
            sources: vec![],
            grain: crate::plan::Grain::Independent,
            glint_lights: 0.0,
            window_lights: 0.0,
            white_glaze: 0.0,
        }
    }

    fn files_of(p: &ScenePlan) -> Vec<String> {
        let mut v = vec![];
        if let Some(w) = p.world.kind.strip_prefix("hdri:") {
            v.push(w.to_string());
        }
        if let Some(i) = &p.material.texture.image {
            v.push(i.file.clone());
        }
        if let Some(pr) = &p.material.print {
            v.push(pr.font.clone());
            v.push(pr.heading_font.clone());
        }
        v
    }

    #[test]
    fn heldout_sequences_use_only_heldout_textures_worlds_and_fonts_and_no_other_split_does() {
        let s = settings();
        let held: Vec<String> = [pool(&s.worlds, true), pool(&s.photos, true), pool(&s.fonts, true)].concat();
        assert_eq!(held.len(), 2 + 3 + 5);
        let mut n_held = 0;
        for i in 0..s.sequences {
            let Ok(p) = plan(&s, i) else { continue };
            for f in files_of(&p).iter().filter(|f| f.starts_with('/')) {
                assert_eq!(held.contains(f), p.split == Split::Heldout, "{} ({:?}) uses {f}", p.id, p.split);
            }
            n_held += (p.split == Split::Heldout) as usize;
        }
        assert_eq!(n_held, 20, "a tenth of the sequences are held out");
    }

    #[test]
    fn every_scene_family_occurs_and_flat_ones_lie_on_a_table_seen_from_above() {
        let s = settings();
        let mut seen = std::collections::BTreeMap::new();
        let mut glare = 0;
        for i in 0..s.sequences {
            let Ok(p) = plan(&s, i) else { continue };
            *seen.entry(p.scene.clone().unwrap()).or_insert(0) += 1;
            glare += p.glare_light.unwrap() as usize;
            if matches!(p.object.family, Family::Page | Family::Board | Family::Phone) {
                assert!(p.table.is_some(), "{}", p.id);
                assert!(p.camera.frames.iter().all(|f| f[1] < 65.0), "{}: seen from above", p.id);
            }
            assert!(p.artefacts.is_some());
            assert!(p.render.exposure_ev.is_some());
        }
        assert_eq!(seen.len(), SCENES.len(), "{seen:?}");
        let share = glare as f64 / s.sequences as f64;
        assert!((share - GLARE_SHARE).abs() < 0.12, "glare share {share}");
    }

    #[test]
    fn paths_move_enough_to_uncover_and_are_smooth() {
        let mut rng = Rng::new(4);
        for _ in 0..200 {
            let is_flat = rng.f64() < 0.5;
            let (kind, shake, f) = plan_path(&mut rng, 24, is_flat);
            assert!(path_length(&f[..9]) > 2.0, "{kind}: moves in 8 frames");
            for w in f.windows(2) {
                // At most 4 deg/frame of turn plus the shake's own speed.
                assert!((w[1][0] - w[0][0]).abs() < 4.0 + 3.0 * shake + 1e-9, "{kind} {w:?}");
            }
        }
    }

    #[test]
    fn spade2_plans_are_deterministic_and_artefacts_switch_off() {
        let mut s = settings();
        assert_eq!(plan(&s, 5), plan(&s, 5));
        s.artefacts = false;
        assert!(plan(&s, 5).unwrap().artefacts.is_none());
        // The resolution does not change the scene: the same sequence at 256 and 1024.
        let mut big = settings();
        big.res = 1024;
        let (a, b) = (plan(&settings(), 7).unwrap(), plan(&big, 7).unwrap());
        assert_eq!((a.object, a.material, a.world, a.camera), (b.object, b.material, b.world, b.camera));
    }

    #[test]
    fn glint_lamps_add_small_coloured_glossy_only_lights_and_change_nothing_else() {
        let off = settings();
        let mut on = settings();
        on.glint_lights = 1.0;
        let mut half = settings();
        half.glint_lights = 0.5;
        let (mut warm, mut cool, mut lit, mut counts) = (0, 0, 0, [0; 4]);
        for i in 0..40 {
            let (a, b) = (plan(&off, i).unwrap(), plan(&on, i).unwrap());
            assert!(a.lights.iter().all(|l| l.name != "glint" && !l.glossy_only));
            // The same scene, one to three lights more.
            let n = b.lights.len() - a.lights.len();
            assert!((1..=3).contains(&n), "sequence {i}: {n} glint lamps");
            counts[n] += 1;
            assert_eq!(&b.lights[..a.lights.len()], &a.lights[..]);
            assert_eq!(
                (&a.object, &a.material, &a.world, &a.camera),
                (&b.object, &b.material, &b.world, &b.camera)
            );
            let key = &a.lights[0];
            for g in &b.lights[a.lights.len()..] {
                assert_eq!(g.name, "glint");
                assert!(g.glossy_only);
                assert!((0.03..0.15).contains(&g.size), "{}", g.size);
                assert!(g.energy_w >= key.energy_w && g.energy_w <= 3.0 * key.energy_w);
                assert!((5.0..=85.0).contains(&g.elevation_deg));
                let top = g.color.iter().cloned().fold(0.0, f64::max);
                assert!(
                    (top - 1.0).abs() < 1e-6 && g.color.iter().all(|c| (0.0..=1.0).contains(c)),
                    "{:?}",
                    g.color
                );
                if g.color[0] == top && g.color[2] < 0.9 {
                    warm += 1;
                }
                if g.color[2] == top && g.color[0] < 0.95 {
                    cool += 1;
                }
            }
            // A share of 0.5 lights some sequences, each with the lamps the share of 1 gives it.
            let c = plan(&half, i).unwrap();
            if c.lights.len() > a.lights.len() {
                lit += 1;
                assert_eq!(c.lights, b.lights);
            }
        }
        assert!(warm >= 10 && cool >= 3, "warm {warm}, cool {cool} lamps");
        assert!(counts[1] > 0 && counts[2] > 0 && counts[3] > 0, "lamps per sequence {counts:?}");
        assert!((10..=30).contains(&lit), "{lit} of 40 lit at a share of 0.5");
    }

    #[test]
    fn a_window_adds_upright_dim_glossy_only_panes_in_a_grid_and_changes_nothing_else() {
        let off = settings();
        let mut on = settings();
        on.window_lights = 1.0;
        let mut both = settings();
        both.window_lights = 1.0;
        both.glint_lights = 1.0;
        let mut glints = settings();
        glints.glint_lights = 1.0;
        let (mut warm, mut cool, mut panes_seen) = (0, 0, std::collections::BTreeSet::new());
        for i in 0..40 {
            let (a, b) = (plan(&off, i).unwrap(), plan(&on, i).unwrap());
            assert!(a.lights.iter().all(|l| l.size_y.is_none()));
            let n = b.lights.len() - a.lights.len();
            assert!((1..=6).contains(&n), "sequence {i}: {n} panes");
            panes_seen.insert(n);
            assert_eq!(&b.lights[..a.lights.len()], &a.lights[..]);
            assert_eq!(
                (&a.object, &a.material, &a.world, &a.camera),
                (&b.object, &b.material, &b.world, &b.camera)
            );
            let key = &a.lights[0];
            let panes = &b.lights[a.lights.len()..];
            let p0 = &panes[0];
            for p in panes {
                assert_eq!(p.name, "window");
                assert!(p.glossy_only);
                let h = p.size_y.expect("a pane is a rectangle");
                // Upright panes, all alike, one colour.
                assert!((0.5..1.2).contains(&p.size) && h >= p.size && h <= 2.0 * p.size, "{} x {h}", p.size);
                assert_eq!(
                    (p.size, p.size_y, p.color, p.distance, p.energy_w),
                    (p0.size, p0.size_y, p0.color, p0.distance, p0.energy_w)
                );
                // Dim: per area, a fraction of the key's nominal radiance (a glint lamp is
                // hundreds of times the key's).
                let ratio = p.energy_w / (p.size * h) / (key.energy_w / 1.44);
                assert!((0.04..=0.4).contains(&ratio), "radiance {ratio} of the key's");
                // Facing the camera's side, so that its mirror image is on the visible surface.
                let dir = |az: f64, polar: f64| {
                    let (a, t) = (az.to_radians(), polar.to_radians());
                    [t.sin() * a.cos(), t.sin() * a.sin(), t.cos()]
                };
                let (k, l) = (&b.camera.keys[0], dir(p.azimuth_deg, 90.0 - p.elevation_deg));
                let v = dir(k.azimuth_deg, k.polar_deg);
                let angle = (v[0] * l[0] + v[1] * l[1] + v[2] * l[2]).clamp(-1.0, 1.0).acos().to_degrees();
                assert!(angle < 70.0, "a pane {angle} degrees off the view");
                assert!((0.0..=90.0).contains(&p.elevation_deg));
            }
            // The panes are a grid: distinct centres, neighbours a pane and a bar apart.
            let mut centres: Vec<_> = panes.iter().map(|p| (p.azimuth_deg, p.elevation_deg)).collect();
            centres.sort_by(|x, y| x.partial_cmp(y).unwrap());
            centres.dedup();
            assert_eq!(centres.len(), n);
            if p0.color[0] > p0.color[2] + 0.2 {
                warm += 1;
            }
            if p0.color[2] >= 0.99 {
                cool += 1;
            }
            // With the glint lamps as well: the same lamps and the same window.
            let (c, g) = (plan(&both, i).unwrap(), plan(&glints, i).unwrap());
            assert_eq!(&c.lights[..g.lights.len()], &g.lights[..]);
            assert_eq!(&c.lights[g.lights.len()..], panes);
        }
        assert!(warm >= 8 && cool >= 4, "warm {warm}, cool {cool} windows");
        assert!(panes_seen.len() >= 4, "pane counts seen: {panes_seen:?}");
    }
}
