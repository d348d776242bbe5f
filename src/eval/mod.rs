//! Re-binning a log into LPE images, explain, strings, batch evaluation.
//!
//! An LPE image is linear in the contributions: `image_E[p] = Σ over paths π matched by E
//! of contrib[p][π]`. The evaluator therefore
//!
//! 1. matches every **distinct** path of the log once: [`NodeMatches::build`] walks the
//!    trie parent-before-child (ids are preorder), stepping each event once for all the
//!    strings sharing its prefix, and records per trie node a bitset of the expressions that
//!    accept it (light select included);
//! 2. makes one parallel pass over the blocks ([`evaluate`]): each entry's colour is added,
//!    in f64 per pixel, to every expression whose bit is set for its node, and to the beauty
//!    image (every entry). Images are f32, one `width × height × 3` buffer per expression.
//!
//! The hot loop does not depend on the number of expressions: nodes with the same set of
//! matching expressions form a *class* (a few for one expression, tens to hundreds for 32);
//! each entry is added to its class's per-pixel sum (RGB and a count, into one of four
//! interleaved partial sums so consecutive entries do not wait on each other), and once per
//! pixel each class present is spread to its expressions. Past [`MAX_CLASSES`] classes the
//! loop steps each entry's expression bits instead. Both give the same sums up to f64
//! rounding (the order of additions differs); results are deterministic either way.
//!
//! Blocks are read through [`LogReader::block`], which verifies each block's CRC on every
//! read; with raw blocks that check costs about as much as a plain scan of the bytes.
//!
//! Pixel values are the **mean per sample**: the sum of a pixel's matching entries divided
//! by its sample count (as a renderer's frame buffer holds them), unless
//! [`EvalOptions::normalise`] asks for raw sums.
//!
//! Non-finite entries (a NaN or infinite channel) never reach an image: they are skipped and
//! counted, per expression and in total. The check costs nothing on clean pixels: a pixel
//! whose f64 beauty sum is finite held only finite entries (f32 values cannot overflow an
//! f64 sum), so only pixels with a non-finite sum are re-added entry by entry.
//!
//! Other layers: [`spec`] turns user input (expression text, presets, LPE files) into
//! [`LpeSpec`]s with layer-safe names; [`explain`] breaks a pixel or region down into its
//! event strings and says why an expression did or did not take each; [`strings`](mod@strings) lists a
//! log's distinct strings with their energy.

pub mod explain;
mod indexed;
pub mod spec;
pub mod strings;

use rayon::prelude::*;

use crate::diag::Warning;
use crate::event::Alphabet;
use crate::log::{LogError, LogReader, NodeId, PathTrie};
use crate::lpe::{CompileError, CompileOptions, LpeSet, LpeSpec};

pub use explain::{AreaExplanation, ExplainedString, PixelRect, explain_area};
pub use indexed::evaluate_indexed;
pub use spec::{
    ExprList, ExprSource, LpeFile, LpeFileEntry, NamedExpr, SpecError, validate_layer_name,
};
pub use strings::{NodeTotals, StringRow, StringSort, StringsReport, node_totals, strings};

/// Rec. 709 luminance weights, used for every energy figure.
pub const LUMINANCE: [f64; 3] = [0.2126, 0.7152, 0.0722];

/// The luminance of an RGB value.
pub fn luminance(rgb: [f64; 3]) -> f64 {
    LUMINANCE[0] * rgb[0] + LUMINANCE[1] * rgb[1] + LUMINANCE[2] * rgb[2]
}

/// Why an evaluation failed. Every variant names the log (and the expression, block or
/// pixel where it applies).
#[derive(Debug, Clone, thiserror::Error)]
pub enum EvalError {
    /// Reading the log failed (the error names the file, block and offset).
    #[error("{0}")]
    Log(#[from] LogError),
    /// The expressions could not be compiled against this log's labels.
    #[error("{log}: {source}")]
    Compile {
        log: String,
        #[source]
        source: CompileError,
    },
    /// The reader came from salvage and [`EvalOptions::allow_salvaged`] is off.
    #[error(
        "{log}: the log was salvaged (damaged or unfinished); evaluating only its intact \
         blocks needs an explicit opt-in (`--salvage`)"
    )]
    Salvaged { log: String },
    /// The log's blocks contradict each other (overlapping or out-of-image pixel ranges).
    #[error("{log}: block {block}: {detail}")]
    Inconsistent {
        log: String,
        block: usize,
        detail: String,
    },
    /// A request that does not fit the log (a pixel outside the image, an expression index
    /// out of range).
    #[error("{log}: {detail}")]
    Usage { log: String, detail: String },
    /// An image the log's header asks for cannot be allocated (a forged or corrupt header
    /// can claim up to 2^32 - 1 pixels).
    #[error(
        "{log}: cannot allocate {bytes} bytes for the {width} × {height} image of layer \
         `{layer}` (the log's header gives the image size)"
    )]
    TooLarge {
        log: String,
        layer: String,
        width: u32,
        height: u32,
        bytes: u64,
    },
}

/// How pixel values are formed from a pixel's entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Normalise {
    /// Sum of the entries divided by the pixel's sample count (default): the mean per
    /// sample, as a renderer's frame buffer holds it. A pixel with entries but no samples
    /// is divided by 1 and counted in [`Evaluation::pixels_without_samples`].
    #[default]
    MeanPerSample,
    /// The plain sum of the entries.
    Sum,
}

/// Settings of [`evaluate`].
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Accept a reader made by [`LogReader::open_salvage`]: its intact blocks are
    /// evaluated and [`Evaluation::missing`] says which pixels were lost. Default: false.
    pub allow_salvaged: bool,
    /// Default: [`Normalise::MeanPerSample`].
    pub normalise: Normalise,
    /// Keep the beauty image (every entry). Without it [`Evaluation::beauty`] has its
    /// figures but no pixels, saving one image of memory and writes. Default: true.
    pub beauty_image: bool,
    /// Image buffers to reuse (see [`ImagePool`]): an evaluation takes its images from the
    /// pool when it holds some of the right size, and allocates the others. Default: none
    /// (every image is freshly allocated).
    pub images: Option<ImagePool>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            allow_salvaged: false,
            normalise: Normalise::MeanPerSample,
            beauty_image: true,
            images: None,
        }
    }
}

/// Image buffers handed from one evaluation to the next (a batch of frames of one size).
///
/// A fresh image is memory the kernel has not mapped yet: the first write to each of its
/// pages faults, and on the machine of the README's figures that costs about 0.5 ms per MB
/// (12 ms per 1920 × 1080 image), several times what clearing the same memory costs once it
/// is mapped. An evaluation whose [`EvalOptions::images`] names a pool takes images of the
/// right size from it and [`ImagePool::recycle`] gives an evaluation's images back once they
/// are written. A recycled image remembers which pixels may be non-zero
/// ([`LayerImage::nonzero`]): the next evaluation clears only those, each block its own part,
/// in the parallel pass (a layer that stayed black costs nothing, as a fresh one would not).
/// Clones share one pool; it is safe to use from several threads.
#[derive(Debug, Clone, Default)]
pub struct ImagePool {
    free: std::sync::Arc<std::sync::Mutex<Vec<Stale>>>,
}

/// A pooled image, the pixel-id ranges (inclusive, in order, disjoint) outside of which
/// every pixel is `[0.0; 3]`, and the layer it last held (empty if unknown).
#[derive(Debug)]
struct Stale {
    pixels: Vec<[f32; 3]>,
    nonzero: Vec<(u32, u32)>,
    layer: String,
}

