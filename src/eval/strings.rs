//! Per-path totals over an image area, and the list of a log's distinct event strings.

use rayon::prelude::*;

use crate::eval::explain::PixelRect;
use crate::eval::{EvalError, NodeMatches, Normalise, luminance};
use crate::log::block::NodeColumn;
use crate::log::{LogReader, NodeId};

/// Per trie node: the summed colour of its entries in an area, their number, and the
/// non-finite entries skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeTotals {
    /// Per node, Σ of its entries' colours (each divided by its pixel's sample count under
    /// [`Normalise::MeanPerSample`]), in f64.
    pub rgb: Vec<[f64; 3]>,
    pub entries: Vec<u64>,
    pub nonfinite: Vec<u64>,
    /// Pixels of the area that a block holds.
    pub pixels: u64,
}

impl NodeTotals {
    fn new(n: usize) -> NodeTotals {
        NodeTotals {
            rgb: vec![[0.0; 3]; n],
            entries: vec![0; n],
            nonfinite: vec![0; n],
            pixels: 0,
        }
    }

    fn merge(mut self, o: NodeTotals) -> NodeTotals {
        for (a, b) in self.rgb.iter_mut().zip(&o.rgb) {
            a[0] += b[0];
            a[1] += b[1];
            a[2] += b[2];
        }
        for (a, b) in self.entries.iter_mut().zip(&o.entries) {
            *a += b;
        }
        for (a, b) in self.nonfinite.iter_mut().zip(&o.nonfinite) {
            *a += b;
        }
        self.pixels += o.pixels;
        self
    }

    /// Σ of every node's luminance.
    pub fn total_energy(&self) -> f64 {
        self.rgb.iter().map(|c| luminance(*c)).sum()
    }
}

/// Sums the entries of every pixel in `rect` (the whole image when `None`) per trie node.
/// Blocks outside the rectangle's rows are not decoded.
///
/// # Errors
/// [`EvalError::Usage`] for a rectangle outside the image; [`EvalError::Log`] for a block
/// that fails to decode.
pub fn node_totals(
    reader: &LogReader,
    rect: Option<PixelRect>,
    normalise: Normalise,
) -> Result<NodeTotals, EvalError> {
    let info = &reader.header().info;
    let (w, h) = (info.width, info.height);
    let rect = match rect {
        Some(r) => {
            if r.x0 >= r.x1 || r.y0 >= r.y1 || r.x1 > w || r.y1 > h {
                return Err(EvalError::Usage {
                    log: reader.path().display().to_string(),
                    detail: format!(
                        "the area x {}..{}, y {}..{} (exclusive ends) is empty or not inside \
                         the {w} × {h} image",
                        r.x0, r.x1, r.y0, r.y1
                    ),
                });
            }
            r
        }
        None => PixelRect {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        },
    };
    let n = reader.trie().len();
    let lo = rect.y0 * w + rect.x0;
    let hi = (rect.y1 - 1) * w + rect.x1;
    let range = reader.blocks_for_pixels(lo..hi);
    let total = range
        .into_par_iter()
        .try_fold(
            || NodeTotals::new(n),
            |mut acc, b| -> Result<NodeTotals, EvalError> {
                let v = reader.block(b)?;
                let colours = v.colours_f32();
                for span in &v.pixels {
                    let (x, y) = span.pixel.xy(w);
                    if x < rect.x0 || x >= rect.x1 || y < rect.y0 || y >= rect.y1 {
                        continue;
                    }
                    acc.pixels += 1;
                    let scale = match normalise {
                        Normalise::MeanPerSample if span.samples > 0 => {
                            1.0 / f64::from(span.samples)
                        }
                        _ => 1.0,
                    };
                    let start = span.start as usize;
                    for i in start..start + span.len as usize {
                        let node = match &v.nodes {
                            NodeColumn::U16(c) => c.get(i).map(|&x| u32::from(x)),
                            NodeColumn::U32(c) => c.get(i).copied(),
                        };
                        let (Some(node), Some(c)) = (node, colours.get(i)) else {
                            continue;
                        };
                        let node = node as usize;
                        if node >= n {
                            continue;
                        }
                        if c.iter().all(|x| x.is_finite()) {
                            let t = &mut acc.rgb[node];
                            t[0] += f64::from(c[0]) * scale;
                            t[1] += f64::from(c[1]) * scale;
                            t[2] += f64::from(c[2]) * scale;
                            acc.entries[node] += 1;
                        } else {
                            acc.nonfinite[node] += 1;
                        }
                    }
                }
                Ok(acc)
            },
        )
        .try_reduce(|| NodeTotals::new(n), |a, b| Ok(a.merge(b)))?;
    Ok(total)
}

