//! Evaluation from a path-space index ([`crate::log::index`]).
//!
//! Every node of the trie has a key; a key's per-pixel sum stands for all the entries of its
//! nodes in that pixel. For each key the evaluator checks, per expression, whether the
//! expression accepts all of the key's nodes or none of them (it is *decided* there): then
//! the key's sum is added or not, exactly as its entries would have been. A pixel holding a
//! key where some expression is not decided is evaluated from the log's own entries instead,
//! so the result equals [`super::evaluate`]'s up to the order of f64 additions (records are
//! f64 sums of entries rounded once to f32).
//!
//! The figures match too: records carry how many entries they sum, non-finite entries are
//! records of their own (skipped and counted as in the log).

use std::borrow::Cow;

use crate::log::block::{BlockView, ColourColumn, NodeColumn};
use crate::log::index::{IndexKeys, IndexReader};
use crate::log::{LogError, LogReader};
use crate::lpe::LpeSet;

use super::{
    BlockOut, BlockStats, Column, EvalError, EvalOptions, Evaluation, IndexUse, NodeMatches, Ones,
    PixelPass, add_masked, check_inputs, log_name, run_pass,
};

/// Per key: the expressions that accept every node of the key (as a match table over keys),
/// and whether some expression accepts some but not all of them.
fn key_tables(matches: &NodeMatches, keys: &IndexKeys) -> (NodeMatches, Vec<bool>) {
    let words = matches.words;
    let nk = keys.len();
    let mut all = vec![!0u64; nk * words];
    let mut any = vec![0u64; nk * words];
    let mut seen = vec![false; nk];
    for (n, &k) in keys.of_nodes().iter().enumerate() {
        let k = k as usize;
        let row = matches.row(n);
        if k >= nk || row.len() != words {
            continue;
        }
        seen[k] = true;
        for w in 0..words {
            all[k * words + w] &= row[w];
            any[k * words + w] |= row[w];
        }
    }
    let mut undecided = vec![false; nk];
    for k in 0..nk {
        let r = k * words..(k + 1) * words;
        if !seen[k] {
            all[r].fill(0);
            continue;
        }
        if all[r.clone()] != any[r.clone()] {
            undecided[k] = true;
            // Never used: such pixels are evaluated from the log.
            all[r].fill(0);
        }
    }
    (NodeMatches::from_bits(matches.exprs, words, all), undecided)
}

/// The colours of entries `s..e` of `v` as f32 (borrowed for f32 blocks).
fn pixel_colours<'v>(
    v: &'v BlockView<'_>,
    s: usize,
    e: usize,
    buf: &'v mut Vec<[f32; 3]>,
) -> &'v [[f32; 3]] {
    match &v.colours {
        ColourColumn::F32(c) => c.get(s..e).unwrap_or(&[]),
        ColourColumn::F16 { .. } => {
            buf.clear();
            buf.extend((s..e).map(|i| v.rgb(i)));
            buf
        }
    }
}

/// Adds pixel `i` of log block `lv` (the same pixel as the index's) through `pass`.
fn log_pixel(
    pass: &mut PixelPass<'_>,
    lv: &BlockView<'_>,
    i: usize,
    buf: &mut Vec<[f32; 3]>,
    st: &mut BlockStats,
) -> Option<[f64; 4]> {
    let span = lv.pixels.get(i)?;
    let (s, e) = (span.start as usize, (span.start + span.len) as usize);
    let cs = pixel_colours(lv, s, e, buf);
    Some(match &lv.nodes {
        NodeColumn::U16(n) => pass.accumulate(n.get(s..e)?, cs, Ones, st),
        NodeColumn::U32(n) => pass.accumulate(n.get(s..e)?, cs, Ones, st),
    })
}

/// Pixels of at most this many records add each record straight to its expressions.
const FEW: usize = 4;

/// Writes a pixel holding one finite record `c` (summing `n` entries) of a key whose
/// expressions are `row`: the value [`PixelPass::put`] would write, to the beauty and to each
/// of those expressions, with the same figures.
#[inline(always)]
fn one_record(
    out: &mut BlockOut<'_, '_>,
    local: usize,
    row: &[u64],
    c: &[f32; 3],
    n: u32,
    scale: f64,
    st: &mut BlockStats,
) {
    let v = [
        f64::from(c[0]) * scale,
        f64::from(c[1]) * scale,
        f64::from(c[2]) * scale,
    ];
    let px = [v[0] as f32, v[1] as f32, v[2] as f32];
    let l = super::luminance(v);
    st.all_entries += u64::from(n);
    let Some((beauty, layers)) = out.slices.split_last_mut() else {
        return;
    };
    if let Some(p) = beauty.get_mut(local) {
        *p = px;
    }
    st.beauty_energy += l;
    super::for_bits(row, |e| {
        if let Some(p) = layers.get_mut(e).and_then(|s| s.get_mut(local)) {
            *p = px;
        }
        if let Some(x) = st.energy.get_mut(e) {
            *x += l;
        }
        if let Some(x) = st.entries.get_mut(e) {
            *x += u64::from(n);
        }
    });
}