impl ImagePool {
    pub fn new() -> ImagePool {
        ImagePool::default()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Stale>> {
        // A panic elsewhere cannot leave the list half-changed (push and pop only).
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// An image of `pixels` pixels with stale contents for layer `layer`, if the pool holds
    /// one: preferably the one that last held the same layer. A page of a fresh image that
    /// was only read (by the EXR writer) maps the kernel's shared zero page, and the first
    /// write to it later is a copy-on-write fault with a TLB shoot-down on every core —
    /// slower than a fresh page. A batch of frames with the same expressions writes each
    /// layer's image where the previous frame wrote it, so it never takes that fault.
    fn take(&self, pixels: usize, layer: &str) -> Option<Stale> {
        let mut free = self.lock();
        let i = free
            .iter()
            .position(|v| v.pixels.len() == pixels && v.layer == layer)
            .or_else(|| free.iter().position(|v| v.pixels.len() == pixels))?;
        Some(free.swap_remove(i))
    }

    /// Gives `image` to the pool, any contents (empty buffers are dropped).
    pub fn put(&self, image: Vec<[f32; 3]>) {
        let Some(last) = image.len().checked_sub(1) else {
            return;
        };
        // Pixel ids are u32: a larger buffer is never taken for a log's image.
        let last = u32::try_from(last).unwrap_or(u32::MAX);
        self.lock().push(Stale {
            pixels: image,
            nonzero: vec![(0, last)],
            layer: String::new(),
        });
    }

    /// Moves the images of `ev` (its layers' and the beauty's pixels) into the pool,
    /// leaving their figures: the pixels of `ev` are empty afterwards.
    pub fn recycle(&self, ev: &mut Evaluation) {
        let mut free = self.lock();
        for l in ev.layers.iter_mut().chain(std::iter::once(&mut ev.beauty)) {
            if !l.pixels.is_empty() {
                free.push(Stale {
                    pixels: std::mem::take(&mut l.pixels),
                    nonzero: std::mem::take(&mut l.nonzero),
                    layer: l.name.clone(),
                });
            }
        }
    }

    /// Images held.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Drops every image held.
    pub fn clear(&self) {
        self.lock().clear();
    }
}

/// Sets to 0 the pixels of `slice` (pixel ids `first ..`) inside the ranges `nonzero` that
/// are not `+0.0` already. A block's range also covers pixels nothing wrote, whose pages may
/// still map the kernel's zero page (read by the EXR writer, never written): writing zeros
/// there would be a copy-on-write fault with a TLB shoot-down, reading them is free.
fn clear_ranges(slice: &mut [[f32; 3]], first: usize, nonzero: &[(u32, u32)]) {
    let last = first + slice.len();
    // The first range that ends at or after `first`.
    let start = nonzero.partition_point(|&(_, hi)| (hi as usize) < first);
    for &(lo, hi) in &nonzero[start..] {
        let (lo, hi) = ((lo as usize).max(first), (hi as usize + 1).min(last));
        if lo >= last {
            break;
        }
        if let Some(s) = slice.get_mut(lo - first..hi.max(lo) - first) {
            for px in s {
                if px.iter().any(|v| v.to_bits() != 0) {
                    *px = [0.0; 3];
                }
            }
        }
    }
}

/// Appends the inclusive range `lo..=hi` to the ordered ranges `v`, merging adjacent ones.
fn push_range(v: &mut Vec<(u32, u32)>, lo: u32, hi: u32) {
    match v.last_mut() {
        Some(last) if last.1.saturating_add(1) >= lo => last.1 = last.1.max(hi),
        _ => v.push((lo, hi)),
    }
}

/// Most distinct match sets ("classes") for the class-sum inner loop of [`evaluate`];
/// beyond it the loop steps each entry's bits.
pub const MAX_CLASSES: usize = 4096;
/// Interleaved partial sums per class: independent add chains for consecutive entries.
const BANKS: usize = 4;

/// Per trie node, the set of expressions that accept its event string (with light select),
/// as `words` u64 words per node; and the nodes grouped into classes of equal sets.
///
/// Classes make the per-entry work of [`evaluate`] independent of the number of
/// expressions and free of data-dependent branches: an entry is added to its class's sum
/// (one 4-wide add: RGB and a count, into one of 4 interleaved partial sums so consecutive
/// entries do not wait for each other), and a pixel's class sums are spread to the
/// expressions once per pixel.
#[derive(Debug, Clone)]
pub struct NodeMatches {
    exprs: usize,
    words: usize,
    bits: Vec<u64>,
    /// Class of each node; class 0 is the empty set.
    class: Vec<u16>,
    /// `words` words per class.
    class_bits: Vec<u64>,
    /// Whether the classes fit [`MAX_CLASSES`].
    use_classes: bool,
    /// Whether up to [`DIRECT_MAX`] expressions may be accumulated in registers.
    allow_direct: bool,
}

/// Which inner loop [`evaluate_with`] runs; all give the same sums up to f64 rounding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InnerLoop {
    /// At most 4 expressions: per-expression accumulators in registers, each entry masked
    /// by its node's bits (no data-dependent branch). Opt-in: on the benchmark machine it
    /// was slower than `Classes` (about 1.7× for one expression).
    Direct,
    /// Per-class sums spread to the expressions once per pixel (up to [`MAX_CLASSES`]).
    Classes,
    /// Each entry added to every expression whose bit is set.
    Bits,
}

impl NodeMatches {
    /// Matches every node of `trie` against `set`, parent before child: one DFA step per
    /// node, one acceptance test per node. Memory beyond the result is O(trie depth).
    pub fn build(set: &LpeSet, trie: &PathTrie) -> NodeMatches {
        let exprs = set.len();
        let words = exprs.div_ceil(64).max(1);
        let n = trie.len();
        let mut bits = vec![0u64; n * words];
        let parents = trie.parents();
        let events = trie.events();
        // (node, cursor after its string): the path from the root to the current node.
        let mut stack: Vec<(u32, crate::lpe::Cursor)> = vec![(0, set.start())];
        let mut accepted = Vec::with_capacity(exprs);
        for i in 1..n {
            let p = parents[i];
            while stack.len() > 1 && stack.last().is_some_and(|(id, _)| *id != p) {
                stack.pop();
            }
            // Preorder guarantees the parent is on the stack; a trie that broke this would
            // have failed validation when the log was opened.
            let mut c = match stack.last() {
                Some((id, c)) if *id == p => c.clone(),
                _ => continue,
            };
            let e = &events[i];
            set.step(&mut c, e);
            set.accepted_into(&c, Some(e), &mut accepted);
            let row = &mut bits[i * words..(i + 1) * words];
            for (k, &a) in accepted.iter().enumerate() {
                if a {
                    row[k / 64] |= 1 << (k % 64);
                }
            }
            stack.push((i as u32, c));
        }
        NodeMatches::from_bits(exprs, words, bits)
    }

    /// A table from rows of `words` bit words each (one row per node, or per key of an
    /// index), grouped into classes.
    fn from_bits(exprs: usize, words: usize, bits: Vec<u64>) -> NodeMatches {
        let n = bits.len() / words.max(1);
        let (class, class_bits, use_classes) = classes(&bits, words, n);
        NodeMatches {
            exprs,
            words,
            bits,
            class,
            class_bits,
            use_classes,
            // Measured slower than the class sums (benches/eval.rs): opt-in only.
            allow_direct: false,
        }
    }

