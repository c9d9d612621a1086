//! spade-datagen: paired specular/diffuse video datasets rendered with Blender.
//!
//! [`plan`] decides every scene in Rust (object, material, texture, world, lights, camera path)
//! from a seed and an index; [`render`] hands each plan to one Blender process running the
//! compiled-in `blender/render_scene.py`, converts its passes into a sequence folder (specular,
//! diffuse, mask, flow, meta.json) and keeps the manifest valid after every sequence; `merge`
//! joins shards. The `spade-datagen` binary parses arguments into these.
//!
//! Two recipes: SPADE-mini's ([`plan`]) and SPADE-2's ([`spade2`]: Blender's environment maps,
//! photographs, generated [`print`], scene families with glare over detail, camera paths that
//! uncover it, camera [`artefacts`] on the input, [`glare`] statistics in meta.json).
pub mod artefacts;
pub mod glare;
pub mod plan;
pub mod print;
pub mod render;
pub mod spade2;