/// Sums a pixel of at most [`FEW`] records for `K` ≤ [`super::DIRECT_MAX`] expressions (one
/// bit word per key in `rows`), in registers: the beauty (RGB, entries), each expression's
/// sum (a record masked out by a bitwise AND adds +0.0, which changes no sum: these start at
/// +0.0 and never become -0.0), and the mask of expressions some record belongs to. The same
/// f64 additions in the same order as [`PixelPass::accumulate_few`].
#[inline(always)]
fn few_sums<const K: usize, Key: Copy + Into<u32>>(
    ks: &[Key],
    cs: &[[f32; 3]],
    ns: &[u32],
    rows: &[u64],
) -> ([f64; 4], [[f64; 4]; K], u64) {
    let mut b = [0.0f64; 4];
    let mut a = [[0.0f64; 4]; K];
    let mut any = 0u64;
    for ((k, c), n) in ks.iter().zip(cs).zip(ns) {
        let m = rows.get((*k).into() as usize).copied().unwrap_or(0);
        any |= m;
        let v = [
            f64::from(c[0]),
            f64::from(c[1]),
            f64::from(c[2]),
            f64::from(*n),
        ];
        add_masked(&mut b, &mut a, &v, m);
    }
    (b, a, any & ((1u64 << K) - 1))
}

/// Writes a pixel summed by [`few_sums`]: what [`PixelPass::put`] writes and counts for the
/// same sums (entries counted).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn put_few<const K: usize>(
    out: &mut BlockOut<'_, '_>,
    local: usize,
    b: [f64; 4],
    a: [[f64; 4]; K],
    touched: u64,
    scale: f64,
    st: &mut BlockStats,
) {
    let Some((beauty, layers)) = out.slices.split_last_mut() else {
        return;
    };
    let put = |a: &[f64; 4]| -> ([f32; 3], f64) {
        let v = [a[0] * scale, a[1] * scale, a[2] * scale];
        ([v[0] as f32, v[1] as f32, v[2] as f32], super::luminance(v))
    };
    if b[3] > 0.0 {
        let (v, l) = put(&b);
        if let Some(p) = beauty.get_mut(local) {
            *p = v;
        }
        st.beauty_energy += l;
    }
    for (e, ae) in a.iter().enumerate() {
        if (touched >> e) & 1 == 0 || ae[3] <= 0.0 {
            continue;
        }
        let (v, l) = put(ae);
        if let Some(p) = layers.get_mut(e).and_then(|s| s.get_mut(local)) {
            *p = v;
        }
        if let Some(x) = st.energy.get_mut(e) {
            *x += l;
        }
        if let Some(x) = st.entries.get_mut(e) {
            *x += ae[3] as u64;
        }
    }
}

/// A pixel of 2 to [`FEW`] records for `K` ≤ [`super::DIRECT_MAX`] expressions, summed in
/// registers; false (nothing written) when some record is not finite.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn few_direct<const K: usize, Key: Copy + Into<u32>>(
    out: &mut BlockOut<'_, '_>,
    local: usize,
    ks: &[Key],
    cs: &[[f32; 3]],
    ns: &[u32],
    rows: &[u64],
    samples: u32,
    st: &mut BlockStats,
) -> bool {
    let (b, a, touched) = few_sums::<K, Key>(ks, cs, ns, rows);
    // Finite f32 records cannot overflow an f64 sum: a non-finite sum means a non-finite
    // record, which the general path skips and counts.
    if !b[..3].iter().all(|v| v.is_finite()) {
        return false;
    }
    st.all_entries += ns.iter().map(|&n| u64::from(n)).sum::<u64>();
    let scale = out.scale(samples, true, st);
    put_few::<K>(out, local, b, a, touched, scale, st);
    true
}