    /// Chooses the inner loop of [`evaluate_with`] where it applies (`Direct` needs at
    /// most 4 expressions, `Classes` at most [`MAX_CLASSES`] classes; otherwise the next one
    /// down is used). The default is `Classes` when it applies, else `Bits`. For tests and
    /// benchmarks: results agree up to f64 rounding.
    pub fn with_loop(mut self, kind: InnerLoop) -> NodeMatches {
        self.allow_direct = kind == InnerLoop::Direct;
        if kind == InnerLoop::Bits {
            self.class = vec![0; self.nodes()];
            self.class_bits = vec![0; self.words];
            self.use_classes = false;
        }
        self
    }

    /// The inner loop [`evaluate_with`] runs with this table.
    pub fn inner_loop(&self) -> InnerLoop {
        if self.allow_direct && self.words == 1 && (1..=DIRECT_MAX).contains(&self.exprs) {
            InnerLoop::Direct
        } else if self.use_classes {
            InnerLoop::Classes
        } else {
            InnerLoop::Bits
        }
    }

    /// Number of distinct match sets among the nodes (the empty set included).
    pub fn class_count(&self) -> usize {
        self.class_bits.len() / self.words
    }

    /// Number of expressions.
    pub fn exprs(&self) -> usize {
        self.exprs
    }

    /// Number of nodes.
    pub fn nodes(&self) -> usize {
        self.bits.len() / self.words
    }

    /// Whether expression `k` accepts node `n`'s event string (false when out of range).
    pub fn matches(&self, n: NodeId, k: usize) -> bool {
        k < self.exprs
            && self
                .bits
                .get(n.index() * self.words + k / 64)
                .is_some_and(|w| w >> (k % 64) & 1 == 1)
    }

    /// The bit words of node `n` (empty when out of range).
    fn row(&self, n: usize) -> &[u64] {
        self.bits
            .get(n * self.words..(n + 1) * self.words)
            .unwrap_or(&[])
    }

    /// Per expression, how many nodes that end a complete path (L, O, B) it accepts.
    pub fn paths_matched(&self, trie: &PathTrie) -> Vec<u64> {
        let mut out = vec![0u64; self.exprs];
        for &n in trie.terminals() {
            for (w, &word) in self.row(n as usize).iter().enumerate() {
                let mut m = word;
                while m != 0 {
                    let k = w * 64 + m.trailing_zeros() as usize;
                    m &= m - 1;
                    if let Some(o) = out.get_mut(k) {
                        *o += 1;
                    }
                }
            }
        }
        out
    }
}

/// Groups nodes by equal bit rows; class 0 is the empty set. Gives up (all nodes in class
/// 0, `false`) past [`MAX_CLASSES`].
fn classes(bits: &[u64], words: usize, n: usize) -> (Vec<u16>, Vec<u64>, bool) {
    let mut index: rustc_hash::FxHashMap<&[u64], u16> = rustc_hash::FxHashMap::default();
    let empty = vec![0u64; words];
    let mut class_bits = empty.clone();
    let mut class = vec![0u16; n];
    for (i, c) in class.iter_mut().enumerate() {
        let row = &bits[i * words..(i + 1) * words];
        if row == &empty[..] {
            continue;
        }
        let next = index.len() + 1;
        if next >= MAX_CLASSES && !index.contains_key(row) {
            return (vec![0; n], empty, false);
        }
        *c = *index.entry(row).or_insert_with(|| {
            class_bits.extend_from_slice(row);
            next as u16
        });
    }
    (class, class_bits, true)
}

/// Figures of one layer.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LayerStats {
    /// Σ over pixels of the luminance of the pixel value.
    pub energy: f64,
    /// `energy` / the beauty's energy (0 when the beauty has none).
    pub energy_share: f64,
    /// Distinct complete paths of the log's trie that the expression accepts.
    pub paths_matched: u64,
    /// Entries added to the layer.
    pub entries: u64,
    /// Non-finite entries the expression matched that were skipped.
    pub nonfinite_skipped: u64,
}

/// One evaluated image.
#[derive(Debug, Clone)]
pub struct LayerImage {
    /// The layer name (the expression's name, or `beauty`).
    pub name: String,
    /// `width × height` pixels, row-major, top row first.
    pub pixels: Vec<[f32; 3]>,
    pub stats: LayerStats,
    /// Pixel-id ranges (inclusive, in order, disjoint) outside of which every pixel is
    /// `[0.0; 3]`: the pixel ranges of the blocks that added entries to the layer.
    pub nonzero: Vec<(u32, u32)>,
}

/// Pixels of the image that no (intact) block holds.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct MissingPixels {
    /// Pixels inside the rendered window (the crop, or the whole image) that no block holds.
    pub count: u64,
    /// The same pixels as inclusive ranges of pixel ids (`y · width + x`), in order. For a
    /// crop window a range may span rows and include pixels outside the window.
    pub ranges: Vec<(u32, u32)>,
    /// Pixels the log's header counts that no intact block holds (0 unless salvaged).
    pub lost_from_header: u64,
}

/// The result of [`evaluate`].
#[derive(Debug, Clone)]
pub struct Evaluation {
    pub width: u32,
    pub height: u32,
    /// One image per expression, in the set's order.
    pub layers: Vec<LayerImage>,
    /// Every entry (all paths), named `beauty`.
    pub beauty: LayerImage,
    /// Entries read.
    pub entries: u64,
    /// Non-finite entries skipped (none of them reaches any image).
    pub nonfinite_skipped: u64,
    /// Pixels with entries but a sample count of 0 (divided by 1 in
    /// [`Normalise::MeanPerSample`]).
    pub pixels_without_samples: u64,
    /// Pixels no block holds.
    pub missing: MissingPixels,
    /// Whether the reader came from salvage.
    pub salvaged: bool,
    /// The path-space index used, if any ([`evaluate_indexed`]).
    pub index: Option<IndexUse>,
}

/// A compiled set plus its warnings, for one log.
#[derive(Debug)]
pub struct Prepared {
    pub set: LpeSet,
    pub warnings: Vec<Warning>,
}

/// Compiles `specs` against the log's alphabet, naming the log in errors.
pub fn compile_for(
    specs: &[LpeSpec],
    alphabet: &Alphabet,
    log: &str,
) -> Result<Prepared, EvalError> {
    let c = LpeSet::compile(specs, alphabet, &CompileOptions::default()).map_err(|source| {
        EvalError::Compile {
            log: log.to_string(),
            source,
        }
    })?;
    Ok(Prepared {
        set: c.set,
        warnings: c.warnings,
    })
}

/// Per-block sums, combined in block order (so every figure is deterministic).
#[derive(Debug, Clone, Default)]
struct BlockStats {
    energy: Vec<f64>,
    entries: Vec<u64>,
    nonfinite: Vec<u64>,
    beauty_energy: f64,
    all_entries: u64,
    all_nonfinite: u64,
    no_samples: u64,
    /// Pixels evaluated from the log's entries, and from an index's sums.
    pixels_from_log: u64,
    pixels_from_index: u64,
}

impl BlockStats {
    fn new(k: usize) -> BlockStats {
        BlockStats {
            energy: vec![0.0; k],
            entries: vec![0; k],
            nonfinite: vec![0; k],
            ..BlockStats::default()
        }
    }

