//! V-Ray presets by name: placeholder, being written.
