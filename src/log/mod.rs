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
//! - [`format`](mod@format): constants, the serde header, the fixed-size block header;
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
    /// The id of pixel (`x`, `y`) of an image `width` pixels wide: `y * width + x`.
    ///
    /// Requires `x < width` (and an id below 2^32): an `x` at or beyond the width would
    /// silently name a pixel of a later row. This is checked by a `debug_assert!` only (the
    /// constructor is on a renderer's hot path); [`PixelId::checked`] checks always.
    #[inline]
    pub fn new(x: u32, y: u32, width: u32) -> PixelId {
        debug_assert!(
            x < width,
            "pixel x {x} is outside an image {width} pixels wide"
        );
        PixelId(y.wrapping_mul(width).wrapping_add(x))
    }

    /// [`PixelId::new`], or `None` if `x >= width` or the id does not fit 32 bits.
    pub fn checked(x: u32, y: u32, width: u32) -> Option<PixelId> {
        if x >= width {
            return None;
        }
        y.checked_mul(width)?.checked_add(x).map(PixelId)
    }

    /// The (x, y) of this id in an image `width` pixels wide (`width` must not be 0).
    pub fn xy(self, width: u32) -> (u32, u32) {
        (self.0 % width, self.0 / width)
    }
}