    fn add(&mut self, o: &BlockStats) {
        for (a, b) in self.energy.iter_mut().zip(&o.energy) {
            *a += b;
        }
        for (a, b) in self.entries.iter_mut().zip(&o.entries) {
            *a += b;
        }
        for (a, b) in self.nonfinite.iter_mut().zip(&o.nonfinite) {
            *a += b;
        }
        self.beauty_energy += o.beauty_energy;
        self.all_entries += o.all_entries;
        self.all_nonfinite += o.all_nonfinite;
        self.no_samples += o.no_samples;
        self.pixels_from_log += o.pixels_from_log;
        self.pixels_from_index += o.pixels_from_index;
    }
}

fn log_name(reader: &LogReader) -> String {
    reader.path().display().to_string()
}

/// Evaluates every expression of `set` (compiled against `reader.alphabet()`) over the log.
///
/// One pass over the blocks in parallel (rayon's current pool), each block decoded once
/// (zero-copy for raw blocks). Memory: the images (`(len + 1) × width × height × 12` bytes)
/// plus one decoded block per thread.
///
/// # Errors
/// [`EvalError::Salvaged`] for a salvaged reader without [`EvalOptions::allow_salvaged`];
/// [`EvalError::Log`] if a block fails to decode (naming block and offset);
/// [`EvalError::Inconsistent`] if block pixel ranges overlap or leave the image.
pub fn evaluate(
    reader: &LogReader,
    set: &LpeSet,
    opts: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    let matches = NodeMatches::build(set, reader.trie());
    evaluate_with(reader, set, &matches, opts)
}

/// Refuses a salvaged reader without the opt-in, and a node table built for another trie
/// or set.
fn check_inputs(
    reader: &LogReader,
    set: &LpeSet,
    matches: &NodeMatches,
    opts: &EvalOptions,
) -> Result<(), EvalError> {
    let log = log_name(reader);
    if reader.is_salvaged() && !opts.allow_salvaged {
        return Err(EvalError::Salvaged { log });
    }
    if matches.nodes() != reader.trie().len() || matches.exprs() != set.len() {
        return Err(EvalError::Usage {
            log,
            detail: "the node match table was built for another trie or set".into(),
        });
    }
    Ok(())
}

/// [`evaluate`] with a prebuilt node table (for benchmarks and repeated evaluation).
pub fn evaluate_with(
    reader: &LogReader,
    set: &LpeSet,
    matches: &NodeMatches,
    opts: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    check_inputs(reader, set, matches, opts)?;
    let flat = |b: usize, slices: &mut [&mut [[f32; 3]]]| -> Result<BlockStats, LogError> {
        let view = reader.block(b)?;
        let first = reader.blocks()[b].first_pixel;
        Ok(eval_block(&view, matches, first, slices, opts.normalise))
    };
    let flat = |_: &(), b: usize, slices: &mut [&mut [[f32; 3]]]| flat(b, slices);
    run_pass(reader, set, matches, opts, || (), &flat, |_| None)
}

/// How an evaluation used a path-space index.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct IndexUse {
    /// The index file.
    pub path: String,
    /// Its prefix depth.
    pub depth: u32,
    /// Its keys, and those where some expression is not decided (their pixels come from
    /// the log).
    pub keys: u64,
    pub undecided_keys: u64,
    /// Pixels evaluated from the index's sums, and from the log's entries.
    pub pixels_from_index: u64,
    pub pixels_from_log: u64,
}

/// A zeroed image of the log's size, or [`EvalError::TooLarge`] when it cannot be allocated
/// (`vec!` would abort the process).
fn zeroed_image(reader: &LogReader, layer: &str) -> Result<Vec<[f32; 3]>, EvalError> {
    let npix = reader.image_pixels() as usize;
    // Zeroed memory straight from the allocator (its pages stay untouched until a block
    // writes them). A probe allocation freed before `vec!` cost 25 % of a 27-preset pass:
    // freeing a large block raises glibc's mmap threshold, so the next images came from the
    // heap and were zeroed by hand.
    bytemuck::allocation::try_zeroed_slice_box::<[f32; 3]>(npix)
        .map(Vec::from)
        .map_err(|()| {
            let info = &reader.header().info;
            EvalError::TooLarge {
                log: log_name(reader),
                layer: layer.to_string(),
                width: info.width,
                height: info.height,
                bytes: npix as u64 * std::mem::size_of::<[f32; 3]>() as u64,
            }
        })
}

/// The per-block work of an evaluation: fills the block's image slices, returns its figures
/// (given what the pass's `prepare` made).
type BlockFn<'a, T> =
    dyn Fn(&T, usize, &mut [&mut [[f32; 3]]]) -> Result<BlockStats, LogError> + Sync + 'a;