/// Whether a pixel's keys `ks` include one where some expression is not decided.
fn holds_undecided<K: Copy + Into<u32>>(ks: &[K], undecided: &[bool]) -> bool {
    ks.iter()
        .any(|&k| undecided.get(k.into() as usize).copied().unwrap_or(true))
}

/// Pixels of index block `iv` that hold a key where some expression is not decided.
fn undecided_pixels<K: Copy + Into<u32>>(
    iv: &BlockView<'_>,
    ks: &[K],
    undecided: &[bool],
) -> usize {
    iv.pixels
        .iter()
        .filter(|p| {
            let keys = ks.get(p.start as usize..(p.start + p.len) as usize);
            holds_undecided(keys.unwrap_or(&[]), undecided)
        })
        .count()
}

#[allow(clippy::too_many_arguments)]
fn indexed_block<K: Copy + Into<u32>>(
    reader: &LogReader,
    b: usize,
    iv: &BlockView<'_>,
    ks_all: &[K],
    key_m: &NodeMatches,
    undecided: &[bool],
    any_undecided: bool,
    matches: &NodeMatches,
    slices: &mut [&mut [[f32; 3]]],
    opts: &EvalOptions,
) -> Result<BlockStats, LogError> {
    let k = matches.exprs;
    let mut st = BlockStats::new(k);
    if slices.is_empty() {
        return Ok(st);
    }
    let first = reader.blocks()[b].first_pixel;
    let mut out = BlockOut::new(slices, &iv.header, first, opts.normalise);
    let mut kpass = PixelPass::new(key_m);
    let mut npass: Option<PixelPass<'_>> = None;
    let mut log: Option<BlockView<'_>> = None;
    let mut buf = Vec::new();
    let colours = iv.colours_f32();
    let samples: Cow<'_, [u32]> = iv.samples.clone().unwrap_or(Cow::Borrowed(&[]));
    // Up to DIRECT_MAX expressions of one bit word: few-record pixels summed in registers.
    const _: () = assert!(super::DIRECT_MAX == 4, "one few_direct arm per K below");
    type FewFn<K> = fn(
        &mut BlockOut<'_, '_>,
        usize,
        &[K],
        &[[f32; 3]],
        &[u32],
        &[u64],
        u32,
        &mut BlockStats,
    ) -> bool;
    let direct: Option<FewFn<K>> = match (key_m.words, key_m.exprs) {
        (1, 1) => Some(few_direct::<1, K>),
        (1, 2) => Some(few_direct::<2, K>),
        (1, 3) => Some(few_direct::<3, K>),
        (1, 4) => Some(few_direct::<4, K>),
        _ => None,
    };
    let rows = &key_m.bits[..];
    let columns = ks_all.len().min(colours.len()).min(samples.len());
    for (i, span) in iv.pixels.iter().enumerate() {
        if span.len == 0 {
            // Nothing reached the pixel (nor any undecided key): every image stays 0.
            if span.start as usize <= columns && out.local(span.pixel.0).is_some() {
                st.pixels_from_index += 1;
            }
            continue;
        }
        let (s, e) = (span.start as usize, (span.start + span.len) as usize);
        let (Some(ks), Some(cs), Some(ns)) =
            (ks_all.get(s..e), colours.get(s..e), samples.get(s..e))
        else {
            continue;
        };
        let Some(local) = out.local(span.pixel.0) else {
            continue;
        };
        if any_undecided && holds_undecided(ks, undecided) {
            if log.is_none() {
                log = Some(reader.block(b)?);
            }
            let lv = log.as_ref().expect("decoded above");
            if lv.pixels.get(i).map(|p| p.pixel) != Some(span.pixel) {
                return Err(LogError::inconsistent(
                    format!(
                        "index block {b} pixel {} is not the log's pixel at the same position",
                        span.pixel.0
                    ),
                    iv.header.first_pixel as u64,
                )
                .in_block(b as u32));
            }
            let pass = npass.get_or_insert_with(|| PixelPass::new(matches));
            let Some(beauty) = log_pixel(pass, lv, i, &mut buf, &mut st) else {
                continue;
            };
            let n_entries = lv.pixels[i].len;
            let scale = out.scale(span.samples, n_entries > 0, &mut st);
            pass.put(&mut out, local, beauty, scale, &mut st, true);
            st.pixels_from_log += 1;
        } else {
            st.pixels_from_index += 1;
            match (ks, cs, ns) {
                // Nothing reached the pixel: every image stays 0.
                ([], _, _) => {}
                // The common case of a decided index: one finite record. The same
                // arithmetic as the general path, without its per-pixel machinery.
                ([k], [c], [n]) if c.iter().all(|v| v.is_finite()) => {
                    let scale = out.scale(span.samples, true, &mut st);
                    one_record(
                        &mut out,
                        local,
                        key_m.row((*k).into() as usize),
                        c,
                        *n,
                        scale,
                        &mut st,
                    );
                }
                _ if ks.len() <= FEW
                    && direct.is_some_and(|few| {
                        few(&mut out, local, ks, cs, ns, rows, span.samples, &mut st)
                    }) => {}
                _ if ks.len() <= FEW => {
                    let beauty = kpass.accumulate_few(ks, cs, Column(ns), &mut st);
                    let scale = out.scale(span.samples, true, &mut st);
                    kpass.put(&mut out, local, beauty, scale, &mut st, true);
                }
                _ => {
                    let beauty = kpass.accumulate(ks, cs, Column(ns), &mut st);
                    let scale = out.scale(span.samples, true, &mut st);
                    kpass.put(&mut out, local, beauty, scale, &mut st, true);
                }
            }
        }
    }
    Ok(st)
}

