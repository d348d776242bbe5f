//! Typed errors of reading and writing logs: every one names where in the file it was found.

use std::fmt;

/// What went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LogErrorKind {
    /// An I/O error (message of the OS error).
    Io(String),
    /// The file does not begin with the pathlog magic (of a log, or of an index): it is
    /// no such file at all. `found` holds its first bytes (at most 8; none for an empty
    /// file), `what` names the kind of file expected (`"log"` or `"index"`).
    BadMagic { what: &'static str, found: Vec<u8> },
    /// A format version this reader does not know.
    UnknownVersion(u32),
    /// The file ends before a structure it announces.
    Truncated { needed: u64, available: u64 },
    /// A checksum does not match.
    BadCrc { stored: u32, computed: u32 },
    /// Counts or lengths that contradict each other or the file size.
    Inconsistent(String),
    /// A node id outside the trie.
    NodeOutOfRange { node: u32, nodes: u32 },
    /// A pixel id outside the image, or pixels out of order.
    PixelOutOfRange { pixel: u32, pixels: u32 },
    /// The header could not be decoded.
    Header(String),
    /// Decompression failed.
    Decompress(String),
    /// A path-space index that was built for another log (or another version of it).
    StaleIndex(String),
    /// A writer was used wrongly (e.g. an event with a label id outside the tables).
    Usage(String),
    /// [`LogWriter::finish_or_cancel`](crate::log::LogWriter::finish_or_cancel) was asked
    /// to stop: nothing was written under the log's name.
    Cancelled,
}

/// An error with its location: the block (if any) and the byte offset in the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogError {
    pub kind: LogErrorKind,
    /// The block index, when the error is inside a block.
    pub block: Option<u32>,
    /// Byte offset in the file where the offending structure begins.
    pub offset: u64,
    /// The file, when known.
    pub path: Option<String>,
}

impl LogError {
    pub fn new(kind: LogErrorKind, offset: u64) -> LogError {
        LogError {
            kind,
            block: None,
            offset,
            path: None,
        }
    }

    pub fn in_block(mut self, block: u32) -> LogError {
        self.block = Some(block);
        self
    }

    pub fn with_path(mut self, path: impl Into<String>) -> LogError {
        self.path = Some(path.into());
        self
    }

    pub fn io(e: &std::io::Error, offset: u64) -> LogError {
        LogError::new(LogErrorKind::Io(e.to_string()), offset)
    }

    pub fn inconsistent(msg: impl Into<String>, offset: u64) -> LogError {
        LogError::new(LogErrorKind::Inconsistent(msg.into()), offset)
    }

    pub fn usage(msg: impl Into<String>) -> LogError {
        LogError::new(LogErrorKind::Usage(msg.into()), 0)
    }
}

impl fmt::Display for LogErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LogErrorKind::Io(m) => write!(f, "I/O error: {m}"),
            LogErrorKind::BadMagic { what, found } => {
                write!(f, "not a pathlog {what} ({})", describe_start(found))
            }
            LogErrorKind::UnknownVersion(v) => {
                write!(
                    f,
                    "unknown log format version {v} (this pathlog reads version 1)"
                )
            }
            LogErrorKind::Truncated { needed, available } => {
                write!(f, "truncated: {needed} bytes needed, {available} available")
            }
            LogErrorKind::BadCrc { stored, computed } => write!(
                f,
                "checksum mismatch (stored {stored:08x}, computed {computed:08x}): the data is corrupt"
            ),
            LogErrorKind::Inconsistent(m) => write!(f, "inconsistent: {m}"),
            LogErrorKind::NodeOutOfRange { node, nodes } => {
                write!(f, "node id {node} outside the trie of {nodes} nodes")
            }
            LogErrorKind::PixelOutOfRange { pixel, pixels } => {
                write!(
                    f,
                    "pixel id {pixel} outside the image of {pixels} pixels or out of order"
                )
            }
            LogErrorKind::Header(m) => write!(f, "bad header: {m}"),
            LogErrorKind::Decompress(m) => write!(f, "decompression failed: {m}"),
            LogErrorKind::StaleIndex(m) => write!(f, "stale index: {m}"),
            LogErrorKind::Usage(m) => write!(f, "{m}"),
            LogErrorKind::Cancelled => write!(f, "finishing the log was cancelled"),
        }
    }
}

/// What a file that is not the pathlog file expected starts with, in words: its first bytes
/// (as text when they are printable ASCII, else in hex), and what kind of file they mark
/// when it is a common one.
fn describe_start(found: &[u8]) -> String {
    if found.is_empty() {
        return "the file is empty".into();
    }
    let known: &[(&[u8], &str)] = &[
        (b"PATHLOG\0", "a pathlog log"),
        (b"PLOGIDX\0", "a path-space index: give its log"),
        (&[0x76, 0x2f, 0x31, 0x01], "an OpenEXR image"),
        (b"\x89PNG", "a PNG image"),
        (&[0xff, 0xd8, 0xff], "a JPEG image"),
        (b"PK\x03\x04", "a zip archive"),
        (&[0x28, 0xb5, 0x2f, 0xfd], "a zstd stream"),
        (&[0x1f, 0x8b], "a gzip stream"),
        (b"<?xml", "an XML document"),
        (b"\x7fELF", "an executable"),
    ];
    let printable = found
        .iter()
        .filter(|&&c| c.is_ascii_graphic() || c == b' ')
        .count();
    let shown = if printable * 2 >= found.len() {
        format!("\"{}\"", found.escape_ascii())
    } else {
        found
            .iter()
            .map(|c| format!("{c:02x}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let kind = known
        .iter()
        .find(|(m, _)| found.starts_with(m))
        .map_or(String::new(), |(_, k)| format!(": {k}"));
    format!("file starts with {shown}{kind}")
}

impl LogErrorKind {
    /// Whether the file is not the kind of file expected at all (no pathlog magic): nothing
    /// in it can be salvaged or verified.
    pub fn is_wrong_file(&self) -> bool {
        matches!(self, LogErrorKind::BadMagic { .. })
    }
}

impl fmt::Display for LogError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(p) = &self.path {
            write!(f, "{p}: ")?;
        }
        match (&self.kind, self.block) {
            // A misuse of an API has no place in a file: no byte position; a file that is
            // not a pathlog file at all is named by what it starts with.
            (
                LogErrorKind::Usage(_) | LogErrorKind::Cancelled | LogErrorKind::BadMagic { .. },
                None,
            ) => write!(f, "{}", self.kind),
            // The file could not be opened or mapped: no position in it either.
            (LogErrorKind::Io(_), None) if self.offset == 0 => write!(f, "{}", self.kind),
            (_, Some(b)) => write!(f, "block {b} at byte {}: {}", self.offset, self.kind),
            (_, None) => write!(f, "at byte {}: {}", self.offset, self.kind),
        }
    }
}

impl std::error::Error for LogError {}
