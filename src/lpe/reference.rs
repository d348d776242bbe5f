//! Reference matcher: placeholder, being written.
