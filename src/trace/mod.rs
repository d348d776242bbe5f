//! The path tracer: scene loading, geometry, materials, lights, integrator.
//!
//! Not yet implemented (issue 4). Writes logs through [`crate::log`]'s public writer API.
//!
//! - [`scene`]: loads a documented subset of Mitsuba 3's XML scene format into a
//!   [`scene::SceneDesc`] (see `docs/scene-reference.md`).

pub mod bsdf;
pub mod geometry;
pub mod integrator;
pub mod mesh;
pub mod render;
pub mod sampler;
pub mod scene;
pub mod world;