/// Allocates the images while `prepare` (the blocks' shared tables) and the count of matched
/// paths run on another thread (all three are serial work before the blocks), runs
/// `block_fn` over every block in parallel and gathers the figures. `matches` is the trie's
/// node table (for the distinct paths matched); `index` makes the index figures, if any.
fn run_pass<T: Send + Sync>(
    reader: &LogReader,
    set: &LpeSet,
    matches: &NodeMatches,
    opts: &EvalOptions,
    prepare: impl FnOnce() -> T + Send,
    block_fn: &BlockFn<'_, T>,
    index: impl FnOnce(&T) -> Option<IndexUse>,
) -> Result<Evaluation, EvalError> {
    let log = log_name(reader);
    let info = &reader.header().info;
    let (width, height) = (info.width, info.height);
    let npix = reader.image_pixels() as usize;
    let k = set.len();
    // The last image is the beauty's (empty when not kept: its slices are then empty too).
    // Images from the pool come with the ranges where they may be non-zero (`Some`): each
    // block clears its part of those; fresh images are zero (`None`).
    type Image = (Vec<[f32; 3]>, Option<Vec<(u32, u32)>>);
    let (images, (prepared, paths)) = rayon::join(
        || -> Result<Vec<Image>, EvalError> {
            (0..=k)
                .map(|i| {
                    if i < k || opts.beauty_image {
                        let name = if i < k { set.name(i) } else { "beauty" };
                        Ok(
                            match opts.images.as_ref().and_then(|p| p.take(npix, name)) {
                                Some(v) => (v.pixels, Some(v.nonzero)),
                                None => (zeroed_image(reader, name)?, None),
                            },
                        )
                    } else {
                        Ok((Vec::new(), None))
                    }
                })
                .collect()
        },
        || (prepare(), matches.paths_matched(reader.trie())),
    );
    let images = images?;
    let index = index(&prepared);

    // Cut every image into one disjoint slice per block (blocks are in pixel order).
    let blocks = reader.blocks();
    let (mut images, stale): (Vec<_>, Vec<_>) = images.into_iter().unzip();
    let any_stale = stale.iter().any(Option::is_some);
    let mut work: Vec<(usize, Vec<&mut [[f32; 3]]>)> = Vec::with_capacity(blocks.len());
    {
        let mut rests: Vec<&mut [[f32; 3]]> = images.iter_mut().map(|v| &mut v[..]).collect();
        let mut cursor = 0usize;
        for (b, e) in blocks.iter().enumerate() {
            let (first, last) = (e.first_pixel as usize, e.last_pixel as usize);
            if first < cursor || last < first || last >= npix {
                return Err(EvalError::Inconsistent {
                    log,
                    block: b,
                    detail: format!(
                        "pixel range {first}..={last} overlaps the previous block or leaves \
                         the {npix}-pixel image"
                    ),
                });
            }
            let mut slices = Vec::with_capacity(k + 1);
            for (r, old) in rests.iter_mut().zip(&stale) {
                let rest = std::mem::take(r);
                if rest.is_empty() {
                    slices.push(rest);
                    continue;
                }
                let (gap, tail) = rest.split_at_mut(first - cursor);
                if let Some(nz) = old {
                    // Pixels no block holds (a salvaged log's lost blocks).
                    clear_ranges(gap, cursor, nz);
                }
                let (mine, tail) = tail.split_at_mut(last - first + 1);
                slices.push(mine);
                *r = tail;
            }
            cursor = last + 1;
            work.push((b, slices));
        }
        for (r, old) in rests.iter_mut().zip(&stale) {
            if let Some(nz) = old {
                clear_ranges(r, cursor, nz);
            }
        }
    }

    let results: Vec<Result<BlockStats, LogError>> = work
        .into_par_iter()
        .map(|(b, mut slices)| {
            if any_stale {
                let first = blocks[b].first_pixel as usize;
                for (s, old) in slices.iter_mut().zip(&stale) {
                    if let Some(nz) = old {
                        clear_ranges(s, first, nz);
                    }
                }
            }
            block_fn(&prepared, b, &mut slices)
        })
        .collect();
    let mut total = BlockStats::new(k);
    // Per image, the blocks that may have written a non-zero pixel into it.
    let mut nonzero: Vec<Vec<(u32, u32)>> = vec![Vec::new(); k + 1];
    for (r, e) in results.into_iter().zip(blocks) {
        let r = r?;
        for (i, nz) in nonzero.iter_mut().enumerate() {
            // Image k is the beauty's: every entry reaches it.
            let touched = if i < k {
                r.entries[i] > 0 || r.nonfinite[i] > 0
            } else {
                r.all_entries > 0
            };
            if touched {
                push_range(nz, e.first_pixel, e.last_pixel);
            }
        }
        total.add(&r);
    }

    let share = |e: f64| {
        if total.beauty_energy != 0.0 {
            e / total.beauty_energy
        } else {
            0.0
        }
    };
    let beauty_pixels = images.pop().unwrap_or_default();
    let beauty_nonzero = nonzero.pop().unwrap_or_default();
    let beauty_nonzero = if beauty_pixels.is_empty() {
        Vec::new()
    } else {
        beauty_nonzero
    };
    let layers = images
        .into_iter()
        .zip(nonzero)
        .enumerate()
        .map(|(i, (pixels, nonzero))| LayerImage {
            name: set.name(i).to_string(),
            pixels,
            stats: LayerStats {
                energy: total.energy[i],
                energy_share: share(total.energy[i]),
                paths_matched: paths[i],
                entries: total.entries[i],
                nonfinite_skipped: total.nonfinite[i],
            },
            nonzero,
        })
        .collect();
    let beauty = LayerImage {
        name: "beauty".into(),
        pixels: beauty_pixels,
        stats: LayerStats {
            energy: total.beauty_energy,
            energy_share: if total.beauty_energy != 0.0 { 1.0 } else { 0.0 },
            paths_matched: reader.trie().terminal_count() as u64,
            entries: total.all_entries - total.all_nonfinite,
            nonfinite_skipped: total.all_nonfinite,
        },
        nonzero: beauty_nonzero,
    };
    Ok(Evaluation {
        width,
        height,
        layers,
        beauty,
        entries: total.all_entries,
        nonfinite_skipped: total.all_nonfinite,
        pixels_without_samples: total.no_samples,
        missing: missing_pixels(reader),
        salvaged: reader.is_salvaged(),
        index: index.map(|u| IndexUse {
            pixels_from_index: total.pixels_from_index,
            pixels_from_log: total.pixels_from_log,
            ..u
        }),
    })
}

/// The pixels of the rendered window (crop or whole image) that no block's pixel range
/// covers.
pub fn missing_pixels(reader: &LogReader) -> MissingPixels {
    let info = &reader.header().info;
    let w = info.width;
    let (x0, y0, x1, y1) = info.crop.unwrap_or((0, 0, info.width, info.height));
    let inside = |lo: u32, hi: u32| -> u64 {
        // Pixels with ids in lo..=hi inside the window.
        let mut n = 0u64;
        if w == 0 {
            return 0;
        }
        let (ya, yb) = (lo / w, hi / w);
        for y in ya.max(y0)..=yb.min(y1.saturating_sub(1)) {
            if y < y0 || y >= y1 {
                continue;
            }
            let row_lo = if y == ya { lo % w } else { 0 };
            let row_hi = if y == yb { hi % w } else { w - 1 };
            let a = row_lo.max(x0);
            let b = row_hi.min(x1.saturating_sub(1));
            if a <= b && x0 < x1 {
                n += u64::from(b - a + 1);
            }
        }
        n
    };
    let total = reader.image_pixels();
    let mut out = MissingPixels::default();
    let mut cursor = 0u32;
    let gap = |lo: u32, hi: u32, out: &mut MissingPixels| {
        let n = inside(lo, hi);
        if n > 0 {
            out.count += n;
            out.ranges.push((lo, hi));
        }
    };
    for b in reader.blocks() {
        if b.first_pixel > cursor {
            gap(cursor, b.first_pixel - 1, &mut out);
        }
        cursor = cursor.max(b.last_pixel.saturating_add(1));
    }
    if cursor < total {
        gap(cursor, total - 1, &mut out);
    }
    // Pixels the header counted that the intact blocks do not hold.
    let held: u64 = reader.blocks().iter().map(|b| u64::from(b.n_pixels)).sum();
    out.lost_from_header = reader.header().counts.pixels.saturating_sub(held);
    out
}

/// Adds one block's entries into its slices (`slices[k]` for expression k, the last one
/// for the beauty, empty when not kept), each slice starting at pixel `first`.
fn eval_block(
    view: &crate::log::block::BlockView<'_>,
    matches: &NodeMatches,
    first: u32,
    slices: &mut [&mut [[f32; 3]]],
    normalise: Normalise,
) -> BlockStats {
    use crate::log::block::NodeColumn;
    let colours = view.colours_f32();
    match &view.nodes {
        NodeColumn::U16(n) => run_block(&n[..], &colours, view, matches, first, slices, normalise),
        NodeColumn::U32(n) => run_block(&n[..], &colours, view, matches, first, slices, normalise),
    }
}

/// How many log entries each accumulated item stands for: 1 for a log's own entries, a
/// column of counts for an index's records. Monomorphised, so the log's loops keep their
/// constant 1.
trait Counts: Copy {
    fn at(self, i: usize) -> f64;
    /// The sum of the first `n`.
    fn total(self, n: usize) -> u64;
}

/// Every item is one entry.
#[derive(Clone, Copy)]
struct Ones;

impl Counts for Ones {
    #[inline(always)]
    fn at(self, _: usize) -> f64 {
        1.0
    }
    fn total(self, n: usize) -> u64 {
        n as u64
    }
}

/// Item `i` stands for `column[i]` entries.
#[derive(Clone, Copy)]
struct Column<'a>(&'a [u32]);

impl Counts for Column<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> f64 {
        f64::from(self.0.get(i).copied().unwrap_or(0))
    }
    fn total(self, n: usize) -> u64 {
        self.0.iter().take(n).map(|&c| u64::from(c)).sum()
    }
}

