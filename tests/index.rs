//! The path-space index (`pathlog index`, `LOG.pidx`): evaluation from it equals evaluation
//! from the log alone — images, and every figure — for decided and undecided expressions,
//! every prefix depth, non-finite entries and f32 overflow; a stale or damaged index is
//! refused, naming the file.

// Channel loops index several arrays in step.
#![allow(clippy::needless_range_loop)]

mod eval_support;

use eval_support::{TempDir, TestLog, compile, random_log, spec};
use pathlog::eval::{self, EvalError, EvalOptions, Evaluation, ImagePool, NodeMatches, Normalise};
use pathlog::log::index::{IndexReader, build_index, sidecar_path};
use pathlog::log::{LogErrorKind, LogReader};
use pathlog::lpe::LpeSpec;

fn opts(normalise: Normalise) -> EvalOptions {
    EvalOptions {
        allow_salvaged: false,
        normalise,
        beauty_image: true,
        images: None,
    }
}

/// Evaluates `specs` from the log alone and from an index at `depth`; returns both.
fn both(
    reader: &LogReader,
    log: &std::path::Path,
    specs: &[LpeSpec],
    depth: u32,
    normalise: Normalise,
) -> (Evaluation, Evaluation) {
    let set = compile(reader, specs);
    let flat = eval::evaluate(reader, &set, &opts(normalise)).expect("flat evaluation");
    let ix_path = sidecar_path(log);
    build_index(reader, depth, &ix_path, &|_| {}).expect("index builds");
    let ix = IndexReader::open(&ix_path, reader).expect("index opens");
    let m = NodeMatches::build(&set, reader.trie());
    let indexed = eval::evaluate_indexed(reader, &ix, &set, &m, &opts(normalise)).expect("indexed");
    (flat, indexed)
}

/// Same images within 1e-6 relative (f64 sums in another order, records rounded to f32
/// once) and the same figures.
fn assert_same(a: &Evaluation, b: &Evaluation, what: &str) {
    assert_eq!(a.layers.len(), b.layers.len());
    for (la, lb) in a
        .layers
        .iter()
        .chain([&a.beauty])
        .zip(b.layers.iter().chain([&b.beauty]))
    {
        assert_eq!(la.name, lb.name);
        assert_eq!(la.pixels.len(), lb.pixels.len());
        for (i, (p, q)) in la.pixels.iter().zip(&lb.pixels).enumerate() {
            for c in 0..3 {
                let (x, y) = (f64::from(p[c]), f64::from(q[c]));
                let same = x == y || (x - y).abs() <= 1e-6 * x.abs().max(y.abs());
                assert!(
                    same,
                    "{what}: {} pixel {i} channel {c}: log {x}, index {y}",
                    la.name
                );
            }
        }
        assert_eq!(
            la.stats.entries, lb.stats.entries,
            "{what}: {} entries",
            la.name
        );
        assert_eq!(
            la.stats.nonfinite_skipped, lb.stats.nonfinite_skipped,
            "{what}: {} non-finite",
            la.name
        );
        assert_eq!(la.stats.paths_matched, lb.stats.paths_matched);
        let (ea, eb) = (la.stats.energy, lb.stats.energy);
        assert!(
            (ea - eb).abs() <= 1e-9 * ea.abs().max(eb.abs()) + 1e-300,
            "{what}: {} energy {ea} vs {eb}",
            la.name
        );
    }
    assert_eq!(a.entries, b.entries, "{what}: entries read");
    assert_eq!(
        a.nonfinite_skipped, b.nonfinite_skipped,
        "{what}: non-finite"
    );
    assert_eq!(a.pixels_without_samples, b.pixels_without_samples);
}

fn random_specs() -> Vec<LpeSpec> {
    vec![
        spec("direct", "C<RD>L", None),
        spec("gi", "C<RD>(.+L|.*[OB])", None),
        spec("glossy_key", "C<RG>.*L", Some(&["key"])),
        spec("not_direct", "^(C<R.>L)", None),
        spec(
            "floor_or_bg",
            "(C.*'floor'.*)|(C.*B)",
            Some(&["rim", "fill"]),
        ),
        spec("volume", "C.*V.*", None),
        spec("two_to_three", "C<RD>{2,3}L", None),
        spec("last_on_wall", "C.*<R.'wall'>L", None),
        spec("all", "C.*", None),
        spec("diff", "C<RD>(.+L|.*[OB])-(C<RD>.*B)", None),
    ]
}

