//! The evaluator library on hand-made logs: exact images, set algebra, partitions, light
//! select, non-finite entries, salvage, explain, strings, node tables, EXR round trips.

// Channel loops index several arrays in step.
#![allow(clippy::needless_range_loop)]

mod eval_support;

use eval_support::{TempDir, TestLog, compile, random_log, spec};
use pathlog::eval::spec::{ExprList, LpeFile, split_name};
use pathlog::eval::{
    self, EvalError, EvalOptions, Evaluation, ImagePool, InnerLoop, NodeMatches, Normalise,
    PixelRect, StringSort, luminance,
};
use pathlog::event::EventString;
use pathlog::image::{self, Compression, ExrOptions, Layer};
use pathlog::log::{BlockCodec, ColourCodec, LogReader, NodeId, WriterOptions};
use pathlog::lpe::{Dialect, LpeSpec};

fn run(reader: &LogReader, specs: &[LpeSpec], normalise: Normalise) -> Evaluation {
    let set = compile(reader, specs);
    eval::evaluate(
        reader,
        &set,
        &EvalOptions {
            allow_salvaged: false,
            normalise,
            beauty_image: true,
            images: None,
        },
    )
    .expect("evaluates")
}

fn layer<'a>(ev: &'a Evaluation, name: &str) -> &'a [[f32; 3]] {
    &ev.layers
        .iter()
        .find(|l| l.name == name)
        .unwrap_or_else(|| panic!("no layer {name}"))
        .pixels
}

/// The hand-made 3 × 2 log of most tests: labels floor, wall, lights key, fill.
fn small_log() -> TestLog {
    let mut t = TestLog::new(3, 2, 2);
    t.add(0, 0, "C<RD'floor'><L'key'>", [1.0, 2.0, 3.0])
        .add(0, 0, "C<RD'floor'><L'key'>", [0.5, 0.5, 0.5]) // aggregated with the first
        .add(0, 0, "C<RG'wall'><L'key'>", [4.0, 0.0, 0.0])
        .add(0, 0, "C<RD'floor'><RD'wall'><L'fill'>", [0.25, 0.25, 0.25])
        .add(1, 0, "C<RD'wall'><L'fill'>", [2.0, 2.0, 2.0])
        .add(1, 0, "CB", [0.125, 0.25, 0.5])
        .add(2, 0, "C<L'key'>", [8.0, 8.0, 8.0])
        .add(0, 1, "C<RD'floor'>B", [1.0, 1.0, 1.0])
        .add(1, 1, "C<TS'wall'><RD'floor'><L'key'>", [3.0, 3.0, 3.0]);
    // Pixel (2, 1) has samples but no contributions.
    t
}

#[test]
fn eval_images_equal_hand_computed_sums() {
    let dir = TempDir::new("hand");
    let p = dir.path("small.plog");
    small_log().write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = [
        spec("direct", "C<RD>L", None),
        spec("floor", "C<RD'floor'>.*", None),
        spec("bg", "C.*B", None),
        spec("key", "C.*L", Some(&["key"])),
    ];
    for (normalise, div) in [(Normalise::Sum, 1.0f64), (Normalise::MeanPerSample, 2.0)] {
        let ev = run(&r, &specs, normalise);
        let px = |v: [f64; 3]| {
            [
                (v[0] / div) as f32,
                (v[1] / div) as f32,
                (v[2] / div) as f32,
            ]
        };
        let z = [0.0f32; 3];
        assert_eq!(
            layer(&ev, "direct"),
            &[px([1.5, 2.5, 3.5]), px([2.0, 2.0, 2.0]), z, z, z, z]
        );
        assert_eq!(
            layer(&ev, "floor"),
            &[px([1.75, 2.75, 3.75]), z, z, px([1.0, 1.0, 1.0]), z, z]
        );
        assert_eq!(
            layer(&ev, "bg"),
            &[z, px([0.125, 0.25, 0.5]), z, px([1.0, 1.0, 1.0]), z, z]
        );
        assert_eq!(
            layer(&ev, "key"),
            &[
                px([5.5, 2.5, 3.5]),
                z, // C.*L takes no B path, light select or not
                px([8.0, 8.0, 8.0]),
                z,
                px([3.0, 3.0, 3.0]),
                z
            ]
        );
        assert_eq!(
            ev.beauty.pixels,
            vec![
                px([5.75, 2.75, 3.75]),
                px([2.125, 2.25, 2.5]),
                px([8.0, 8.0, 8.0]),
                px([1.0, 1.0, 1.0]),
                px([3.0, 3.0, 3.0]),
                z
            ]
        );
        // Stats: entries and distinct paths.
        let direct = &ev.layers[0].stats;
        assert_eq!(direct.entries, 2);
        assert_eq!(direct.paths_matched, 2);
        assert_eq!(ev.entries, 8);
        assert_eq!(ev.nonfinite_skipped, 0);
        assert_eq!(ev.missing.count, 0);
        let beauty_energy: f64 = ev
            .beauty
            .pixels
            .iter()
            .map(|p| luminance([p[0].into(), p[1].into(), p[2].into()]))
            .sum();
        assert!((ev.beauty.stats.energy - beauty_energy).abs() < 1e-9 * beauty_energy);
        let key_share = ev.layers[3].stats.energy_share;
        assert!(key_share > 0.0 && key_share < 1.0, "{key_share}");
    }
}

