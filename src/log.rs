//! The path-log format: header, label tables, path trie, contribution blocks, index.
//!
//! Not yet implemented (issue 3). This module will know nothing of LPEs or the tracer.
