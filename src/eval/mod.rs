//! Re-binning a log into LPE images, explain, batch evaluation.
//!
//! Not yet implemented (issue 5). Uses [`crate::lpe`] and [`crate::log`], never the tracer.