#[test]
fn codecs_and_colour_formats_give_identical_images() {
    let dir = TempDir::new("codecs");
    let specs = [
        spec("gi", "C<RD>(.+L|.*[OB])", None),
        spec("all", "C.*", None),
        spec("tb", "C<T.>.*B", None),
    ];
    let mut images: Vec<Vec<Vec<[f32; 3]>>> = Vec::new();
    for (i, codec) in [BlockCodec::Raw, BlockCodec::Zstd(1)]
        .into_iter()
        .enumerate()
    {
        let mut t = random_log(7, 5, 9, 11);
        t.opts = WriterOptions {
            codec,
            ..WriterOptions::default()
        };
        let p = dir.path(&format!("c{i}.plog"));
        t.write(&p);
        let r = LogReader::open(&p).unwrap();
        let ev = run(&r, &specs, Normalise::MeanPerSample);
        images.push(ev.layers.into_iter().map(|l| l.pixels).collect());
    }
    assert_eq!(images[0], images[1]);
    // f16 colours: the multiples of 1/64 in [1/64, 1] are exact halves.
    let mut t = random_log(7, 5, 9, 11);
    t.opts.colour = ColourCodec::F16;
    let p = dir.path("f16.plog");
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let ev = run(&r, &specs, Normalise::MeanPerSample);
    let f16: Vec<Vec<[f32; 3]>> = ev.layers.into_iter().map(|l| l.pixels).collect();
    assert_eq!(images[0], f16);
}

fn close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 1e-6 * scale.abs().max(1e-30)
}

#[test]
fn set_algebra_holds_per_pixel() {
    let dir = TempDir::new("algebra");
    let p = dir.path("r.plog");
    random_log(16, 12, 24, 7).write(&p);
    let r = LogReader::open(&p).unwrap();
    let pairs = [
        ("C<RD>.*L", "C.*'floor'.*"),
        ("C.*'mred'.*", "C<R.>+[LO]"),
        ("C<T.>.*", "C.*<L'key'>"),
    ];
    for (a, b) in pairs {
        let specs = [
            spec("a", a, None),
            spec("b", b, None),
            spec("diff", &format!("({a})-({b})"), None),
            spec("inter", &format!("({a})&({b})"), None),
            spec("union", &format!("({a})|({b})"), None),
        ];
        let ev = run(&r, &specs, Normalise::Sum);
        let (la, lb) = (layer(&ev, "a"), layer(&ev, "b"));
        let (ld, li, lu) = (layer(&ev, "diff"), layer(&ev, "inter"), layer(&ev, "union"));
        let mut nonzero = 0;
        for i in 0..la.len() {
            for c in 0..3 {
                let (xa, xb) = (f64::from(la[i][c]), f64::from(lb[i][c]));
                let (xd, xi, xu) = (
                    f64::from(ld[i][c]),
                    f64::from(li[i][c]),
                    f64::from(lu[i][c]),
                );
                let scale = xa + xb;
                assert!(
                    close(xd, xa - xi, scale),
                    "{a} - {b} at {i}: {xd} vs {xa} - {xi}"
                );
                assert!(
                    close(xu, xa + xb - xi, scale),
                    "{a} | {b} at {i}: {xu} vs {xa} + {xb} - {xi}"
                );
                if xi > 0.0 && xd > 0.0 {
                    nonzero += 1;
                }
            }
        }
        assert!(nonzero > 0, "the pair {a}, {b} does not exercise overlap");
    }
}

#[test]
fn a_partition_sums_to_the_beauty() {
    let dir = TempDir::new("partition");
    let p = dir.path("r.plog");
    random_log(16, 12, 24, 3).write(&p);
    let r = LogReader::open(&p).unwrap();
    // Split by the first event after the camera (none, R, T, V) and by the terminator.
    let mut specs = Vec::new();
    for first in ["", "R", "T", "V"] {
        for term in ["L", "O", "B"] {
            let expr = if first.is_empty() {
                format!("C{term}")
            } else {
                format!("C{first}.*{term}")
            };
            specs.push(spec(
                &format!("p{}{term}", first.to_lowercase()),
                &expr,
                None,
            ));
        }
    }
    let ev = run(&r, &specs, Normalise::MeanPerSample);
    let mut share = 0.0;
    for l in &ev.layers {
        share += l.stats.energy_share;
    }
    assert!((share - 1.0).abs() < 1e-9, "{share}");
    for i in 0..ev.beauty.pixels.len() {
        for c in 0..3 {
            let sum: f64 = ev.layers.iter().map(|l| f64::from(l.pixels[i][c])).sum();
            let b = f64::from(ev.beauty.pixels[i][c]);
            assert!(close(sum, b, b), "pixel {i} channel {c}: {sum} vs {b}");
        }
    }
    let entries: u64 = ev.layers.iter().map(|l| l.stats.entries).sum();
    assert_eq!(entries, ev.entries);
}

