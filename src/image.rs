//! Multi-layer EXR output shared by the evaluator and the tracer's beauty image.
//!
//! Not yet implemented.