#[test]
fn indexed_evaluation_equals_the_log_at_every_depth() {
    let dir = TempDir::new("ix-depths");
    let p = dir.path("r.plog");
    let mut t = random_log(11, 9, 30, 5);
    t.spp = 4;
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = random_specs();
    for depth in [1, 2, 3, 4, 6] {
        for normalise in [Normalise::MeanPerSample, Normalise::Sum] {
            let (flat, ix) = both(&r, &p, &specs, depth, normalise);
            assert_same(&flat, &ix, &format!("depth {depth}, {normalise:?}"));
            let u = ix.index.as_ref().expect("index use is reported");
            assert_eq!(u.depth, depth);
            assert_eq!(u.pixels_from_index + u.pixels_from_log, 11 * 9);
            assert!(flat.index.is_none());
        }
    }
}

#[test]
fn decided_expressions_never_read_the_log() {
    let dir = TempDir::new("ix-decided");
    let p = dir.path("r.plog");
    random_log(8, 6, 25, 9).write(&p);
    let r = LogReader::open(&p).unwrap();
    // Each decided within two events plus the terminator.
    let specs = [
        spec("direct", "C<RD>L", None),
        spec("gi", "C<RD>.+L", None),
        spec("key", "C.*L", Some(&["key"])),
        spec("bg", "C.*B", None),
        spec("glossy_first", "C<RG>.*", None),
    ];
    let (flat, ix) = both(&r, &p, &specs, 2, Normalise::MeanPerSample);
    assert_same(&flat, &ix, "decided");
    let u = ix.index.as_ref().unwrap();
    assert_eq!(u.undecided_keys, 0);
    assert_eq!(u.pixels_from_log, 0);
    assert_eq!(u.pixels_from_index, 48);
    // An expression on the exact depth is not decided at depth 1: the pixels holding such
    // keys come from the log, with the same result.
    let deep = [spec("three", "C<RD>{3}L", None)];
    let (flat, ix) = both(&r, &p, &deep, 1, Normalise::MeanPerSample);
    assert_same(&flat, &ix, "undecided");
    let u = ix.index.as_ref().unwrap();
    assert!(u.undecided_keys > 0);
    assert!(u.pixels_from_log > 0);
}

#[test]
fn non_finite_entries_and_f32_overflow_match_the_log() {
    let dir = TempDir::new("ix-nan");
    let p = dir.path("nan.plog");
    let mut t = TestLog::new(3, 1, 1);
    let big = 3.0e38f32;
    t.add(0, 0, "C<RD'a'><RD'a'><RD'a'><L'k'>", [1.0, 1.0, 1.0])
        .add(0, 0, "C<RD'a'><RD'a'><RG'a'><L'k'>", [f32::NAN, 0.0, 0.0])
        .add(0, 0, "C<RD'a'><RD'a'><RS'a'><L'k'>", [0.25, 0.5, 0.75])
        .add(0, 0, "C<RD'a'>B", [0.5, 0.5, 0.5])
        .add(
            1,
            0,
            "C<RD'a'><RD'a'><RD'a'><L'k'>",
            [f32::INFINITY, 1.0, 1.0],
        )
        .add(
            1,
            0,
            "C<RD'a'><RD'a'><RG'a'><L'k'>",
            [2.0, f32::NEG_INFINITY, 1.0],
        )
        .add(1, 0, "CB", [2.0, 2.0, 2.0])
        // Two finite values whose f32 sum overflows, merged into one key at depth 2.
        .add(2, 0, "C<RD'a'><RD'a'><RD'a'><L'k'>", [big, 1.0, 1.0])
        .add(2, 0, "C<RD'a'><RD'a'><RG'a'><L'k'>", [big, 1.0, 1.0]);
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = [
        spec("all", "C.*", None),
        spec("deep", "C<RD><RD>.+L", None),
        spec("glossy_last", "C.*<RG>L", None),
        spec("b", "C.*B", None),
    ];
    for depth in [1, 2, 3, 8] {
        let (flat, ix) = both(&r, &p, &specs, depth, Normalise::Sum);
        assert_same(&flat, &ix, &format!("depth {depth}"));
        assert_eq!(ix.nonfinite_skipped, 3);
        // The overflowing pixel is infinite in both, as an f32 image of that sum must be.
        assert!(flat.layers[0].pixels[2][0].is_infinite());
        assert!(ix.layers[0].pixels[2][0].is_infinite());
        assert_eq!(ix.layers[0].pixels[0], [1.75, 2.0, 2.25]);
    }
}

