//! The path-log format v1: header, label tables, path trie, contribution blocks, index.
//!
//! A renderer writes a log through [`writer::LogWriter`] (the same public API the bundled
//! tracer uses); every later question is answered from it through [`reader::LogReader`].
//! The byte-level specification is `docs/log-format.md`.
//!
//! This module knows nothing of LPEs or the tracer: it stores event strings (as a prefix
//! trie of [`Event`](crate::event::Event)s) and RGB contributions per pixel.
//!
//! Layers:
//! - [`format`]: constants, the serde header, the fixed-size block header;
//! - [`trie`]: the concurrent trie builder and the finished, preorder-numbered [`trie::PathTrie`];
//! - [`block`]: accumulating one block of pixels, encoding and decoding it (zero-copy for
//!   raw blocks);
//! - [`writer`], [`reader`]: files, atomic finish, validation, salvage.

pub mod block;
pub mod error;
pub mod format;
pub mod index;
pub mod reader;
pub mod trie;
pub mod writer;

pub use error::{LogError, LogErrorKind};
pub use format::{BlockCodec, ColourCodec, LogHeader, LogMode, RenderInfo, ValuePolicy};
pub use reader::{LogReader, SalvageReport, VerifyReport};
pub use trie::{EventKey, FinishedTrie, LocalTrie, NodeId, PathTrie, TrieBuilder, TrieCache};
pub use writer::{FinishTimes, LogSummary, LogWriter, WriterOptions};

/// A pixel's id: `y * width + x`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub struct PixelId(pub u32);

impl PixelId {
    pub fn new(x: u32, y: u32, width: u32) -> PixelId {
        PixelId(y * width + x)
    }
    pub fn xy(self, width: u32) -> (u32, u32) {
        (self.0 % width, self.0 / width)
    }
}
