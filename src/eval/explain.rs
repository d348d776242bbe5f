//! Which event strings a pixel's (or region's) light came from, and why an expression took
//! each of them or not.

use crate::eval::strings::{NodeTotals, node_totals};
use crate::eval::{EvalError, NodeMatches, Normalise, luminance};
use crate::event::write_event;
use crate::log::{LogReader, NodeId};
use crate::lpe::LpeSet;

/// A rectangle of pixels, `x0..x1` × `y0..y1` (exclusive ends, like a crop window).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct PixelRect {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl PixelRect {
    /// The single pixel (`x`, `y`).
    pub fn pixel(x: u32, y: u32) -> PixelRect {
        PixelRect {
            x0: x,
            y0: y,
            x1: x.saturating_add(1),
            y1: y.saturating_add(1),
        }
    }
}

/// One event string of the area.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExplainedString {
    /// In LPE notation.
    pub path: String,
    pub rgb: [f64; 3],
    /// Luminance of `rgb`.
    pub energy: f64,
    /// `energy` / the area's total energy.
    pub share: f64,
    pub entries: u64,
    pub nonfinite_skipped: u64,
    pub matched: bool,
    /// For a string that does not match: the 0-based index of the first event after which
    /// no completion can match.
    pub failed_at: Option<usize>,
    /// That event, in LPE notation.
    pub failed_event: Option<String>,
    /// What the expression could accept there instead (LPE notation).
    pub could_accept: Vec<String>,
    /// The string matches, but its light is not in the light select.
    pub excluded_by_light_select: bool,
}

/// The result of [`explain_area`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AreaExplanation {
    pub area: PixelRect,
    /// Pixels of the area that the log holds.
    pub pixels: u64,
    /// Σ of the luminance of every string in the area.
    pub total_energy: f64,
    /// Of that, what the expression captures.
    pub captured_energy: f64,
    /// Distinct strings with entries in the area.
    pub strings: u64,
    /// Of those, how many the expression matches.
    pub strings_matched: u64,
    /// Non-finite (NaN/inf) entries in the area, skipped: in no energy or RGB figure.
    pub nonfinite_skipped: u64,
    /// The expression matches no complete path over the log's labels at all.
    pub matches_nothing: bool,
    /// The strings, by energy (largest first), at most `top`.
    pub rows: Vec<ExplainedString>,
}

/// Explains expression `expr` of `set` (compiled against `reader.alphabet()`) over the
/// pixels of `area` (the whole image when `None`): every distinct string with entries
/// there, by energy, at most `top` rows (all when `None`); the summary counts all strings.
///
/// # Errors
/// [`EvalError::Usage`] for an area outside the image or an expression index out of range;
/// [`EvalError::Compile`] if the explain analysis exceeds the DFA size limits;
/// [`EvalError::Log`] for a block that fails to decode.
pub fn explain_area(
    reader: &LogReader,
    set: &LpeSet,
    expr: usize,
    area: Option<PixelRect>,
    top: Option<usize>,
    normalise: Normalise,
) -> Result<AreaExplanation, EvalError> {
    let log = reader.path().display().to_string();
    if expr >= set.len() {
        return Err(EvalError::Usage {
            log,
            detail: format!(
                "expression index {expr} is out of range (the set has {})",
                set.len()
            ),
        });
    }
    let totals: NodeTotals = node_totals(reader, area, normalise)?;
    let matches = NodeMatches::build(set, reader.trie());
    let alphabet = reader.alphabet();
    let explainer = set
        .explainer(expr, alphabet)
        .map_err(|source| EvalError::Compile {
            log: log.clone(),
            source,
        })?;
    let info = &reader.header().info;
    let area = area.unwrap_or(PixelRect {
        x0: 0,
        y0: 0,
        x1: info.width,
        y1: info.height,
    });
    let total_energy = totals.total_energy();
    let mut nodes: Vec<usize> = (0..totals.rgb.len())
        .filter(|&i| totals.entries[i] > 0 || totals.nonfinite[i] > 0)
        .collect();
    let strings = nodes.len() as u64;
    let mut strings_matched = 0u64;
    let mut captured_energy = 0.0f64;
    for &i in &nodes {
        if matches.matches(NodeId(i as u32), expr) {
            strings_matched += 1;
            captured_energy += luminance(totals.rgb[i]);
        }
    }
    nodes.sort_by(|&a, &b| {
        luminance(totals.rgb[b])
            .total_cmp(&luminance(totals.rgb[a]))
            .then(a.cmp(&b))
    });
    if let Some(t) = top {
        nodes.truncate(t);
    }
    let mut matches_nothing = false;
    let rows = nodes
        .into_iter()
        .map(|i| {
            let s = reader.trie().event_string(NodeId(i as u32));
            let matched = matches.matches(NodeId(i as u32), expr);
            let energy = luminance(totals.rgb[i]);
            let mut row = ExplainedString {
                path: s.display(alphabet).to_string(),
                rgb: totals.rgb[i],
                energy,
                share: if total_energy != 0.0 {
                    energy / total_energy
                } else {
                    0.0
                },
                entries: totals.entries[i],
                nonfinite_skipped: totals.nonfinite[i],
                matched,
                failed_at: None,
                failed_event: None,
                could_accept: Vec::new(),
                excluded_by_light_select: false,
            };
            if !matched {
                let ex = explainer.explain(s.events());
                matches_nothing |= ex.matches_nothing;
                row.failed_at = ex.failed_at;
                row.failed_event = ex.failed_at.and_then(|k| {
                    let mut t = String::new();
                    s.events()
                        .get(k)
                        .and_then(|e| write_event(&mut t, e, alphabet).ok())
                        .map(|_| t)
                });
                row.could_accept = ex.could_accept;
                row.excluded_by_light_select = ex.excluded_by_light_select;
            }
            row
        })
        .collect();
    Ok(AreaExplanation {
        area,
        pixels: totals.pixels,
        total_energy,
        captured_energy,
        strings,
        strings_matched,
        nonfinite_skipped: totals.nonfinite.iter().sum(),
        matches_nothing,
        rows,
    })
}