#[test]
fn a_stale_or_damaged_index_is_refused_naming_the_file() {
    let dir = TempDir::new("ix-stale");
    let p = dir.path("r.plog");
    random_log(6, 4, 10, 1).write(&p);
    let r = LogReader::open(&p).unwrap();
    let ix_path = sidecar_path(&p);
    build_index(&r, 3, &ix_path, &|_| {}).unwrap();
    let ix = IndexReader::open(&ix_path, &r).unwrap();
    assert!(ix.verify(&r).is_empty(), "{:?}", ix.verify(&r));
    drop(ix);

    // The log re-rendered with other contributions: the index no longer describes it.
    drop(r);
    random_log(6, 4, 10, 2).write(&p);
    let r2 = LogReader::open(&p).unwrap();
    let e = IndexReader::open(&ix_path, &r2).unwrap_err();
    assert!(matches!(e.kind, LogErrorKind::StaleIndex(_)), "{e}");
    assert!(e.to_string().contains("r.plog.pidx"), "{e}");

    // A flipped byte inside a block payload: found when the block is read, naming it.
    build_index(&r2, 3, &ix_path, &|_| {}).unwrap();
    let mut bytes = std::fs::read(&ix_path).unwrap();
    let ix = IndexReader::open(&ix_path, &r2).unwrap();
    let at = ix.blocks()[1].offset as usize + 64 + 70;
    drop(ix);
    bytes[at] ^= 0x40;
    std::fs::write(&ix_path, &bytes).unwrap();
    let ix = IndexReader::open(&ix_path, &r2).unwrap();
    let problems = ix.verify(&r2);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert_eq!(problems[0].block, Some(1));
    let set = compile(&r2, &random_specs());
    let m = NodeMatches::build(&set, r2.trie());
    let err = eval::evaluate_indexed(&r2, &ix, &set, &m, &EvalOptions::default()).unwrap_err();
    match &err {
        EvalError::Log(e) => {
            assert!(matches!(e.kind, LogErrorKind::BadCrc { .. }), "{e}");
            assert_eq!(e.block, Some(1));
            assert!(e.to_string().contains(".pidx"), "{e}");
        }
        other => panic!("expected a log error, got {other}"),
    }

    // Truncated, and not an index at all.
    std::fs::write(&ix_path, &bytes[..bytes.len() - 10]).unwrap();
    assert!(IndexReader::open(&ix_path, &r2).is_err());
    assert!(IndexReader::open(&p, &r2).is_err());
    // Depth out of range.
    assert!(build_index(&r2, 0, &ix_path, &|_| {}).is_err());
}

#[test]
fn corrupt_index_bytes_never_panic_and_never_change_results_silently() {
    let dir = TempDir::new("ix-fuzz");
    let p = dir.path("r.plog");
    let mut t = random_log(5, 4, 9, 21);
    t.spp = 2;
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let ix_path = sidecar_path(&p);
    build_index(&r, 2, &ix_path, &|_| {}).unwrap();
    let good = std::fs::read(&ix_path).unwrap();
    let specs = random_specs();
    let set = compile(&r, &specs);
    let m = NodeMatches::build(&set, r.trie());
    let reference = eval::evaluate(&r, &set, &EvalOptions::default()).unwrap();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut refused = 0;
    for _ in 0..300 {
        let mut bytes = good.clone();
        let at = (next() % bytes.len() as u64) as usize;
        let bit = 1u8 << (next() % 8);
        bytes[at] ^= bit;
        std::fs::write(&ix_path, &bytes).unwrap();
        let Ok(ix) = IndexReader::open(&ix_path, &r) else {
            refused += 1;
            continue;
        };
        match eval::evaluate_indexed(&r, &ix, &set, &m, &EvalOptions::default()) {
            Err(_) => refused += 1,
            // A flip the format does not cover (padding) must not change any result.
            Ok(ev) => {
                for (a, b) in reference.layers.iter().zip(&ev.layers) {
                    for (x, y) in a.pixels.iter().zip(&b.pixels) {
                        for c in 0..3 {
                            assert!(
                                (x[c] - y[c]).abs() <= 1e-6 * x[c].abs().max(y[c].abs()),
                                "byte {at} bit {bit}: {} changed silently",
                                a.name
                            );
                        }
                    }
                }
            }
        }
    }
    assert!(refused > 200, "only {refused} of 300 flips were refused");
}