/// Adds RGB and a count of `w`.
#[inline(always)]
fn add4(a: &mut [f64; 4], c: &[f32; 3], w: f64) {
    a[0] += f64::from(c[0]);
    a[1] += f64::from(c[1]);
    a[2] += f64::from(c[2]);
    a[3] += w;
}

#[inline(always)]
fn add_sum(a: &mut [f64; 4], s: &[f64; 4]) {
    a[0] += s[0];
    a[1] += s[1];
    a[2] += s[2];
    a[3] += s[3];
}

/// Calls `f` with every set bit of `words`, as an index.
#[inline(always)]
fn for_bits(words: &[u64], mut f: impl FnMut(usize)) {
    for (w, &word) in words.iter().enumerate() {
        let mut m = word;
        while m != 0 {
            f(w * 64 + m.trailing_zeros() as usize);
            m &= m - 1;
        }
    }
}

/// Adds entry `c` of node `n` to bank `bank` of its class; returns the class.
#[inline(always)]
fn add_entry<N: Copy + Into<u32>>(
    n: N,
    c: &[f32; 3],
    w: f64,
    bank: usize,
    class: &[u16],
    sums: &mut [[f64; 4]],
) -> usize {
    let cl = class.get(n.into() as usize).copied().unwrap_or(0) as usize;
    if let Some(s) = sums.get_mut(cl * BANKS + bank) {
        add4(s, c, w);
    }
    cl
}

/// The per-entry loop for at most 64 classes: returns the mask of classes present. Kept
/// out of line so its few registers are not spilled by the per-pixel code around it.
#[inline(never)]
fn accumulate_small<N: Copy + Into<u32>, C: Counts>(
    ns: &[N],
    cs: &[[f32; 3]],
    counts: C,
    class: &[u16],
    sums: &mut [[f64; 4]],
) -> u64 {
    let mut touched = 0u64;
    let (n4, c4) = (ns.chunks_exact(BANKS), cs.chunks_exact(BANKS));
    let (nr, cr) = (n4.remainder(), c4.remainder());
    let base = ns.len() - nr.len();
    for (j, (n, c)) in n4.zip(c4).enumerate() {
        for b in 0..BANKS {
            let w = counts.at(j * BANKS + b);
            touched |= 1u64 << (add_entry(n[b], &c[b], w, b, class, sums) & 63);
        }
    }
    for (b, (n, c)) in nr.iter().zip(cr).enumerate() {
        let w = counts.at(base + b);
        touched |= 1u64 << (add_entry(*n, c, w, b, class, sums) & 63);
    }
    touched
}

/// The per-entry loop for more than 64 classes: flags the classes present in `seen`.
#[inline(never)]
fn accumulate_flagged<N: Copy + Into<u32>, C: Counts>(
    ns: &[N],
    cs: &[[f32; 3]],
    counts: C,
    class: &[u16],
    sums: &mut [[f64; 4]],
    seen: &mut [bool],
) {
    for (i, (n, c)) in ns.iter().zip(cs).enumerate() {
        let cl = add_entry(*n, c, counts.at(i), i % BANKS, class, sums);
        if let Some(f) = seen.get_mut(cl) {
            *f = true;
        }
    }
}

/// Most expressions accumulated in registers by [`direct_pixel`].
const DIRECT_MAX: usize = 4;

/// Adds `v` (RGB and an entry count) to the beauty sum `b` and, masked by the bits of `m`, to
/// each expression's sum `a[e]`: a masked-out value becomes +0.0 by a bitwise AND (no branch
/// on the data), which changes no sum that starts at +0.0.
#[inline(always)]
fn add_masked<const K: usize>(b: &mut [f64; 4], a: &mut [[f64; 4]; K], v: &[f64; 4], m: u64) {
    for l in 0..4 {
        b[l] += v[l];
    }
    for (e, ae) in a.iter_mut().enumerate() {
        let mask = 0u64.wrapping_sub((m >> e) & 1);
        for l in 0..4 {
            ae[l] += f64::from_bits(v[l].to_bits() & mask);
        }
    }
}

/// One pixel's entries for `K` ≤ [`DIRECT_MAX`] expressions (one bit word per node): every
/// entry goes to the beauty and, masked by its bits (a bitwise AND, so even a NaN in a
/// non-matching entry stays out), to each expression — no branch on the data, accumulators
/// in registers. Writes the sums into `acc[..K]` and returns the mask of expressions
/// touched.
#[inline(never)]
fn direct_pixel<const K: usize, N: Copy + Into<u32>, C: Counts>(
    ns: &[N],
    cs: &[[f32; 3]],
    counts: C,
    bits: &[u64],
    beauty: &mut [f64; 4],
    acc: &mut [[f64; 4]],
) -> u64 {
    let mut a = [[0.0f64; 4]; K];
    let mut b = [0.0f64; 4];
    let mut any = 0u64;
    for (i, (n, c)) in ns.iter().zip(cs).enumerate() {
        let m = bits.get((*n).into() as usize).copied().unwrap_or(0);
        any |= m;
        let v = [
            f64::from(c[0]),
            f64::from(c[1]),
            f64::from(c[2]),
            counts.at(i),
        ];
        add_masked(&mut b, &mut a, &v, m);
    }
    *beauty = b;
    for (dst, src) in acc.iter_mut().zip(a) {
        *dst = src;
    }
    any & ((1u64 << K) - 1)
}

/// Per-thread scratch of [`PixelPass`].
struct Scratch {
    /// Per expression: RGB sum and entry count of the current pixel.
    acc: Vec<[f64; 4]>,
    /// Expressions touched in the current pixel.
    emask: Vec<u64>,
    /// Per class and bank: RGB sum and count of the current pixel.
    sums: Vec<[f64; 4]>,
    /// Per class: present in the current pixel (more than 64 classes).
    seen: Vec<bool>,
}

/// Adds class `cl`'s banks of the current pixel to the beauty and to each of its
/// expressions, and clears them.
#[inline(always)]
fn spread(sc: &mut Scratch, m: &NodeMatches, cl: usize, beauty: &mut [f64; 4]) {
    let words = m.words;
    let mut s = [0.0f64; 4];
    if let Some(banks) = sc.sums.get_mut(cl * BANKS..(cl + 1) * BANKS) {
        for b in banks.iter_mut() {
            add_sum(&mut s, b);
            *b = [0.0; 4];
        }
    }
    add_sum(beauty, &s);
    let Some(row) = m.class_bits.get(cl * words..(cl + 1) * words) else {
        return;
    };
    for (e, r) in sc.emask.iter_mut().zip(row) {
        *e |= r;
    }
    for_bits(row, |e| add_sum(&mut sc.acc[e], &s));
}

/// The image slices of one block: one per expression, then the beauty's (empty when not
/// kept), each starting at the block's first pixel.
struct BlockOut<'s, 'i> {
    slices: &'s mut [&'i mut [[f32; 3]]],
    first: u32,
    /// Pixels in the block's range (every non-empty slice has this length).
    span_len: usize,
    normalise: Normalise,
    last_samples: u32,
    last_scale: f64,
}