/// [`super::evaluate_with`] from a path-space index of the same log: the same images and
/// figures (up to the order of f64 additions), reading the index's per-key sums for every
/// pixel where all expressions are decided and the log's entries for the others.
///
/// # Errors
/// As [`super::evaluate_with`]; [`EvalError::Usage`] if `index` was opened for another log's
/// trie; [`EvalError::Log`] if an index or log block fails to decode.
pub fn evaluate_indexed(
    reader: &LogReader,
    index: &IndexReader,
    set: &LpeSet,
    matches: &NodeMatches,
    opts: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    check_inputs(reader, set, matches, opts)?;
    let log = log_name(reader);
    if index.keys().of_nodes().len() != reader.trie().len()
        || index.blocks().len() != reader.blocks().len()
    {
        return Err(EvalError::Usage {
            log,
            detail: format!(
                "the index {} was opened for another log",
                index.path().display()
            ),
        });
    }
    let prepare = || {
        let (key_m, undecided) = key_tables(matches, index.keys());
        let any_undecided = undecided.iter().any(|&u| u);
        (key_m, undecided, any_undecided)
    };
    let block_fn = |tables: &(NodeMatches, Vec<bool>, bool),
                    b: usize,
                    slices: &mut [&mut [[f32; 3]]]|
     -> Result<BlockStats, LogError> {
        let (key_m, undecided, any_undecided) = (&tables.0, &tables.1[..], tables.2);
        let iv = index.block(b)?;
        // A block where most pixels hold an undecided key is cheaper from the log alone (the
        // same result) than pixel by pixel from both.
        let from_log = match &iv.nodes {
            _ if !any_undecided => 0,
            NodeColumn::U16(ks) => undecided_pixels(&iv, &ks[..], undecided),
            NodeColumn::U32(ks) => undecided_pixels(&iv, &ks[..], undecided),
        };
        if from_log * 2 > iv.pixels.len() {
            let view = reader.block(b)?;
            let first = reader.blocks()[b].first_pixel;
            return Ok(super::eval_block(
                &view,
                matches,
                first,
                slices,
                opts.normalise,
            ));
        }
        // The index's sums stand for this block's entries, which are not read: a log block
        // damaged after the index was built is not seen here (the sums were made from the
        // intact block; checking its CRC would read the whole log, which this pass exists
        // to avoid). Blocks whose entries are needed are read, and checked, by `block()`.
        match &iv.nodes {
            NodeColumn::U16(ks) => indexed_block(
                reader,
                b,
                &iv,
                &ks[..],
                key_m,
                undecided,
                any_undecided,
                matches,
                slices,
                opts,
            ),
            NodeColumn::U32(ks) => indexed_block(
                reader,
                b,
                &iv,
                &ks[..],
                key_m,
                undecided,
                any_undecided,
                matches,
                slices,
                opts,
            ),
        }
    };
    let usage = |tables: &(NodeMatches, Vec<bool>, bool)| {
        Some(IndexUse {
            path: index.path().display().to_string(),
            depth: index.header().depth,
            keys: index.keys().len() as u64,
            undecided_keys: tables.1.iter().filter(|&&u| u).count() as u64,
            pixels_from_index: 0,
            pixels_from_log: 0,
        })
    };
    run_pass(reader, set, matches, opts, prepare, &block_fn, usage)
}