#[test]
fn pixels_of_one_record_match_the_log_exactly() {
    let dir = TempDir::new("ix-one");
    let p = dir.path("one.plog");
    let mut t = TestLog::new(4, 2, 3);
    // One path per pixel (one record), a pixel with two paths under one key, an empty one.
    t.add(0, 0, "C<RD'a'><L'k'>", [1.0, 2.0, 3.0])
        .add(1, 0, "C<RD'a'><RD'a'><RD'a'><L'k'>", [0.125, 0.25, 0.5])
        .add(2, 0, "C<RG'a'>B", [4.0, 4.0, 4.0])
        .add(3, 0, "C<RD'a'><RD'a'><RG'a'><L'k'>", [0.5, 0.5, 0.5])
        .add(3, 0, "C<RD'a'><RD'a'><RD'a'><L'k'>", [0.25, 0.25, 0.25])
        .add(0, 1, "C<L'k'>", [8.0, 8.0, 8.0]);
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = [
        spec("direct", "C<RD>L", None),
        spec("deep", "C<RD><RD>.+L", None),
        spec("all", "C.*", None),
        spec("none", "C<TS>.*", None),
    ];
    for normalise in [Normalise::MeanPerSample, Normalise::Sum] {
        let (flat, ix) = both(&r, &p, &specs, 2, normalise);
        assert_same(&flat, &ix, "one record");
        for (a, b) in flat
            .layers
            .iter()
            .chain([&flat.beauty])
            .zip(ix.layers.iter().chain([&ix.beauty]))
        {
            assert_eq!(a.pixels, b.pixels, "{}: bit for bit", a.name);
            assert_eq!(a.stats, b.stats, "{}", a.name);
        }
        assert_eq!(ix.index.as_ref().unwrap().pixels_from_log, 0);
    }
}

/// Pixels and figures of `a` and `b` bit for bit.
fn assert_bits(a: &Evaluation, b: &Evaluation, what: &str) {
    for (la, lb) in a
        .layers
        .iter()
        .chain([&a.beauty])
        .zip(b.layers.iter().chain([&b.beauty]))
    {
        let bits =
            |l: &[[f32; 3]]| -> Vec<u32> { l.iter().flat_map(|p| p.map(f32::to_bits)).collect() };
        assert_eq!(bits(&la.pixels), bits(&lb.pixels), "{what}: {}", la.name);
        assert_eq!(la.stats, lb.stats, "{what}: {}", la.name);
    }
    assert_eq!(a.layers.len(), b.layers.len());
}