/// How [`strings`] orders its rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StringSort {
    /// By luminance energy, largest first (default).
    #[default]
    Energy,
    /// By entry count, largest first.
    Count,
    /// By number of events, shortest first.
    Length,
}

/// One distinct event string of a log.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StringRow {
    /// The trie node of the string.
    pub node: u32,
    /// In LPE notation.
    pub path: String,
    /// Number of events.
    pub length: usize,
    pub rgb: [f64; 3],
    /// Luminance of `rgb`.
    pub energy: f64,
    /// `energy` / the total energy of all strings.
    pub share: f64,
    pub entries: u64,
    pub nonfinite_skipped: u64,
    /// With an expression: whether it matches.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matched: Option<bool>,
}

/// The result of [`strings`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StringsReport {
    /// Distinct strings with at least one entry.
    pub strings: u64,
    pub energy: f64,
    pub entries: u64,
    /// Non-finite (NaN/inf) entries, skipped: in no energy or RGB figure (all strings, with
    /// an expression or not).
    pub nonfinite_skipped: u64,
    /// With an expression: strings it matches, and their energy.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matched_strings: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matched_energy: Option<f64>,
    /// The rows (with an expression: only matching strings), sorted, at most `top`.
    pub rows: Vec<StringRow>,
}

/// The distinct event strings of `totals` (those with entries), sorted by `sort`, at most
/// `top` rows (all with `None`). With `filter` (a node table and an expression index), only
/// the strings that expression matches are listed.
pub fn strings(
    reader: &LogReader,
    totals: &NodeTotals,
    filter: Option<(&NodeMatches, usize)>,
    sort: StringSort,
    top: Option<usize>,
) -> StringsReport {
    let trie = reader.trie();
    let alphabet = reader.alphabet();
    let total_energy = totals.total_energy();
    let mut nodes: Vec<usize> = (0..totals.rgb.len())
        .filter(|&i| totals.entries[i] > 0 || totals.nonfinite[i] > 0)
        .collect();
    let strings_count = nodes.len() as u64;
    let entries: u64 = totals.entries.iter().sum();
    let matched = |i: usize| filter.map(|(m, k)| m.matches(NodeId(i as u32), k));
    let (mut ms, mut me) = (0u64, 0.0f64);
    if filter.is_some() {
        for &i in &nodes {
            if matched(i) == Some(true) {
                ms += 1;
                me += luminance(totals.rgb[i]);
            }
        }
        nodes.retain(|&i| matched(i) == Some(true));
    }
    let depth = |i: usize| {
        let mut d = 0usize;
        let mut cur = NodeId(i as u32);
        while let Some(p) = trie.parent(cur) {
            d += 1;
            cur = p;
        }
        d
    };
    match sort {
        StringSort::Energy => nodes.sort_by(|&a, &b| {
            luminance(totals.rgb[b])
                .total_cmp(&luminance(totals.rgb[a]))
                .then(a.cmp(&b))
        }),
        StringSort::Count => {
            nodes.sort_by(|&a, &b| totals.entries[b].cmp(&totals.entries[a]).then(a.cmp(&b)))
        }
        StringSort::Length => nodes.sort_by_key(|&a| (depth(a), a)),
    }
    if let Some(t) = top {
        nodes.truncate(t);
    }
    let rows = nodes
        .into_iter()
        .map(|i| {
            let s = trie.event_string(NodeId(i as u32));
            let energy = luminance(totals.rgb[i]);
            StringRow {
                node: i as u32,
                path: s.display(alphabet).to_string(),
                length: s.len(),
                rgb: totals.rgb[i],
                energy,
                share: if total_energy != 0.0 {
                    energy / total_energy
                } else {
                    0.0
                },
                entries: totals.entries[i],
                nonfinite_skipped: totals.nonfinite[i],
                matched: matched(i),
            }
        })
        .collect();
    StringsReport {
        strings: strings_count,
        energy: total_energy,
        entries,
        nonfinite_skipped: totals.nonfinite.iter().sum(),
        matched_strings: filter.map(|_| ms),
        matched_energy: filter.map(|_| me),
        rows,
    }
}