impl<'s, 'i> BlockOut<'s, 'i> {
    fn new(
        slices: &'s mut [&'i mut [[f32; 3]]],
        header: &crate::log::format::BlockHeader,
        first: u32,
        normalise: Normalise,
    ) -> Self {
        BlockOut {
            slices,
            first,
            span_len: header.last_pixel.saturating_sub(header.first_pixel) as usize + 1,
            normalise,
            last_samples: 1,
            last_scale: 1.0,
        }
    }

    /// The slice position of `pixel`, if it is inside the block.
    fn local(&self, pixel: u32) -> Option<usize> {
        pixel
            .checked_sub(self.first)
            .map(|p| p as usize)
            .filter(|&p| p < self.span_len)
    }

    /// The factor of a pixel with `samples` samples and `has_entries` entries.
    fn scale(&mut self, samples: u32, has_entries: bool, st: &mut BlockStats) -> f64 {
        match self.normalise {
            Normalise::Sum => 1.0,
            Normalise::MeanPerSample if samples > 0 => {
                // Pixels mostly share one sample count: divide once per change.
                if samples != self.last_samples {
                    self.last_samples = samples;
                    self.last_scale = 1.0 / f64::from(samples);
                }
                self.last_scale
            }
            Normalise::MeanPerSample => {
                if has_entries {
                    st.no_samples += 1;
                }
                1.0
            }
        }
    }
}

/// Accumulates pixels for one match table (nodes of the trie, or keys of an index):
/// scratch sums sized for it and the inner loop it allows.
struct PixelPass<'m> {
    m: &'m NodeMatches,
    sc: Scratch,
    small_classes: bool,
    /// Expressions accumulated directly in registers (0: use classes or bits).
    direct: usize,
}

impl<'m> PixelPass<'m> {
    fn new(m: &'m NodeMatches) -> Self {
        PixelPass {
            m,
            sc: Scratch {
                acc: vec![[0.0; 4]; m.exprs],
                emask: vec![0; m.words],
                sums: vec![[0.0; 4]; m.class_count() * BANKS],
                seen: vec![false; m.class_count()],
            },
            small_classes: m.class_count() <= 64,
            direct: if m.inner_loop() == InnerLoop::Direct {
                m.exprs
            } else {
                0
            },
        }
    }

    /// Adds one pixel's entries (ids `ns` into the table, colours `cs`) to the expressions'
    /// accumulators and returns the beauty sum (RGB, count). Non-finite entries are skipped
    /// and counted in `st`; `st.all_entries` counts every entry.
    #[inline(always)]
    fn accumulate<N: Copy + Into<u32>, C: Counts>(
        &mut self,
        ns: &[N],
        cs: &[[f32; 3]],
        counts: C,
        st: &mut BlockStats,
    ) -> [f64; 4] {
        let m = self.m;
        let sc = &mut self.sc;
        st.all_entries += counts.total(ns.len());
        let mut beauty = [0.0f64; 4];
        if self.direct > 0 {
            // At most 4 expressions: accumulate in registers, each entry masked by its bits.
            let row = match self.direct {
                1 => direct_pixel::<1, N, C>(ns, cs, counts, &m.bits, &mut beauty, &mut sc.acc),
                2 => direct_pixel::<2, N, C>(ns, cs, counts, &m.bits, &mut beauty, &mut sc.acc),
                3 => direct_pixel::<3, N, C>(ns, cs, counts, &m.bits, &mut beauty, &mut sc.acc),
                _ => direct_pixel::<4, N, C>(ns, cs, counts, &m.bits, &mut beauty, &mut sc.acc),
            };
            if let Some(e) = sc.emask.first_mut() {
                *e = row;
            }
        } else if m.use_classes && self.small_classes {
            // Branch-free per entry: one 4-wide add into the entry's class (bank i % 4);
            // the classes present are a bit mask in a register.
            let mut touched = accumulate_small(ns, cs, counts, &m.class, &mut sc.sums);
            while touched != 0 {
                let cl = touched.trailing_zeros() as usize;
                touched &= touched - 1;
                spread(sc, m, cl, &mut beauty);
            }
        } else if m.use_classes {
            // As above, with a flag per class; a second pass over the (cached) entries
            // finds the classes present.
            accumulate_flagged(ns, cs, counts, &m.class, &mut sc.sums, &mut sc.seen);
            for n in ns {
                let cl = m.class.get((*n).into() as usize).copied().unwrap_or(0) as usize;
                if sc.seen.get(cl).copied().unwrap_or(false) {
                    sc.seen[cl] = false;
                    spread(sc, m, cl, &mut beauty);
                }
            }
        } else {
            for (i, (n, c)) in ns.iter().zip(cs).enumerate() {
                let w = counts.at(i);
                add4(&mut beauty, c, w);
                let row = m.row((*n).into() as usize);
                for (e, r) in sc.emask.iter_mut().zip(row) {
                    *e |= r;
                }
                for_bits(row, |e| add4(&mut sc.acc[e], c, w));
            }
        }
        if !beauty[..3].iter().all(|v| v.is_finite()) {
            // Some entry is NaN or infinite: redo the pixel entry by entry, skipping them.
            for_bits(&sc.emask, |e| sc.acc[e] = [0.0; 4]);
            beauty = [0.0; 4];
            for (i, (n, c)) in ns.iter().zip(cs).enumerate() {
                let finite = c.iter().all(|v| v.is_finite());
                let w = counts.at(i);
                if finite {
                    add4(&mut beauty, c, w);
                } else {
                    st.all_nonfinite += w as u64;
                }
                let row = m.row((*n).into() as usize);
                for (e, r) in sc.emask.iter_mut().zip(row) {
                    *e |= r;
                }
                for_bits(row, |e| {
                    if finite {
                        add4(&mut sc.acc[e], c, w);
                    } else {
                        st.nonfinite[e] += w as u64;
                    }
                });
            }
        }
        beauty
    }

    /// [`PixelPass::accumulate`] for a pixel of a few items: each item added straight to
    /// its expressions (no per-class banks to fill and spread, which cost more than they save
    /// on two or three items). Non-finite items go through [`PixelPass::accumulate`].
    fn accumulate_few<N: Copy + Into<u32>, C: Counts>(
        &mut self,
        ns: &[N],
        cs: &[[f32; 3]],
        counts: C,
        st: &mut BlockStats,
    ) -> [f64; 4] {
        if cs.iter().flatten().any(|v| !v.is_finite()) {
            return self.accumulate(ns, cs, counts, st);
        }
        let m = self.m;
        let sc = &mut self.sc;
        st.all_entries += counts.total(ns.len());
        let mut beauty = [0.0f64; 4];
        for (i, (n, c)) in ns.iter().zip(cs).enumerate() {
            let w = counts.at(i);
            add4(&mut beauty, c, w);
            let row = m.row((*n).into() as usize);
            for (e, r) in sc.emask.iter_mut().zip(row) {
                *e |= r;
            }
            for_bits(row, |e| {
                if let Some(a) = sc.acc.get_mut(e) {
                    add4(a, c, w);
                }
            });
        }
        beauty
    }