#[test]
fn reused_images_give_the_same_bits_as_fresh_ones() {
    let dir = TempDir::new("ix-pool");
    let p = dir.path("r.plog");
    let (w, h) = (11, 9);
    let mut t = random_log(w, h, 30, 6);
    t.spp = 4;
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = random_specs();
    let set = compile(&r, &specs);
    let m = NodeMatches::build(&set, r.trie());
    let ix_path = sidecar_path(&p);
    build_index(&r, 2, &ix_path, &|_| {}).expect("index builds");
    let ix = IndexReader::open(&ix_path, &r).expect("index opens");
    let fresh = opts(Normalise::MeanPerSample);
    let flat = eval::evaluate_with(&r, &set, &m, &fresh).unwrap();
    let indexed = eval::evaluate_indexed(&r, &ix, &set, &m, &fresh).unwrap();

    // Stale images (garbage, NaN included) of the right size, and one of another size.
    let npix = (w * h) as usize;
    let pool = ImagePool::new();
    let poison = || {
        pool.clear();
        for _ in 0..=specs.len() {
            pool.put(vec![[f32::NAN, -1.0, 7.5]; npix]);
        }
        pool.put(vec![[3.0; 3]; npix + 1]);
    };
    let pooled = EvalOptions {
        images: Some(pool.clone()),
        ..opts(Normalise::MeanPerSample)
    };
    poison();
    let mut a = eval::evaluate_with(&r, &set, &m, &pooled).unwrap();
    assert_eq!(pool.len(), 1, "the right-sized images are taken");
    assert_bits(&flat, &a, "flat");
    pool.recycle(&mut a);
    assert_eq!(pool.len(), specs.len() + 2);
    assert!(
        a.layers
            .iter()
            .chain([&a.beauty])
            .all(|l| l.pixels.is_empty())
    );
    assert_eq!(a.layers[1].stats, flat.layers[1].stats, "figures stay");
    poison();
    let b = eval::evaluate_indexed(&r, &ix, &set, &m, &pooled).unwrap();
    assert_bits(&indexed, &b, "indexed");
    // Outside its `nonzero` ranges every pixel of a layer is black.
    for l in flat.layers.iter().chain([&flat.beauty]) {
        for (i, px) in l.pixels.iter().enumerate() {
            let inside = l
                .nonzero
                .iter()
                .any(|&(lo, hi)| (lo..=hi).contains(&(i as u32)));
            assert!(inside || *px == [0.0; 3], "{} pixel {i}: {px:?}", l.name);
        }
    }
    // Images recycled from one log (clearing only their non-zero ranges) give another
    // log of the same size exactly its fresh images, from the log and from its index.
    let q = dir.path("other.plog");
    let mut t2 = random_log(w, h, 12, 7);
    t2.spp = 2;
    t2.write(&q);
    let r2 = LogReader::open(&q).unwrap();
    let set2 = compile(&r2, &specs);
    let m2 = NodeMatches::build(&set2, r2.trie());
    build_index(&r2, 1, &sidecar_path(&q), &|_| {}).expect("index builds");
    let ix2 = IndexReader::open(sidecar_path(&q), &r2).expect("index opens");
    let flat2 = eval::evaluate_with(&r2, &set2, &m2, &fresh).unwrap();
    let indexed2 = eval::evaluate_indexed(&r2, &ix2, &set2, &m2, &fresh).unwrap();
    for round in 0..2 {
        pool.clear();
        let mut from_a = eval::evaluate_with(&r, &set, &m, &pooled).unwrap();
        pool.recycle(&mut from_a);
        let mut c = eval::evaluate_with(&r2, &set2, &m2, &pooled).unwrap();
        assert_bits(&flat2, &c, &format!("flat, other log, round {round}"));
        pool.recycle(&mut c);
        let mut d = eval::evaluate_indexed(&r2, &ix2, &set2, &m2, &pooled).unwrap();
        assert_bits(&indexed2, &d, &format!("indexed, other log, round {round}"));
        pool.recycle(&mut d);
        let e = eval::evaluate_indexed(&r, &ix, &set, &m, &pooled).unwrap();
        assert_bits(
            &indexed,
            &e,
            &format!("indexed, back to the first, round {round}"),
        );
    }

    // More images than the pool holds: the rest are allocated.
    pool.clear();
    pool.put(vec![[f32::NAN; 3]; npix]);
    let a = eval::evaluate_with(&r, &set, &m, &pooled).unwrap();
    assert!(pool.is_empty());
    assert_bits(&flat, &a, "one pooled image");
}

#[test]
fn every_flipped_index_byte_is_caught_by_verify() {
    // Padding included (the log's reader rejects non-zero padding too); only the reserved
    // preamble bytes 12..16 are ignored.
    let dir = TempDir::new("ix-every-byte");
    let p = dir.path("r.plog");
    random_log(6, 4, 10, 5).write(&p);
    let r = LogReader::open(&p).unwrap();
    let ix_path = sidecar_path(&p);
    build_index(&r, 2, &ix_path, &|_| {}).unwrap();
    let good = std::fs::read(&ix_path).unwrap();
    for at in (0..good.len()).filter(|i| !(12..16).contains(i)) {
        let mut bytes = good.clone();
        bytes[at] ^= 0x20;
        std::fs::write(&ix_path, &bytes).unwrap();
        if let Ok(ix) = IndexReader::open(&ix_path, &r) {
            let problems = ix.verify(&r);
            assert!(!problems.is_empty(), "flip at byte {at} passed verify");
            assert!(problems.iter().all(|e| e.to_string().contains(".pidx")));
        }
    }
}
