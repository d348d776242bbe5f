//! Parser: placeholder, being written.
