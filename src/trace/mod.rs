//! The path tracer: scene loading, geometry, materials, lights, integrator.
//!
//! Not yet implemented (issue 4). Writes logs through [`crate::log`]'s public writer API.
