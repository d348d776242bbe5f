//! Fuzzing parse + compile with proptest (run in CI): arbitrary strings over the LPE
//! alphabet and beyond must give `Ok` or a `ParseError` whose span lies inside the input —
//! never a panic, a hang or a stack overflow — and whatever parses must compile (or fail
//! with a typed error) and match without panicking.

use pathlog::event::{Alphabet, EventString};
use pathlog::lpe::parse::parse;
use pathlog::lpe::{CompileOptions, Dialect, LpeSet, LpeSpec};
use proptest::prelude::*;

fn alphabet_and_paths() -> (Alphabet, Vec<EventString>) {
    let mut a = Alphabet::new();
    let paths = [
        "C<RD'floor''mwhite'><L'key'>",
        "C<RG'mirror''mchrome'><TS'glass''mglass'><RD'1''m1'>B",
        "C<TD'skin''mskin''mcoat'><TD'skin''mskin'><L'fill'>",
        "C<VD><VG'fog'><O'lamp''memit'>",
        "CB",
        "C<L'key'>",
    ];
    let ps = paths
        .iter()
        .map(|p| EventString::parse(p, &mut a).expect("fixture path parses"))
        .collect();
    (a, ps)
}

/// Strings made mostly of LPE symbols, so that many of them parse.
fn lpe_like() -> impl Strategy<Value = String> {
    let pieces = prop::sample::select(vec![
        "C",
        "R",
        "T",
        "V",
        "L",
        "O",
        "B",
        "D",
        "G",
        "S",
        "s",
        ".",
        "<",
        ">",
        "[",
        "]",
        "[^",
        "(",
        ")",
        "|",
        "&",
        "-",
        "^",
        "*",
        "+",
        "?",
        "{2}",
        "{1,3}",
        "{2,}",
        "{",
        "}",
        ",",
        "'1'",
        "'m1'",
        "'floor'",
        "'key'",
        "'mwhite'",
        "o'mirror'",
        "m'glass'",
        "'",
        " ",
        "x",
        "9",
        "<RD>",
        "<R[GS]>",
        "<L'key'>",
        ".*",
        ".+",
    ]);
    prop::collection::vec(pieces, 0..24).prop_map(|v| v.concat())
}

fn check(text: &str, a: &Alphabet, paths: &[EventString]) {
    for dialect in [Dialect::VRay, Dialect::Osl] {
        match parse(text, dialect) {
            Err(e) => {
                let n = text.chars().count();
                assert!(
                    e.start <= e.end && e.end <= n.max(1) + 1,
                    "span {e:?} outside {text:?}"
                );
                assert!(!e.message.is_empty());
                let _ = e.to_string();
            }
            Ok(p) => {
                let spec = LpeSpec {
                    name: "fuzz".into(),
                    expr: p.expr,
                    lights: None,
                };
                if let Ok(c) = LpeSet::compile(&[spec], a, &CompileOptions::default()) {
                    for path in paths {
                        let _ = c.set.matches(path.events());
                    }
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 10_000, ..ProptestConfig::default() })]

    #[test]
    fn lpe_like_strings_never_panic(text in lpe_like()) {
        let (a, paths) = alphabet_and_paths();
        check(&text, &a, &paths);
    }

    #[test]
    fn arbitrary_strings_never_panic(text in "\\PC{0,40}") {
        let (a, paths) = alphabet_and_paths();
        check(&text, &a, &paths);
    }

    #[test]
    fn arbitrary_paths_never_panic(text in "[C<>RTVLOBDGSs'a-z ]{0,30}") {
        let mut a = Alphabet::new();
        if let Err(e) = EventString::parse(&text, &mut a) {
            prop_assert!(e.start <= e.end);
        }
    }
}