#[test]
fn light_select_sums_over_lights_and_never_filters_o_or_b() {
    let dir = TempDir::new("lights");
    let p = dir.path("r.plog");
    random_log(12, 10, 24, 5).write(&p);
    let r = LogReader::open(&p).unwrap();
    // `C.*<L'…'>`-style expression: every path ends in a named light... except unnamed
    // lights, which no light select keeps; so take the expression over named lights.
    let all_l = "C.*<L['key' 'fill' 'rim']>";
    let specs = [
        spec("all", all_l, None),
        spec("key", all_l, Some(&["key"])),
        spec("fill", all_l, Some(&["fill"])),
        spec("rim", all_l, Some(&["rim"])),
        spec("ob", "C.*[OB]", None),
        spec("ob_key", "C.*[OB]", Some(&["key"])),
        spec("everything_key", "C.*", Some(&["key"])),
        spec("key_direct", "C.*L", Some(&["key"])),
    ];
    let ev = run(&r, &specs, Normalise::Sum);
    let all = layer(&ev, "all");
    let parts = [layer(&ev, "key"), layer(&ev, "fill"), layer(&ev, "rim")];
    for i in 0..all.len() {
        for c in 0..3 {
            let s: f64 = parts.iter().map(|l| f64::from(l[i][c])).sum();
            assert!(close(s, f64::from(all[i][c]), f64::from(all[i][c])), "{i}");
        }
    }
    assert_eq!(layer(&ev, "ob"), layer(&ev, "ob_key"));
    // C.* with a light select = key lights + every O/B path.
    let ek = layer(&ev, "everything_key");
    let (kd, ob) = (layer(&ev, "key_direct"), layer(&ev, "ob"));
    for i in 0..ek.len() {
        for c in 0..3 {
            let s = f64::from(kd[i][c]) + f64::from(ob[i][c]);
            assert!(close(f64::from(ek[i][c]), s, s), "{i}");
        }
    }
    assert!(ev.layers[1].stats.entries > 0 && ev.layers[4].stats.entries > 0);
}