    /// Writes the accumulated pixel at `local` (scaled by `scale`) into the beauty slice and
    /// the slices of the expressions it touched, adds its energy to `st` (and its entry
    /// counts, when `count_entries`), and clears the accumulators.
    #[inline(always)]
    fn put(
        &mut self,
        out: &mut BlockOut<'_, '_>,
        local: usize,
        beauty: [f64; 4],
        scale: f64,
        st: &mut BlockStats,
        count_entries: bool,
    ) {
        let Some((beauty_slice, layer_slices)) = out.slices.split_last_mut() else {
            return;
        };
        put_beauty(beauty_slice, local, &beauty, scale, st);
        // Only touched expressions are written (the images start at zero).
        let sc = &mut self.sc;
        for w in 0..sc.emask.len() {
            let mut t = std::mem::take(&mut sc.emask[w]);
            while t != 0 {
                let e = w * 64 + t.trailing_zeros() as usize;
                t &= t - 1;
                let a = std::mem::take(&mut sc.acc[e]);
                if a[3] > 0.0 {
                    let (v, l) = scaled(&a, scale);
                    if let Some(px) = layer_slices.get_mut(e).and_then(|s| s.get_mut(local)) {
                        *px = v;
                    }
                    st.energy[e] += l;
                    if count_entries {
                        st.entries[e] += a[3] as u64;
                    }
                }
            }
        }
    }
}

/// A pixel's sum `a` (RGB, entries) times `scale`, as stored (f32) and its luminance.
#[inline(always)]
fn scaled(a: &[f64; 4], scale: f64) -> ([f32; 3], f64) {
    let v = [a[0] * scale, a[1] * scale, a[2] * scale];
    ([v[0] as f32, v[1] as f32, v[2] as f32], luminance(v))
}

/// Writes the beauty sum of pixel `local` (if anything reached it) and adds its energy.
#[inline(always)]
fn put_beauty(
    slice: &mut [[f32; 3]],
    local: usize,
    beauty: &[f64; 4],
    scale: f64,
    st: &mut BlockStats,
) {
    if beauty[3] > 0.0 {
        let (v, l) = scaled(beauty, scale);
        if let Some(px) = slice.get_mut(local) {
            *px = v;
        }
        st.beauty_energy += l;
    }
}

/// A pixel of the flat pass for one expression and at most two classes (none, and the
/// expression): [`PixelPass::accumulate`] then [`PixelPass::put`], bit for bit, without
/// their loops over classes and expressions. The class sums are formed as `spread` forms
/// them; both are added to the beauty in class order (a class without entries sums to +0.0,
/// which changes no sum: the beauty starts at +0.0, so it is never -0.0), and the
/// expression's sum is class 1's (0.0 + s in `spread`, equal to s for the same reason).
/// False, with the banks cleared but nothing counted or written, when the beauty is not
/// finite: [`PixelPass::accumulate`] then redoes the pixel from its entries.
#[inline(always)]
fn one_expression_pixel<N: Copy + Into<u32>>(
    pass: &mut PixelPass<'_>,
    out: &mut BlockOut<'_, '_>,
    local: usize,
    ns: &[N],
    cs: &[[f32; 3]],
    samples: u32,
    st: &mut BlockStats,
) -> bool {
    let m = pass.m;
    let sums = &mut pass.sc.sums;
    accumulate_small(ns, cs, Ones, &m.class, sums);
    let mut s = [[0.0f64; 4]; 2];
    for (cl, sc) in s.iter_mut().enumerate() {
        if let Some(banks) = sums.get_mut(cl * BANKS..(cl + 1) * BANKS) {
            for b in banks.iter_mut() {
                add_sum(sc, b);
                *b = [0.0; 4];
            }
        }
    }
    let mut beauty = [0.0f64; 4];
    add_sum(&mut beauty, &s[0]);
    add_sum(&mut beauty, &s[1]);
    if !beauty[..3].iter().all(|v| v.is_finite()) {
        return false;
    }
    st.all_entries += ns.len() as u64;
    let scale = out.scale(samples, true, st);
    let Some((beauty_slice, layers)) = out.slices.split_last_mut() else {
        return true;
    };
    put_beauty(beauty_slice, local, &beauty, scale, st);
    let a = s[1];
    if a[3] > 0.0 {
        let (v, l) = scaled(&a, scale);
        if let Some(px) = layers.first_mut().and_then(|s| s.get_mut(local)) {
            *px = v;
        }
        if let Some(e) = st.energy.first_mut() {
            *e += l;
        }
        if let Some(e) = st.entries.first_mut() {
            *e += a[3] as u64;
        }
    }
    true
}

fn run_block<N: Copy + Into<u32>>(
    nodes: &[N],
    colours: &[[f32; 3]],
    view: &crate::log::block::BlockView<'_>,
    m: &NodeMatches,
    first: u32,
    slices: &mut [&mut [[f32; 3]]],
    normalise: Normalise,
) -> BlockStats {
    let mut st = BlockStats::new(m.exprs);
    if slices.is_empty() {
        return st;
    }
    let mut out = BlockOut::new(slices, &view.header, first, normalise);
    let mut pass = PixelPass::new(m);
    let one_of_two = m.exprs == 1 && m.inner_loop() == InnerLoop::Classes && m.class_count() <= 2;
    for span in &view.pixels {
        let start = span.start as usize;
        let end = start + span.len as usize;
        let (Some(ns), Some(cs)) = (nodes.get(start..end), colours.get(start..end)) else {
            continue;
        };
        let Some(local) = out.local(span.pixel.0) else {
            continue;
        };
        if ns.is_empty() {
            // Nothing to add or write: the pixel stays black, its figures unchanged.
            continue;
        }
        if one_of_two
            && one_expression_pixel(&mut pass, &mut out, local, ns, cs, span.samples, &mut st)
        {
            continue;
        }
        let beauty = pass.accumulate(ns, cs, Ones, &mut st);
        let scale = out.scale(span.samples, true, &mut st);
        pass.put(&mut out, local, beauty, scale, &mut st, true);
    }
    st.pixels_from_log += view.pixels.len() as u64;
    st
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pool_prefers_the_image_that_held_the_same_layer() {
        let pool = ImagePool::new();
        for (name, v) in [("a", 1.0), ("b", 2.0), ("c", 3.0)] {
            pool.lock().push(Stale {
                pixels: vec![[v; 3]; 4],
                nonzero: vec![(0, 3)],
                layer: name.into(),
            });
        }
        pool.put(vec![[9.0; 3]; 5]);
        assert_eq!(pool.take(4, "b").unwrap().pixels[0], [2.0; 3]);
        assert_eq!(pool.take(4, "a").unwrap().pixels[0], [1.0; 3]);
        // No image of that layer: any of the right size.
        assert_eq!(pool.take(4, "z").unwrap().pixels[0], [3.0; 3]);
        assert!(pool.take(4, "a").is_none());
        assert_eq!(pool.take(5, "a").unwrap().pixels[0], [9.0; 3]);
    }

    #[test]
    fn clearing_writes_only_pixels_that_are_not_plus_zero() {
        let mut px = vec![[1.0f32; 3]; 10];
        px[3] = [-0.0, 0.0, 0.0];
        px[4] = [0.0; 3];
        px[5] = [f32::NAN, 0.0, 0.0];
        // Pixel ids 100..110; ranges 98..=101 and 103..=105 (ends outside the slice).
        clear_ranges(&mut px, 100, &[(90, 95), (98, 101), (103, 105), (200, 300)]);
        let bits: Vec<[u32; 3]> = px.iter().map(|p| p.map(f32::to_bits)).collect();
        let one = 1.0f32.to_bits();
        assert_eq!(bits[0], [0; 3]);
        assert_eq!(bits[1], [0; 3]);
        assert_eq!(bits[2], [one; 3]);
        assert_eq!(bits[3], [0; 3], "-0.0 becomes +0.0");
        assert_eq!(bits[4], [0; 3]);
        assert_eq!(bits[5], [0; 3]);
        for b in &bits[6..] {
            assert_eq!(*b, [one; 3]);
        }
    }
}