#[test]
fn non_finite_entries_are_skipped_and_counted() {
    let dir = TempDir::new("nan");
    let p = dir.path("nan.plog");
    let mut t = TestLog::new(2, 1, 1);
    t.add(0, 0, "C<RD'a'><L'k'>", [1.0, 1.0, 1.0])
        .add(0, 0, "C<RG'a'><L'k'>", [f32::NAN, 0.0, 0.0])
        .add(0, 0, "C<RD'a'>B", [0.5, 0.5, 0.5])
        .add(1, 0, "C<RD'a'><L'k'>", [f32::INFINITY, 1.0, 1.0])
        .add(1, 0, "CB", [2.0, 2.0, 2.0]);
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = [
        spec("direct", "C<RD>L", None),
        spec("all", "C.*", None),
        spec("b", "C.*B", None),
    ];
    let ev = run(&r, &specs, Normalise::Sum);
    // The per-entry bit loop gives the same.
    let set = compile(&r, &specs);
    let opts = EvalOptions {
        normalise: Normalise::Sum,
        ..EvalOptions::default()
    };
    let table = NodeMatches::build(&set, r.trie());
    assert_eq!(table.inner_loop(), InnerLoop::Classes);
    for kind in [InnerLoop::Direct, InnerLoop::Bits] {
        let t = table.clone().with_loop(kind);
        assert_eq!(t.inner_loop(), kind);
        let ev2 = eval::evaluate_with(&r, &set, &t, &opts).unwrap();
        for (a, b) in ev.layers.iter().zip(&ev2.layers) {
            assert_eq!((&a.pixels, &a.stats), (&b.pixels, &b.stats), "{kind:?}");
        }
        assert_eq!(ev.nonfinite_skipped, ev2.nonfinite_skipped);
        assert_eq!(ev.beauty.pixels, ev2.beauty.pixels);
    }
    for l in ev.layers.iter().chain([&ev.beauty]) {
        assert!(
            l.pixels.iter().flatten().all(|v| v.is_finite()),
            "{} has a non-finite pixel",
            l.name
        );
    }
    assert_eq!(layer(&ev, "direct"), &[[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]);
    assert_eq!(layer(&ev, "all"), &[[1.5, 1.5, 1.5], [2.0, 2.0, 2.0]]);
    assert_eq!(ev.beauty.pixels, vec![[1.5, 1.5, 1.5], [2.0, 2.0, 2.0]]);
    assert_eq!(ev.nonfinite_skipped, 2);
    assert_eq!(ev.layers[0].stats.nonfinite_skipped, 1); // the inf on <RD>
    assert_eq!(ev.layers[0].stats.entries, 1);
    assert_eq!(ev.layers[1].stats.nonfinite_skipped, 2);
    assert_eq!(ev.layers[1].stats.entries, 3);
    assert_eq!(ev.layers[2].stats.nonfinite_skipped, 0);
    assert!(ev.beauty.stats.energy.is_finite());
}

#[test]
fn salvaged_log_evaluates_intact_blocks_and_reports_missing_pixels() {
    let dir = TempDir::new("salvage");
    let p = dir.path("full.plog");
    let t = random_log(8, 6, 4, 9);
    t.write(&p);
    let full = LogReader::open(&p).unwrap();
    let specs = [spec("all", "C.*", None)];
    let ev_full = run(&full, &specs, Normalise::Sum);
    // Cut the file in the middle of its last block: rows 0..=4 stay intact.
    let last = full.blocks().last().unwrap().clone();
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path("cut.plog");
    std::fs::write(&cut, &bytes[..(last.offset + last.len / 2) as usize]).unwrap();
    assert!(LogReader::open(&cut).is_err());
    let (r, report) = LogReader::open_salvage(&cut).unwrap();
    assert_eq!(report.intact_blocks, 5);
    let set = compile(&r, &specs);
    let refused = eval::evaluate(&r, &set, &EvalOptions::default());
    assert!(
        matches!(refused, Err(EvalError::Salvaged { .. })),
        "{refused:?}"
    );
    let msg = refused.unwrap_err().to_string();
    assert!(
        msg.contains("cut.plog") && msg.contains("--salvage"),
        "{msg}"
    );
    let salvaged = EvalOptions {
        allow_salvaged: true,
        normalise: Normalise::Sum,
        beauty_image: false,
        images: None,
    };
    let ev = eval::evaluate(&r, &set, &salvaged).unwrap();
    assert!(ev.salvaged);
    assert_eq!(ev.missing.count, 8);
    assert_eq!(ev.missing.ranges, vec![(40, 47)]);
    let n = 40;
    assert_eq!(ev.layers[0].pixels[..n], ev_full.layers[0].pixels[..n]);
    assert!(ev.layers[0].pixels[n..].iter().all(|p| *p == [0.0; 3]));
    // Without the beauty image its figures are still there.
    assert!(ev.beauty.pixels.is_empty());
    assert_eq!(ev.beauty.stats.energy, ev.layers[0].stats.energy);
    // A stale image from a pool: the lost pixels (no block clears them) are black too.
    let pool = ImagePool::new();
    pool.put(vec![[f32::NAN; 3]; ev.layers[0].pixels.len()]);
    let pooled = EvalOptions {
        images: Some(pool.clone()),
        ..salvaged
    };
    let again = eval::evaluate(&r, &set, &pooled).unwrap();
    assert!(pool.is_empty(), "the pooled image is used");
    assert_eq!(again.layers[0].pixels, ev.layers[0].pixels);
}

#[test]
fn explain_names_the_failing_event() {
    let dir = TempDir::new("explain");
    let p = dir.path("small.plog");
    small_log().write(&p);
    let r = LogReader::open(&p).unwrap();
    let set = compile(&r, &[spec("e", "C<RD>L", None)]);
    let ex = eval::explain_area(
        &r,
        &set,
        0,
        Some(PixelRect::pixel(0, 0)),
        None,
        Normalise::Sum,
    )
    .unwrap();
    assert_eq!(ex.pixels, 1);
    assert_eq!(ex.strings, 3);
    assert_eq!(ex.strings_matched, 1);
    let paths: Vec<&str> = ex.rows.iter().map(|r| r.path.as_str()).collect();
    // By energy: <RD'floor'><L'key'> (1.5,2.5,3.5), <RG'wall'> (4,0,0), the two-bounce one.
    assert_eq!(
        paths,
        [
            "C<RD'floor'><L'key'>",
            "C<RG'wall'><L'key'>",
            "C<RD'floor'><RD'wall'><L'fill'>"
        ]
    );
    assert!(ex.rows[0].matched);
    assert_eq!(ex.rows[0].rgb, [1.5, 2.5, 3.5]);
    let glossy = &ex.rows[1];
    assert!(!glossy.matched);
    assert_eq!(glossy.failed_at, Some(1));
    assert_eq!(glossy.failed_event.as_deref(), Some("<RG'wall'>"));
    assert_eq!(glossy.could_accept, vec!["<RD>".to_string()]);
    let two = &ex.rows[2];
    assert_eq!(two.failed_at, Some(2));
    assert_eq!(two.failed_event.as_deref(), Some("<RD'wall'>"));
    assert_eq!(two.could_accept, vec!["L".to_string()]);
    let total = luminance([1.5, 2.5, 3.5]) + luminance([4.0, 0.0, 0.0]) + luminance([0.25; 3]);
    assert!((ex.total_energy - total).abs() < 1e-12);
    assert!((ex.captured_energy - luminance([1.5, 2.5, 3.5])).abs() < 1e-12);

    // Light select: the key path matches the expression but not the select.
    let set = compile(&r, &[spec("e", "C<RD>L", Some(&["fill"]))]);
    let ex = eval::explain_area(
        &r,
        &set,
        0,
        Some(PixelRect::pixel(0, 0)),
        Some(1),
        Normalise::Sum,
    )
    .unwrap();
    assert_eq!(ex.rows.len(), 1);
    assert!(ex.rows[0].excluded_by_light_select);
    assert_eq!(ex.strings, 3);

    // A region outside the image names the log.
    let e = eval::explain_area(
        &r,
        &set,
        0,
        Some(PixelRect {
            x0: 0,
            y0: 0,
            x1: 9,
            y1: 1,
        }),
        None,
        Normalise::Sum,
    )
    .unwrap_err();
    assert!(e.to_string().contains("small.plog"), "{e}");
}

#[test]
fn explain_of_the_whole_image_matches_the_eval_layer() {
    let dir = TempDir::new("explain-all");
    let p = dir.path("r.plog");
    random_log(10, 8, 12, 21).write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = [spec("gi", "C<RD>(.+L|.*[OB])", None)];
    let ev = run(&r, &specs, Normalise::MeanPerSample);
    let set = compile(&r, &specs);
    let ex = eval::explain_area(&r, &set, 0, None, Some(5), Normalise::MeanPerSample).unwrap();
    assert_eq!(ex.rows.len(), 5);
    let rel = (ex.captured_energy - ev.layers[0].stats.energy).abs() / ev.layers[0].stats.energy;
    assert!(rel < 1e-6, "{rel}");
    let rel = (ex.total_energy - ev.beauty.stats.energy).abs() / ev.beauty.stats.energy;
    assert!(rel < 1e-6, "{rel}");
}

#[test]
fn strings_list_distinct_paths_with_totals() {
    let dir = TempDir::new("strings");
    let p = dir.path("small.plog");
    small_log().write(&p);
    let r = LogReader::open(&p).unwrap();
    let totals = eval::node_totals(&r, None, Normalise::Sum).unwrap();
    let rep = eval::strings(&r, &totals, None, StringSort::Energy, None);
    assert_eq!(rep.strings, 8);
    assert_eq!(rep.entries, 8);
    assert_eq!(rep.rows[0].path, "C<L'key'>");
    assert_eq!(rep.rows[0].rgb, [8.0, 8.0, 8.0]);
    let by_len = eval::strings(&r, &totals, None, StringSort::Length, Some(2));
    assert_eq!(by_len.rows.len(), 2);
    assert_eq!(by_len.rows[0].length, 2);
    assert!(by_len.rows.iter().all(|r| r.length == 2));
    let set = compile(&r, &[spec("d", "C<RD>L", None)]);
    let m = NodeMatches::build(&set, r.trie());
    let only = eval::strings(&r, &totals, Some((&m, 0)), StringSort::Count, None);
    assert_eq!(only.matched_strings, Some(2));
    let paths: Vec<&str> = only.rows.iter().map(|r| r.path.as_str()).collect();
    assert_eq!(paths.len(), 2);
    assert!(paths.contains(&"C<RD'floor'><L'key'>") && paths.contains(&"C<RD'wall'><L'fill'>"));
}

#[test]
fn node_matches_agree_with_whole_string_matching_beyond_64_expressions() {
    let dir = TempDir::new("nodes");
    let p = dir.path("r.plog");
    random_log(6, 5, 16, 13).write(&p);
    let r = LogReader::open(&p).unwrap();
    let bases = [
        "C<RD>L",
        "C.*B",
        "C<R.>+.*L",
        "C.*'floor'.*",
        "C.*<L'key'>",
        "C<T.>.*",
        "C<V.>.*[LO]",
        "C.*'mred'.*L",
        "^(C<RD>.*)",
        "(C.*L)-(C.*'wall'.*)",
    ];
    let mut specs = Vec::new();
    for i in 0..70 {
        let b = bases[i % bases.len()];
        let lights: Option<&[&str]> = if i % 3 == 0 { Some(&["fill"]) } else { None };
        specs.push(spec(&format!("e{i}"), b, lights));
    }
    let set = compile(&r, &specs);
    let m = NodeMatches::build(&set, r.trie());
    for n in 1..r.trie().len() {
        let s: EventString = r.trie().event_string(NodeId(n as u32));
        let want = set.matches(s.events());
        for (k, w) in want.iter().enumerate() {
            assert_eq!(
                m.matches(NodeId(n as u32), k),
                *w,
                "node {n} expression {k}"
            );
        }
    }
    // Evaluating all 70 at once equals evaluating each base alone, with and without the
    // class sums.
    let ev = run(&r, &specs, Normalise::Sum);
    // More than 64 classes: the per-class flag path (smaller sets use a register mask).
    assert!(
        m.inner_loop() == InnerLoop::Classes && m.class_count() > 64,
        "{}",
        m.class_count()
    );
    let plain = m.clone().with_loop(InnerLoop::Bits);
    assert_eq!(plain.inner_loop(), InnerLoop::Bits);
    let ev2 = eval::evaluate_with(&r, &set, &plain, &EvalOptions::default()).unwrap();
    let ev1 = eval::evaluate_with(&r, &set, &m, &EvalOptions::default()).unwrap();
    for (a, b) in ev1.layers.iter().zip(&ev2.layers) {
        assert_eq!(a.pixels, b.pixels, "{}", a.name);
        assert_eq!(a.stats, b.stats, "{}", a.name);
    }
    assert_eq!(ev1.beauty.pixels, ev2.beauty.pixels);
    for (i, b) in bases.iter().enumerate() {
        let lights: Option<&[&str]> = if i % 3 == 0 { Some(&["fill"]) } else { None };
        let alone = run(&r, &[spec("x", b, lights)], Normalise::Sum);
        assert_eq!(ev.layers[i].pixels, alone.layers[0].pixels, "{b}");
        if i + 60 < 70 {
            let l2: Option<&[&str]> = if (i + 60) % 3 == 0 {
                Some(&["fill"])
            } else {
                None
            };
            let alone2 = run(&r, &[spec("x", b, l2)], Normalise::Sum);
            assert_eq!(
                ev.layers[i + 60].pixels,
                alone2.layers[0].pixels,
                "{b} (word 2)"
            );
        }
    }
}

#[test]
fn exr_round_trip_keeps_channels_attributes_and_values() {
    let dir = TempDir::new("exr");
    let (w, h) = (5u32, 3u32);
    let a: Vec<[f32; 3]> = (0..15)
        .map(|i| [i as f32, 0.5 * i as f32, -1.0e-3 * i as f32])
        .collect();
    let b: Vec<[f32; 3]> = (0..15).map(|i| [1.0e6 + i as f32, 3.25, 0.0]).collect();
    let attrs = vec![
        (
            "pathlog.layer.diffuse.expr".to_string(),
            "C<RD'flöor'>L".to_string(),
        ),
        ("pathlog.log".to_string(), "/x/y.plog".to_string()),
    ];
    for compression in [
        Compression::None,
        Compression::Rle,
        Compression::Zip,
        Compression::Piz,
    ] {
        let p = dir.path(&format!("{compression:?}.exr"));
        image::write_exr(
            &p,
            w,
            h,
            &[
                Layer {
                    name: Some("diffuse"),
                    pixels: &a,
                },
                Layer {
                    name: None,
                    pixels: &b,
                },
            ],
            &attrs,
            &ExrOptions {
                half: false,
                compression,
            },
        )
        .unwrap();
        let back = image::read_exr(&p).unwrap();
        assert_eq!((back.width, back.height), (w, h));
        let names: Vec<&str> = back.channels.keys().map(|s| s.as_str()).collect();
        assert_eq!(
            names,
            ["B", "G", "R", "diffuse.B", "diffuse.G", "diffuse.R"]
        );
        for c in 0..3 {
            let ch = ["R", "G", "B"][c];
            let got = &back.channels[&format!("diffuse.{ch}")];
            assert_eq!(
                got,
                &a.iter().map(|p| p[c]).collect::<Vec<_>>(),
                "{compression:?}"
            );
            assert_eq!(
                &back.channels[ch],
                &b.iter().map(|p| p[c]).collect::<Vec<_>>()
            );
        }
        assert_eq!(
            back.attributes["pathlog.layer.diffuse.expr"],
            "C<RD'flöor'>L"
        );
        assert_eq!(back.attributes["pathlog.log"], "/x/y.plog");
        assert!(!back.half);
    }
    // Half: values round to f16; no temporary file is left behind.
    let p = dir.path("half.exr");
    image::write_exr(
        &p,
        w,
        h,
        &[Layer {
            name: Some("a"),
            pixels: &a,
        }],
        &[],
        &ExrOptions {
            half: true,
            compression: Compression::Piz,
        },
    )
    .unwrap();
    let back = image::read_exr(&p).unwrap();
    assert!(back.half);
    assert_eq!(back.channels["a.G"][3], 1.5);
    let left: Vec<_> = std::fs::read_dir(&dir.0)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn exr_writer_rejects_bad_input_naming_the_file() {
    let dir = TempDir::new("exr-bad");
    let p = dir.path("bad.exr");
    let px = vec![[0.0f32; 3]; 4];
    let opts = ExrOptions::default();
    let cases: Vec<(Vec<Layer<'_>>, &str)> = vec![
        (
            vec![Layer {
                name: Some("a.b"),
                pixels: &px,
            }],
            "a.b",
        ),
        (
            vec![Layer {
                name: Some("a"),
                pixels: &px[..3],
            }],
            "3 pixels",
        ),
        (
            vec![
                Layer {
                    name: None,
                    pixels: &px,
                },
                Layer {
                    name: None,
                    pixels: &px,
                },
            ],
            "more than one plain",
        ),
        (
            vec![
                Layer {
                    name: Some("x"),
                    pixels: &px,
                },
                Layer {
                    name: Some("x"),
                    pixels: &px,
                },
            ],
            "twice",
        ),
        (vec![], "no layers"),
    ];
    for (layers, want) in cases {
        let e = image::write_exr(&p, 2, 2, &layers, &[], &opts)
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.exr") && e.contains(want), "{e}");
    }
    let e = image::write_exr(
        &dir.path("no/such/dir.exr"),
        2,
        2,
        &[Layer {
            name: None,
            pixels: &px,
        }],
        &[],
        &opts,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("dir.exr"), "{e}");
    assert!(!p.exists());
}

#[test]
fn names_defaults_and_lpe_files() {
    assert_eq!(split_name("C<RD>L=direct"), ("C<RD>L", Some("direct")));
    assert_eq!(split_name("C<RD'a=b'>L"), ("C<RD'a=b'>L", None));
    assert_eq!(split_name("C<RD'a=b'>L=x"), ("C<RD'a=b'>L", Some("x")));
    let mut l = ExprList::new();
    l.add_expr_arg("C<RD>L", Dialect::VRay, None).unwrap();
    l.add_expr_arg("C.*B=bg", Dialect::VRay, None).unwrap();
    l.add_expr_arg("C.*L", Dialect::VRay, None).unwrap();
    l.add_preset_arg("gi", None).unwrap();
    l.add_preset_arg("indirect_object:floor", None).unwrap();
    l.add_preset_arg("gi=gi2", None).unwrap();
    let names: Vec<&str> = l.items.iter().map(|x| x.name.as_str()).collect();
    assert_eq!(
        names,
        ["lpe1", "bg", "lpe2", "gi", "indirect_object_floor", "gi2"]
    );
    assert!(
        l.add_preset_arg("gi", None)
            .unwrap_err()
            .to_string()
            .contains("twice")
    );
    for bad in ["a.b", "1x", "beauty", "x y", ""] {
        assert!(
            l.add_expr_arg(&format!("C.*L={bad}"), Dialect::VRay, None)
                .is_err(),
            "{bad}"
        );
    }
    let file = LpeFile::parse(
        "[[lpe]]\npreset = \"gi\"\nname = \"g\"\n[[lpe]]\nexpr = \"C<RD>L\"\nlights = [\"key\"]\n\
         [[lpe]]\nname = \"o\"\nexpr = \"C'a''b'L\"\ndialect = \"osl\"\n",
        "f.toml",
        false,
    )
    .unwrap();
    let mut l = ExprList::new();
    l.add_file(&file, "f.toml", Dialect::VRay, &Some(vec!["fill".into()]))
        .unwrap();
    assert_eq!(l.items[0].lights, Some(vec!["fill".to_string()]));
    assert_eq!(l.items[1].name, "lpe1");
    assert_eq!(l.items[1].lights, Some(vec!["key".to_string()]));
    assert_eq!(l.items[2].dialect, Dialect::Osl);
    let (specs, _) = l.parse().unwrap();
    assert_eq!(specs.len(), 3);
    for (text, want) in [
        ("[[lpe]]\nname = \"x\"\n", "needs `expr"),
        ("[[lpe]]\nexpr = \"CL\"\npreset = \"gi\"\n", "not both"),
        ("[[lpe]]\nexpr = \"CL\"\ncolour = 1\n", "colour"),
        ("", "no [[lpe]]"),
    ] {
        let e = LpeFile::parse(text, "f.toml", false)
            .and_then(|f| ExprList::new().add_file(&f, "f.toml", Dialect::VRay, &None))
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.toml") && e.contains(want), "{e}");
    }
    let json = LpeFile::parse(r#"{"lpe": [{"preset": "gi"}]}"#, "f.json", true).unwrap();
    assert_eq!(json.lpe.len(), 1);
    // A malformed expression of a file names the file and the entry; one of the command
    // line does not.
    let file = LpeFile::parse(
        "[[lpe]]\nexpr = \"C<RD>L\"\n[[lpe]]\nname = \"b\"\nexpr = \"C<RD>(L\"\n",
        "f.toml",
        false,
    )
    .unwrap();
    let mut l = ExprList::new();
    l.add_expr_arg("C(L=a", Dialect::VRay, None).unwrap();
    let e = l.parse().unwrap_err().to_string();
    assert!(e.starts_with("expression `a`: malformed"), "{e}");
    let mut l = ExprList::new();
    l.add_file(&file, "f.toml", Dialect::VRay, &None).unwrap();
    let e = l.parse().unwrap_err().to_string();
    assert!(
        e.starts_with("f.toml: entry 2 ([[lpe]] number 2): expression `b`: malformed"),
        "{e}"
    );
    // Blank light names are dropped, as `--lights` drops them: none left is every light,
    // whatever the command line's default.
    let file = LpeFile::parse(
        "[[lpe]]\nexpr = \"C.*L\"\nlights = [\"\", \" \"]\n\
         [[lpe]]\nexpr = \"C.*L\"\nlights = [\" key \", \"\"]\n",
        "f.toml",
        false,
    )
    .unwrap();
    let mut l = ExprList::new();
    l.add_file(&file, "f.toml", Dialect::VRay, &Some(vec!["fill".into()]))
        .unwrap();
    assert_eq!(l.items[0].lights, Some(vec![]));
    assert_eq!(l.items[1].lights, Some(vec!["key".to_string()]));
}

#[test]
fn compile_warnings_name_missing_labels() {
    let dir = TempDir::new("warn");
    let p = dir.path("small.plog");
    small_log().write(&p);
    let r = LogReader::open(&p).unwrap();
    let prepared = eval::compile_for(
        &[
            spec("x", "C.*'flor'.*L", None),
            spec("y", "C.*L", Some(&["kye"])),
        ],
        r.alphabet(),
        "small.plog",
    )
    .unwrap();
    let all: String = prepared
        .warnings
        .iter()
        .map(|w| w.to_string() + "\n")
        .collect();
    assert!(all.contains("flor") && all.contains("floor"), "{all}");
    assert!(all.contains("kye") && all.contains("key"), "{all}");
}

#[test]
fn a_log_without_contributions_evaluates_to_black() {
    let dir = TempDir::new("empty");
    let p = dir.path("empty.plog");
    let mut t = TestLog::new(3, 2, 0);
    // Labels only: no contribution, no samples; every pixel is missing.
    EventString::parse("C<RD'floor'><L'key'>", &mut t.alphabet).unwrap();
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let ev = run(&r, &[spec("d", "C<RD>L", None)], Normalise::MeanPerSample);
    assert!(ev.layers[0].pixels.iter().all(|p| *p == [0.0; 3]));
    assert_eq!(ev.layers[0].stats.energy_share, 0.0);
    assert_eq!(ev.missing.count, 6);
    let ex = eval::explain_area(
        &r,
        &compile(&r, &[spec("d", "C<RD>L", None)]),
        0,
        None,
        None,
        Normalise::Sum,
    )
    .unwrap();
    assert_eq!((ex.strings, ex.total_energy), (0, 0.0));
}

/// An independent reference: every pixel read with `LogReader::pixel`, every entry's whole
/// string matched with `LpeSet::matches`, summed in f64 in entry order.
#[test]
fn eval_equals_a_naive_per_entry_reference() {
    let dir = TempDir::new("naive");
    let p = dir.path("r.plog");
    let mut t = random_log(9, 7, 14, 17);
    t.spp = 3;
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    let specs = [
        spec("gi", "C<RD>(.+L|.*[OB])", None),
        spec("glossy_key", "C<RG>.*L", Some(&["key"])),
        spec("not_direct", "^(C<R.>L)", None),
        spec(
            "floor_or_bg",
            "(C.*'floor'.*)|(C.*B)",
            Some(&["rim", "fill"]),
        ),
        spec("volume", "C.*V.*", None),
    ];
    let set = compile(&r, &specs);
    let ev = run(&r, &specs, Normalise::MeanPerSample);
    let (w, h) = (9u32, 7u32);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            let px = r.pixel(x, y).unwrap().expect("every pixel is rendered");
            let mut want = vec![[0.0f64; 3]; specs.len()];
            let mut beauty = [0.0f64; 3];
            for e in &px.entries {
                let s = r.trie().event_string(NodeId(e.node));
                let m = set.matches(s.events());
                for c in 0..3 {
                    beauty[c] += f64::from(e.rgb[c]);
                }
                for (k, hit) in m.iter().enumerate() {
                    if *hit {
                        for c in 0..3 {
                            want[k][c] += f64::from(e.rgb[c]);
                        }
                    }
                }
            }
            let n = f64::from(px.samples);
            for (k, l) in ev.layers.iter().enumerate() {
                for c in 0..3 {
                    let v = (want[k][c] / n) as f32;
                    let got = l.pixels[i][c];
                    assert!(
                        (got - v).abs() <= 1e-6 * v.abs(),
                        "{} at ({x}, {y}) channel {c}: {got} vs {v}",
                        l.name
                    );
                }
            }
            for c in 0..3 {
                let v = (beauty[c] / n) as f32;
                assert!((ev.beauty.pixels[i][c] - v).abs() <= 1e-6 * v.abs());
            }
        }
    }
}

/// More than 65,536 trie nodes: 4-byte node ids in the blocks, multi-byte label ids in the
/// DFA encoding.
#[test]
fn wide_node_ids_evaluate_like_narrow_ones() {
    use pathlog::event::{Event, EventType, LightId, ObjectId, Scatter};
    let dir = TempDir::new("wide");
    let p = dir.path("wide.plog");
    let mut t = TestLog::new(4, 2, 1);
    let key = LightId(t.alphabet.lights.intern("key"));
    let n_objects = 34_000u32;
    for i in 0..n_objects {
        t.alphabet.objects.intern(&format!("o{i}"));
    }
    for i in 0..n_objects {
        let mut e = Event::new(
            EventType::Reflect,
            if i % 3 == 0 {
                Scatter::Glossy
            } else {
                Scatter::Diffuse
            },
        );
        e.object = Some(ObjectId(i));
        let path = vec![Event::camera(), e, Event::light(Some(key))];
        let v = ((i % 16) + 1) as f32 / 16.0;
        t.contribs.push(eval_support::Contrib {
            x: i % 4,
            y: (i / 4) % 2,
            path,
            rgb: [v, v, v],
        });
    }
    t.write(&p);
    let r = LogReader::open(&p).unwrap();
    assert!(r.trie().len() > 65_536, "{}", r.trie().len());
    assert_eq!(r.block_headers()[0].node_width, 4);
    let ev = run(
        &r,
        &[spec("d", "C<RD>L", None), spec("one", "C.'o777'L", None)],
        Normalise::Sum,
    );
    let mut want = [[0.0f64; 3]; 8];
    let mut one = [0.0f64; 3];
    for c in &t.contribs {
        let i = (c.y * 4 + c.x) as usize;
        if c.path[1].scatter == Scatter::Diffuse {
            for k in 0..3 {
                want[i][k] += f64::from(c.rgb[k]);
            }
        }
        if c.path[1].object == Some(ObjectId(777)) {
            one = c.rgb.map(f64::from);
        }
    }
    for i in 0..8 {
        assert_eq!(
            ev.layers[0].pixels[i],
            want[i].map(|v| v as f32),
            "pixel {i}"
        );
    }
    let o = 777u32;
    let at = (o % 4 + 4 * ((o / 4) % 2)) as usize;
    assert_eq!(ev.layers[1].pixels[at], one.map(|v| v as f32));
    assert_eq!(ev.layers[1].stats.paths_matched, 1);
}
