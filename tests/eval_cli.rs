//! `pathlog eval`, `explain` and `strings` run as a user would, on hand-made logs.

mod eval_support;

use std::path::Path;
use std::process::{Command, Output};

use eval_support::{TempDir, TestLog, random_log};
use pathlog::image::read_exr;

fn pathlog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pathlog"))
        .args(args)
        .output()
        .expect("the pathlog binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `strings LOG --lpe 'C.*L' --lights LIGHTS --json`: its output.
fn strings_with_lights(log: &Path, lights: &str) -> std::process::Output {
    pathlog(&[
        "strings",
        s(log),
        "--lpe",
        "C.*L",
        "--lights",
        lights,
        "--json",
    ])
}

/// `eval --json LOG --preset gi --salvage --out OUT`: its output.
fn eval_salvage_json(log: &Path, out: &Path) -> std::process::Output {
    pathlog(&[
        "eval",
        "--json",
        s(log),
        "--preset",
        "gi",
        "--salvage",
        "--out",
        s(out),
    ])
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// 2 × 1 pixels, one sample each; labels floor, wall, lights key, fill.
fn tiny_log(path: &Path) {
    let mut t = TestLog::new(2, 1, 1);
    t.add(0, 0, "C<RD'floor'><L'key'>", [1.0, 2.0, 3.0])
        .add(0, 0, "C<RG'wall'><L'fill'>", [4.0, 0.0, 0.0])
        .add(1, 0, "C<RD'wall'>B", [0.5, 0.5, 0.5])
        .add(1, 0, "C<RD'floor'><L'fill'>", [0.25, 0.25, 0.25]);
    t.write(path);
}

#[test]
fn eval_writes_layers_attributes_and_values() {
    let dir = TempDir::new("cli-eval");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let out = dir.path("tiny.exr");
    let o = pathlog(&[
        "eval",
        s(&log),
        "--lpe",
        "C<RD>L=direct",
        "--lpe",
        "C.*B",
        "--preset",
        "gi",
        "--lpe",
        "C.*L=key",
        "--lights",
        "key",
        "--beauty",
        "--compression",
        "zip",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("wrote") && text.contains("tiny.exr"),
        "{text}"
    );
    for name in ["direct", "lpe1", "gi", "key"] {
        assert!(text.contains(name), "{text}");
    }
    let img = read_exr(&out).unwrap();
    assert_eq!((img.width, img.height), (2, 1));
    let names: Vec<&str> = img.channels.keys().map(|s| s.as_str()).collect();
    assert_eq!(
        names,
        [
            "beauty.B", "beauty.G", "beauty.R", "direct.B", "direct.G", "direct.R", "gi.B", "gi.G",
            "gi.R", "key.B", "key.G", "key.R", "lpe1.B", "lpe1.G", "lpe1.R"
        ]
    );
    // --lights key applies to every expression: the fill path of pixel 1 is left out,
    // its B path is never filtered.
    assert_eq!(img.channels["direct.R"], [1.0, 0.0]);
    assert_eq!(img.channels["direct.B"], [3.0, 0.0]);
    assert_eq!(img.channels["lpe1.G"], [0.0, 0.5]);
    assert_eq!(img.channels["key.R"], [1.0, 0.0]);
    assert_eq!(img.channels["beauty.R"], [5.0, 0.75]);
    assert_eq!(img.channels["gi.R"], [0.0, 0.5]);
    let a = &img.attributes;
    assert_eq!(a["pathlog.layer.direct.expr"], "C<RD>L");
    assert_eq!(a["pathlog.layer.key.lights"], "key");
    assert_eq!(a["pathlog.layer.gi.lights"], "key");
    assert_eq!(a["pathlog.layer.gi.source"], "preset gi");
    assert_eq!(a["pathlog.layer.gi.expr"], "C<RD>(.+L|.*[OB])");
    // Command-line order: --preset gi came before the last --lpe.
    assert_eq!(a["pathlog.layers"], "direct,lpe1,gi,key,beauty");
    assert_eq!(a["pathlog.log"], s(&log));
}

#[test]
fn eval_json_reports_every_expression() {
    let dir = TempDir::new("cli-json");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let out = dir.path("t.exr");
    let o = pathlog(&[
        "eval",
        "--json",
        s(&log),
        "--lpe",
        "C<RD>L=direct",
        "--lpe",
        "C.*'flor'.*L=typo",
        "--half",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["ok"], 1);
    assert_eq!(v["failed"], 0);
    let l = &v["logs"][0];
    assert_eq!(l["ok"], true);
    assert_eq!(l["width"], 2);
    assert_eq!(l["entries"], 4);
    let d = &l["layers"][0];
    assert_eq!(d["name"], "direct");
    assert_eq!(d["expression"], "C<RD>L");
    assert_eq!(d["paths_matched"], 2);
    assert_eq!(d["entries"], 2);
    assert_eq!(d["nonfinite_skipped"], 0);
    let share = d["energy_share"].as_f64().unwrap();
    assert!(share > 0.0 && share < 1.0);
    assert_eq!(l["layers"][1]["entries"], 0);
    let warnings = l["warnings"].as_array().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().starts_with("expression `typo`: ")
                && w.as_str().unwrap().contains("flor")),
        "{warnings:?}"
    );
    assert!(read_exr(&out).unwrap().half);
}

#[test]
fn explain_and_strings_warnings_name_the_expression_by_its_text() {
    let dir = TempDir::new("cli-one-warning");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    for cmd in ["explain", "strings"] {
        let o = pathlog(&[cmd, s(&log), "--lpe", "C<RD'flor'>L"]);
        assert!(o.status.success(), "{cmd}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("warning: expression `C<RD'flor'>L`: column 5: label `flor`"),
            "{cmd}: {}",
            stderr(&o)
        );
    }
}

#[test]
fn layers_follow_the_command_line_order() {
    let dir = TempDir::new("cli-layer-order");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let file = dir.path("aovs.toml");
    std::fs::write(
        &file,
        "[[lpe]]\nname = \"f1\"\nexpr = \"C<RD>L\"\n[[lpe]]\npreset = \"gi\"\nname = \"f2\"\n",
    )
    .unwrap();
    let out = dir.path("o.exr");
    let o = pathlog(&[
        "eval",
        "--json",
        s(&log),
        "--lpe-file",
        s(&file),
        "--lpe",
        "C.*B=bg",
        "--preset",
        "lighting",
        "--lpe",
        "C.*L",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    let names: Vec<&str> = v["logs"][0]["layers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["name"].as_str().unwrap())
        .collect();
    let expected = ["f1", "f2", "bg", "lighting", "lpe1"];
    assert_eq!(names, expected);
    let img = read_exr(&out).unwrap();
    assert_eq!(img.attributes["pathlog.layers"], expected.join(","));
    // The text report lists them in the same order.
    let o = pathlog(&[
        "eval",
        s(&log),
        "--preset",
        "lighting",
        "--lpe",
        "C.*B=bg",
        "--out",
        s(&out),
    ]);
    let text = stdout(&o);
    let (d, b) = (text.find("  lighting").unwrap(), text.find("  bg").unwrap());
    assert!(d < b, "{text}");
}

#[test]
fn bad_input_exits_2() {
    let dir = TempDir::new("cli-bad");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let out = dir.path("x.exr");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--lpe", "C<RD"], "column"),
        (vec!["--lpe", "C<RD>L=bad.name"], "bad.name"),
        (vec!["--lpe", "C<RD>L=beauty"], "reserved"),
        (vec!["--preset", "gl"], "`gi`"),
        (vec!["--lpe", "CL=a", "--lpe", "CB=a"], "twice"),
        (vec![], "no expressions"),
    ];
    for (args, want) in cases {
        let mut all = vec!["eval", s(&log), "--out", s(&out)];
        all.extend(args.iter());
        let o = pathlog(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
    }
    // --out with two logs, and neither --out nor --out-dir.
    let o = pathlog(&["eval", s(&log), s(&log), "--preset", "gi", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--out-dir"), "{}", stderr(&o));
    let o = pathlog(&["eval", s(&log), "--preset", "gi"]);
    assert_eq!(o.status.code(), Some(2));
    // A malformed LPE file names itself.
    let f = dir.path("bad.toml");
    std::fs::write(&f, "[[lpe]]\nname = \"x\"\n").unwrap();
    let o = pathlog(&["eval", s(&log), "--lpe-file", s(&f), "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("bad.toml"), "{}", stderr(&o));
    assert!(!out.exists());
    // explain: malformed pixel, pixel outside the image.
    let o = pathlog(&["explain", s(&log), "--lpe", "CL", "--pixel", "1,x"]);
    assert_eq!(o.status.code(), Some(2));
    let o = pathlog(&["explain", s(&log), "--lpe", "CL", "--pixel", "5,0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("tiny.plog"), "{}", stderr(&o));
}

#[test]
fn batch_with_a_broken_log_writes_the_others_and_exits_1() {
    let dir = TempDir::new("cli-batch");
    let a = dir.path("a.plog");
    let b = dir.path("b.plog");
    let broken = dir.path("broken.plog");
    tiny_log(&a);
    random_log(4, 3, 5, 1).write(&b);
    std::fs::write(&broken, b"not a log at all").unwrap();
    let lpes = dir.path("aovs.toml");
    std::fs::write(
        &lpes,
        "[[lpe]]\npreset = \"gi\"\n[[lpe]]\nname = \"direct\"\nexpr = \"C<RD>L\"\n",
    )
    .unwrap();
    let outdir = dir.path("exr");
    let o = pathlog(&[
        "eval",
        s(&a),
        s(&broken),
        s(&b),
        "--lpe-file",
        s(&lpes),
        "--out-dir",
        s(&outdir),
        "--jobs",
        "2",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("broken.plog"), "{err}");
    assert!(err.contains("1 of 3 logs failed"), "{err}");
    for name in ["a.exr", "b.exr"] {
        let img = read_exr(&outdir.join(name)).unwrap();
        assert!(img.channels.contains_key("gi.R") && img.channels.contains_key("direct.R"));
    }
    assert!(!outdir.join("broken.exr").exists());
    // The same batch as JSON: one entry per log, the broken one with its error.
    let o = pathlog(&[
        "eval",
        "--json",
        s(&a),
        s(&broken),
        "--preset",
        "gi",
        "--out-dir",
        s(&outdir),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["failed"], 1);
    assert_eq!(v["logs"][1]["ok"], false);
    assert!(
        v["logs"][1]["error"]
            .as_str()
            .unwrap()
            .contains("broken.plog")
    );
}

#[test]
fn salvage_needs_the_flag_and_reports_missing_pixels() {
    let dir = TempDir::new("cli-salvage");
    let full = dir.path("full.plog");
    random_log(6, 4, 3, 2).write(&full);
    let bytes = std::fs::read(&full).unwrap();
    let r = pathlog::log::LogReader::open(&full).unwrap();
    let last = r.blocks().last().unwrap().clone();
    let cut = dir.path("cut.plog");
    std::fs::write(&cut, &bytes[..(last.offset + 70) as usize]).unwrap();
    let out = dir.path("cut.exr");
    let o = pathlog(&["eval", s(&cut), "--preset", "gi", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--salvage"), "{}", stderr(&o));
    let o = eval_salvage_json(&cut, &out);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    let l = &v["logs"][0];
    assert_eq!(l["salvaged"], true);
    assert_eq!(l["missing_pixels"]["count"], 6);
    assert_eq!(
        l["missing_pixels"]["ranges"][0],
        serde_json::json!([18, 23])
    );
    let img = read_exr(&out).unwrap();
    assert!(img.attributes["pathlog.missing_pixels"].starts_with("6 18-23"));
}

#[test]
fn explain_json_and_text_name_the_failing_event() {
    let dir = TempDir::new("cli-explain");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let o = pathlog(&[
        "explain",
        s(&log),
        "--lpe",
        "C<RD>L",
        "--pixel",
        "0,0",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["strings"], 2);
    assert_eq!(v["strings_matched"], 1);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows[0]["path"], "C<RD'floor'><L'key'>");
    assert_eq!(rows[0]["matched"], true);
    assert_eq!(rows[1]["path"], "C<RG'wall'><L'fill'>");
    assert_eq!(rows[1]["failed_at"], 1);
    assert_eq!(rows[1]["failed_event"], "<RG'wall'>");
    assert_eq!(rows[1]["could_accept"], serde_json::json!(["<RD>"]));
    let o = pathlog(&["explain", s(&log), "--lpe", "C<RD>L", "--region", "0,0,2,1"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let t = stdout(&o);
    assert!(t.contains("fails at event 2 `<RG'wall'>`"), "{t}");
    assert!(t.contains("2 of 4 strings matched"), "{t}");
    // Whole image, with light select.
    let o = pathlog(&[
        "explain",
        s(&log),
        "--lpe",
        "C<RD>L",
        "--lights",
        "key",
        "--top",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let t = stdout(&o);
    assert!(
        t.contains("1 of 4 strings matched") && t.contains("3 more strings"),
        "{t}"
    );
}

#[test]
fn strings_lists_sorts_and_filters() {
    let dir = TempDir::new("cli-strings");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let o = pathlog(&["strings", s(&log), "--json", "--sort", "energy"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["strings"], 4);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[0]["path"], "C<RD'floor'><L'key'>");
    assert_eq!(rows[0]["entries"], 1);
    let o = strings_with_lights(&log, "fill");
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["matched_strings"], 2);
    let o = pathlog(&["strings", s(&log), "--top", "1", "--sort", "length"]);
    let t = stdout(&o);
    assert!(t.contains("C<RD'wall'>B") || t.contains("<L'"), "{t}");
    assert!(t.contains("4 distinct strings"), "{t}");
}

#[test]
fn an_empty_light_select_means_every_light() {
    let dir = TempDir::new("cli-empty-lights");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    for empty in ["", ","] {
        let out = dir.path("all.exr");
        let o = pathlog(&[
            "eval",
            s(&log),
            "--lpe",
            "C.*L=all",
            "--lights",
            empty,
            "--out",
            s(&out),
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        assert!(!stderr(&o).contains("no light named"), "{}", stderr(&o));
        let img = read_exr(&out).unwrap();
        assert_eq!(img.channels["all.R"], [5.0, 0.25], "--lights {empty:?}");
        assert_eq!(img.attributes["pathlog.layer.all.lights"], "*");
        let o = strings_with_lights(&log, empty);
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
        assert_eq!(v["matched_strings"], 3, "--lights {empty:?}");
    }
    // A trailing comma adds no name.
    let o = strings_with_lights(&log, "fill,");
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["matched_strings"], 2);
    // Spaces around names are not part of them: `key, fill` is both lights.
    let o = strings_with_lights(&log, "key, fill ");
    assert!(!stderr(&o).contains("no light named"), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["matched_strings"], 3);
}

#[test]
fn eval_refuses_to_write_over_a_log_or_its_index() {
    let dir = TempDir::new("cli-overwrite");
    let log = dir.path("victim.plog");
    tiny_log(&log);
    let before = std::fs::read(&log).unwrap();
    let index = dir.path("victim.plog.pidx");
    std::fs::write(&index, b"not really an index").unwrap();
    // The same file under another spelling is still the same file.
    let sub = dir.path("sub");
    std::fs::create_dir_all(&sub).unwrap();
    let other_spelling = sub.join("..").join("victim.plog");
    for out in [&log, &other_spelling, &index] {
        let o = pathlog(&["eval", s(&log), "--lpe", "C.*L", "--out", s(out)]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(s(out)) && e.contains(s(&log)), "{e}");
    }
    // --out-dir D with a log D/X.exr.
    let odd = dir.path("odd.exr");
    tiny_log(&odd);
    let odd_before = std::fs::read(&odd).unwrap();
    let o = pathlog(&[
        "eval",
        s(&log),
        s(&odd),
        "--lpe",
        "C.*L",
        "--out-dir",
        s(&dir.path(".")),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("odd.exr"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&log).unwrap(), before);
    assert_eq!(std::fs::read(&odd).unwrap(), odd_before);
    assert_eq!(std::fs::read(&index).unwrap(), b"not really an index");
    // The LPE file read.
    let lpes = dir.path("aovs.toml");
    std::fs::write(&lpes, "[[lpe]]\nname = \"all\"\nexpr = \"C.*L\"\n").unwrap();
    let o = pathlog(&["eval", s(&log), "--lpe-file", s(&lpes), "--out", s(&lpes)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("would overwrite the LPE file"),
        "{}",
        stderr(&o)
    );
    assert!(std::fs::read_to_string(&lpes).unwrap().contains("[[lpe]]"));
    // A render's beauty image (it has `pathlog.scene`), as `--out-dir .` next to the log
    // names it; an image eval wrote is replaced as before.
    let beauty = dir.path("victim.exr");
    let px = vec![[0.5f32; 3]; 2];
    let layer = pathlog::image::Layer {
        name: None,
        pixels: &px,
    };
    let scene = [("pathlog.scene".to_string(), "cbox.xml".to_string())];
    let opts = pathlog::image::ExrOptions::default();
    pathlog::image::write_exr(&beauty, 2, 1, &[layer], &scene, &opts).unwrap();
    let beauty_before = std::fs::read(&beauty).unwrap();
    for args in [["--out", s(&beauty)], ["--out-dir", s(&dir.path("."))]] {
        let o = pathlog(&["eval", s(&log), "--lpe", "C.*L", args[0], args[1]]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("beauty image `pathlog render` wrote for cbox.xml"),
            "{e}"
        );
    }
    assert_eq!(std::fs::read(&beauty).unwrap(), beauty_before);
    let mine = dir.path("mine.exr");
    for _ in 0..2 {
        let o = pathlog(&["eval", s(&log), "--lpe", "C.*L", "--out", s(&mine)]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    }
}

/// Every string `strings` prints, used as an expression, matches exactly that string: light
/// names and object labels beginning with `m` included.
#[test]
fn printed_strings_read_back_as_themselves() {
    let dir = TempDir::new("cli-m-names");
    let log = dir.path("m.plog");
    let mut t = TestLog::new(2, 1, 1);
    t.add(0, 0, "C<RD o'mfloor''mwhite'><L'moon'>", [1.0, 0.0, 0.0])
        .add(0, 0, "C<RD'wall'><L'm'>", [0.5, 0.0, 0.0])
        .add(1, 0, "C<RG o'mfloor'><Lo'mkey'>", [0.25, 0.0, 0.0])
        .add(1, 0, "C<RD'wall''mmoon'><L'key'>", [0.125, 0.0, 0.0])
        .add(1, 0, "C<RD o'moon'>B", [0.0625, 0.0, 0.0]);
    t.write(&log);
    let o = pathlog(&["strings", s(&log), "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    let paths: Vec<String> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["path"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(paths.len(), 5, "{paths:?}");
    assert!(paths.iter().any(|p| p.contains("<L'moon'>")), "{paths:?}");
    for p in &paths {
        let o = pathlog(&["strings", s(&log), "--lpe", p, "--json"]);
        assert_eq!(o.status.code(), Some(0), "{p}: {}", stderr(&o));
        assert!(!stderr(&o).contains("warning"), "{p}: {}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
        let matched: Vec<&str> = v["rows"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["matched"].as_bool() != Some(false))
            .map(|r| r["path"].as_str().unwrap())
            .collect();
        assert_eq!(v["matched_strings"], 1, "{p}: {matched:?}");
        // The printed path reads back as the same path.
        let args: Vec<&str> = std::iter::once("check")
            .chain(std::iter::once(p.as_str()))
            .chain(paths.iter().map(|q| q.as_str()))
            .collect();
        let o = pathlog(&args);
        assert_eq!(o.status.code(), Some(0), "{p}: {}", stderr(&o));
        let want: String = paths
            .iter()
            .map(|q| format!("{}\t{q}\n", if q == p { "match" } else { "no match" }))
            .collect();
        assert_eq!(stdout(&o), want, "{p}");
    }
}

/// An expression too large for any log is a malformed-expression error: exit 2 before any
/// log is read, quoting the expression (not its layer name).
#[test]
fn an_expression_too_large_to_compile_exits_2_before_reading_logs() {
    let dir = TempDir::new("cli-too-large");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let expr = "C((.{256}){256}){256}L";
    let out_dir = dir.path("out");
    let missing = dir.path("missing.plog");
    let o = pathlog(&[
        "eval",
        s(&log),
        s(&missing),
        "--lpe",
        expr,
        "--out-dir",
        s(&out_dir),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains(&format!("`{expr}` is too large to compile")),
        "{e}"
    );
    assert!(!e.contains("lpe1") && !e.contains("missing.plog"), "{e}");
    assert_eq!(e.matches("too large").count(), 1, "{e}");
    for cmd in ["strings", "explain"] {
        let o = pathlog(&[cmd, s(&log), "--lpe", expr]);
        assert_eq!(o.status.code(), Some(2), "{cmd}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("`{expr}`")),
            "{cmd}: {}",
            stderr(&o)
        );
    }
}

#[test]
fn strings_lights_without_an_expression_is_a_usage_error() {
    let dir = TempDir::new("cli-strings-lights");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let o = pathlog(&["strings", s(&log), "--lights", "key"]);
    assert_eq!(o.status.code(), Some(2), "{}", stdout(&o));
    assert!(stderr(&o).contains("--lpe or --preset"), "{}", stderr(&o));
}

#[test]
fn a_pixel_coordinate_too_large_says_so() {
    let dir = TempDir::new("cli-pixel-large");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let o = pathlog(&[
        "explain",
        s(&log),
        "--lpe",
        "C.*L",
        "--pixel",
        "4294967296,0",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stdout(&o));
    assert!(
        stderr(&o).contains("too large (at most 4294967295)"),
        "{}",
        stderr(&o)
    );
    let o = pathlog(&["explain", s(&log), "--lpe", "C.*L", "--pixel", "x,0"]);
    assert!(
        stderr(&o).contains("not a non-negative whole number"),
        "{}",
        stderr(&o)
    );
}

/// Runs `tools/check_exr.py` (pip `OpenEXR`, and `OpenImageIO` when installed) on an EXR
/// the CLI wrote. Skips when python3 lacks OpenEXR, except under `CI`, where it fails.
#[test]
fn independent_readers_see_the_layers() {
    let ci = std::env::var_os("CI").is_some();
    let has = |module: &str| {
        Command::new("python3")
            .args(["-c", &format!("import {module}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !has("OpenEXR") {
        assert!(
            !ci,
            "CI is set but python3 cannot import OpenEXR (pip install OpenEXR)"
        );
        println!("note: skipped, python3 has no OpenEXR module (pip install OpenEXR)");
        return;
    }
    let dir = TempDir::new("cli-pyexr");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let out = dir.path("tiny.exr");
    let o = pathlog(&[
        "eval",
        s(&log),
        "--lpe",
        "C<RD>L=direct",
        "--preset",
        "gi",
        "--beauty",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let img = read_exr(&out).unwrap();
    let expected = serde_json::json!({
        "width": 2,
        "height": 1,
        "tolerance": 0.0,
        "channels": {
            "direct.R": [1.0, 0.25], "direct.G": [2.0, 0.25], "direct.B": [3.0, 0.25],
            "gi.R": [0.0, 0.5], "gi.G": [0.0, 0.5], "gi.B": [0.0, 0.5],
            "beauty.R": [5.0, 0.75], "beauty.G": [2.0, 0.75], "beauty.B": [3.0, 0.75],
        },
        "attributes": {
            "pathlog.layer.direct.expr": "C<RD>L",
            "pathlog.layer.gi.expr": "C<RD>(.+L|.*[OB])",
            "pathlog.log": s(&log),
        },
    });
    assert_eq!(img.channels.len(), 9);
    let json = dir.path("expected.json");
    std::fs::write(&json, expected.to_string()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/check_exr.py");
    let mut args = vec![
        s(&script).to_string(),
        s(&out).to_string(),
        s(&json).to_string(),
    ];
    if ci {
        args.push("--require-oiio".into());
    }
    let o = Command::new("python3").args(&args).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("OpenEXR"), "{}", stdout(&o));
    println!("{}", stdout(&o));
    // The checker can fail: a wrong value is reported.
    let mut wrong = expected.clone();
    wrong["channels"]["direct.R"] = serde_json::json!([1.0, 0.5]);
    std::fs::write(&json, wrong.to_string()).unwrap();
    let o = Command::new("python3").args(&args).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("direct.R"), "{}", stderr(&o));
}

/// A log whose pixels, as in a render, each see one object first and then bounce around:
/// 24 distinct paths per pixel of 3–5 scattering events, to lights key/fill, sometimes to
/// the background — so a pixel's entries share a few keys.
fn coherent_log(w: u32, h: u32, seed: u32) -> TestLog {
    let objects = ["floor", "wall", "box"];
    let mut t = TestLog::new(w, h, 4);
    for y in 0..h {
        for x in 0..w {
            let first = objects[((x / 3 + y / 2) % 3) as usize];
            for k in 0..24u32 {
                let mut p = format!("C<RD'{first}'>");
                // Distinct middles: k's base-6 digits pick (kind, object) per bounce.
                let mut code = k + 1;
                for b in 0..(2 + (k + seed) % 3) {
                    let d = code % 6;
                    code /= 6;
                    let kind = if d % 2 == 0 { "RD" } else { "RG" };
                    p.push_str(&format!(
                        "<{kind}'{}'>",
                        objects[((d / 2 + b) % 3) as usize]
                    ));
                }
                p.push_str(match (k + x + seed) % 7 {
                    0 => "B",
                    1..=3 => "<L'fill'>",
                    _ => "<L'key'>",
                });
                let v = ((k * 7 + x + y + seed) % 17 + 1) as f32 / 32.0;
                t.add(x, y, &p, [v, v * 0.5, v * 0.25]);
            }
        }
    }
    t
}

#[test]
fn an_index_that_does_not_help_is_ignored_unless_required() {
    let dir = TempDir::new("cli-index-useless");
    let log = dir.path("r.plog");
    // Every entry starts with a random first event: keys barely merge.
    random_log(6, 4, 12, 3).write(&log);
    let o = pathlog(&["index", s(&log), "--depth", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("will not make eval faster"),
        "{}",
        stderr(&o)
    );
    let run = |mode: &str| -> serde_json::Value {
        let o = pathlog(&[
            "eval",
            s(&log),
            "--preset",
            "gi",
            "--index",
            mode,
            "--json",
            "--out",
            s(&dir.path("o.exr")),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_str(&stdout(&o)).expect("json")
    };
    let v = run("auto");
    assert!(v["logs"][0]["index"].is_null());
    assert!(
        v["logs"][0]["warnings"]
            .to_string()
            .contains("no faster than the log")
    );
    assert_eq!(run("require")["logs"][0]["index"]["depth"], 3);
}

#[test]
fn index_is_built_used_by_eval_and_ignored_when_stale() {
    let dir = TempDir::new("cli-index");
    let log = dir.path("r.plog");
    coherent_log(7, 5, 0).write(&log);
    let eval_json = |mode: &str, out: &Path| -> serde_json::Value {
        let o = pathlog(&[
            "eval",
            s(&log),
            "--preset",
            "gi",
            "--lpe",
            "C<RD'floor'>.*L=floor",
            "--beauty",
            "--index",
            mode,
            "--json",
            "--out",
            s(out),
        ]);
        assert!(o.status.success(), "{mode}: {}", stderr(&o));
        serde_json::from_str(&stdout(&o)).expect("json")
    };
    // Without an index: `auto` evaluates from the log, `require` fails naming the file.
    let flat_exr = dir.path("flat.exr");
    let v = eval_json("auto", &flat_exr);
    assert!(v["logs"][0]["index"].is_null());
    // `--index require` fails with exit status 1; returns its error output.
    let require_fails = |out: &str| -> String {
        let o = pathlog(&[
            "eval",
            s(&log),
            "--preset",
            "gi",
            "--index",
            "require",
            "--out",
            s(&dir.path(out)),
        ]);
        assert_eq!(o.status.code(), Some(1));
        stderr(&o)
    };
    let e = require_fails("x.exr");
    assert!(e.contains("r.plog.pidx"), "{e}");
    // verify --json: `index` is there, null, when there is no index.
    let o = pathlog(&["verify", "--json", s(&log)]);
    assert_eq!(o.status.code(), Some(0));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("json");
    assert!(j.get("index").is_some_and(|i| i.is_null()), "{j}");

    // Build it (text and JSON reports).
    let o = pathlog(&["index", s(&log), "--depth", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("r.plog.pidx"), "{}", stdout(&o));
    let o = pathlog(&["index", "--json", s(&log)]);
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("json");
    assert_eq!(j["logs"][0]["ok"], true);
    assert_eq!(j["logs"][0]["depth"], 2);
    assert_eq!(j["logs"][0]["pixels"], 35);

    // Used by default; same layers as without it.
    let ix_exr = dir.path("ix.exr");
    let v = eval_json("auto", &ix_exr);
    let ix = &v["logs"][0]["index"];
    assert_eq!(ix["depth"], 2);
    let total = ix["pixels_from_index"].as_u64().unwrap() + ix["pixels_from_log"].as_u64().unwrap();
    assert_eq!(total, 35);
    assert!(ix["pixels_from_index"].as_u64().unwrap() > 0);
    let a = read_exr(&flat_exr).expect("flat exr");
    let b = read_exr(&ix_exr).expect("indexed exr");
    assert_eq!(
        a.channels.keys().collect::<Vec<_>>(),
        b.channels.keys().collect::<Vec<_>>()
    );
    assert_eq!(a.channels.len(), 9);
    for (name, va) in &a.channels {
        for (p, q) in va.iter().zip(&b.channels[name]) {
            assert!(
                (p - q).abs() <= 1e-6 * p.abs().max(q.abs()),
                "{name}: {p} vs {q}"
            );
        }
    }

    // verify checks the index too.
    let o = pathlog(&["verify", s(&log)]);
    assert!(o.status.success(), "{}", stdout(&o));
    assert!(stdout(&o).contains("index ok"), "{}", stdout(&o));
    let o = pathlog(&["verify", "--json", s(&log)]);
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("json");
    assert_eq!(j["index"]["ok"], true, "{j}");
    assert!(
        j["index"]["path"]
            .as_str()
            .unwrap()
            .ends_with("r.plog.pidx"),
        "{j}"
    );
    assert_eq!(j["index"]["problems"], serde_json::json!([]), "{j}");

    // The log rewritten: the index is stale, `auto` warns and goes on, `require` fails.
    coherent_log(7, 5, 1).write(&log);
    let v = eval_json("auto", &dir.path("stale.exr"));
    assert!(v["logs"][0]["index"].is_null());
    let warnings = v["logs"][0]["warnings"].to_string();
    assert!(warnings.contains("stale index"), "{warnings}");
    let e = require_fails("y.exr");
    assert!(e.contains("stale index"), "{e}");
    // verify: the log is intact, its stale index (derived data) only a warning.
    let o = pathlog(&["verify", "--json", s(&log)]);
    assert_eq!(o.status.code(), Some(0));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("json");
    assert_eq!(j["ok"], true);
    assert_eq!(j["index"]["ok"], false);
    assert!(
        j["index"]["problems"].to_string().contains("stale index"),
        "{j}"
    );
    let o = pathlog(&["verify", s(&log)]);
    assert_eq!(o.status.code(), Some(0));
    assert!(stdout(&o).contains("warning: index"), "{}", stdout(&o));

    // Bad depth is bad input; a missing log fails with exit 1.
    assert_eq!(
        pathlog(&["index", s(&log), "--depth", "0"]).status.code(),
        Some(2)
    );
    let o = pathlog(&["index", s(&dir.path("none.plog"))]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("none.plog"), "{}", stderr(&o));
}

#[test]
fn a_batch_writes_what_each_log_alone_writes() {
    // Frames of one size reuse the previous frame's images; one of another size between.
    let dir = TempDir::new("cli-batch-same");
    let mut logs = Vec::new();
    for (i, (w, h, seed)) in [(6, 5, 1), (6, 5, 2), (3, 4, 3), (6, 5, 4)]
        .iter()
        .enumerate()
    {
        let p = dir.path(&format!("f{i}.plog"));
        random_log(*w, *h, 9, *seed).write(&p);
        logs.push(p);
    }
    let outdir = dir.path("batch");
    let exprs = [
        "--preset",
        "gi",
        "--lpe",
        "C<RG>.*L=glossy",
        "--lpe",
        "C.*B=bg",
        "--beauty",
    ];
    let mut args = vec!["eval"];
    args.extend(logs.iter().map(|p| s(p)));
    args.extend(exprs);
    args.extend(["--out-dir", s(&outdir)]);
    let o = pathlog(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    for (i, log) in logs.iter().enumerate() {
        let alone = dir.path(&format!("alone{i}.exr"));
        let mut args = vec!["eval", s(log)];
        args.extend(exprs);
        args.extend(["--out", s(&alone)]);
        let o = pathlog(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let a = read_exr(&alone).unwrap();
        let b = read_exr(&outdir.join(format!("f{i}.exr"))).unwrap();
        assert_eq!(a.channels.len(), 12);
        for (name, values) in &a.channels {
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(values),
                bits(&b.channels[name]),
                "frame {i} channel {name}"
            );
        }
    }
}

#[test]
fn a_damaged_index_block_falls_back_to_the_log() {
    let dir = TempDir::new("cli-index-damaged");
    let log = dir.path("d.plog");
    coherent_log(7, 5, 0).write(&log);
    let o = pathlog(&["index", s(&log)]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Flip the first byte of index block 0's payload (its segment directory): the index
    // still opens (headers intact), the block fails its CRC when read.
    let pidx = dir.path("d.plog.pidx");
    let mut b = std::fs::read(&pidx).unwrap();
    let footer = b.len() - 64;
    let block0 = u64::from_le_bytes(b[footer + 24..footer + 32].try_into().unwrap()) as usize;
    b[block0 + 64] ^= 1;
    std::fs::write(&pidx, &b).unwrap();
    let eval = |mode: &str, out: &str| {
        pathlog(&[
            "eval",
            s(&log),
            "--preset",
            "gi",
            "--beauty",
            "--index",
            mode,
            "--out",
            s(&dir.path(out)),
        ])
    };
    let o = eval("auto", "auto.exr");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("d.plog.pidx"), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("evaluated from the log alone"),
        "{}",
        stderr(&o)
    );
    let o = eval("off", "off.exr");
    assert!(o.status.success(), "{}", stderr(&o));
    let a = read_exr(&dir.path("auto.exr")).unwrap();
    let f = read_exr(&dir.path("off.exr")).unwrap();
    assert_eq!(a.channels, f.channels);
    let o = eval("require", "require.exr");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("checksum mismatch"), "{}", stderr(&o));
}

/// The golden zstd log with its second block's payload corrupt (footer and index intact).
fn golden_with_block_1_corrupt(dir: &TempDir) -> std::path::PathBuf {
    let golden = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/log/golden-v1-aggregated-f32-zstd1.plog");
    let mut b = std::fs::read(golden).unwrap();
    let u64_at = |b: &[u8], at: usize| u64::from_le_bytes(b[at..at + 8].try_into().unwrap());
    let block0 = u64_at(&b, b.len() - 64 + 24) as usize;
    let block1 = (block0 + 64 + u64_at(&b, block0 + 32) as usize).div_ceil(64) * 64;
    assert_eq!(&b[block1..block1 + 4], b"PLBK");
    b[block1 + 164] ^= 1;
    let p = dir.path("g1.plog");
    std::fs::write(&p, &b).unwrap();
    p
}

/// A log block damaged after the index was built: the indexed pass does not read the blocks
/// whose pixels the index decides (their sums were made from the intact block), so an
/// expression the index decides gives the intact log's image; one that needs the damaged
/// block's entries fails as without the index, naming the block, with the --salvage hint.
#[test]
fn a_log_damaged_after_its_index_was_built() {
    let dir = TempDir::new("cli-index-log-damaged");
    let golden = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/log/golden-v1-aggregated-f32-zstd1.plog");
    let intact = dir.path("g1.plog");
    std::fs::copy(&golden, &intact).unwrap();
    let o = pathlog(&["index", s(&intact)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path("g1.exr");
    let eval = |log: &Path, expr: &str, extra: &[&str]| {
        let mut args = vec!["eval", s(log), "--lpe", expr, "--out", s(&out)];
        args.extend(extra);
        pathlog(&args)
    };
    // Intact: `C.*L` comes from the index's sums alone; `C.+<RD>L` reads the log for some
    // pixels (the index is 2 events deep).
    let o = eval(&intact, "C.*L", &["--index", "require", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert_eq!(v["logs"][0]["index"]["pixels_from_log"], 0, "{v}");
    let image_intact = std::fs::read(&out).unwrap();
    let o = eval(&intact, "C.+<RD>L", &["--index", "require", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    assert!(
        v["logs"][0]["index"]["pixels_from_log"].as_u64().unwrap() > 0,
        "{v}"
    );

    // The log's block 1 damaged afterwards (its header, footer and index intact).
    let log = golden_with_block_1_corrupt(&dir);
    assert_eq!(log, intact);
    let flat = eval(&log, "C.*L", &["--index", "off"]);
    let flat_err = stderr(&flat);
    assert_eq!(flat.status.code(), Some(1), "{flat_err}");
    assert!(
        flat_err.contains("g1.plog: block 1 at byte") && flat_err.contains("checksum mismatch"),
        "{flat_err}"
    );
    assert!(flat_err.contains("--salvage"), "{flat_err}");
    // From the index: the intact log's image, byte for byte.
    let o = eval(&log, "C.*L", &["--index", "require"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read(&out).unwrap() == image_intact);
    // Needing block 1's entries: the error of the flat pass.
    let o = eval(&log, "C.+<RD>L", &["--index", "require"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("g1.plog: block 1 at byte") && e.contains("checksum mismatch"),
        "{e}"
    );
    assert!(e.contains("--salvage"), "{e}");
    // --salvage evaluates the intact blocks (from the log: a salvaged log has no index).
    let o = eval(&log, "C.*L", &["--salvage"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // verify finds the damage and says where the intact blocks can still be read.
    let o = pathlog(&["verify", s(&log)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stdout(&o).contains("--salvage"), "{}", stdout(&o));
}

#[test]
fn explain_and_strings_say_when_non_finite_entries_were_skipped() {
    let dir = TempDir::new("cli-nonfinite");
    let golden = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/log/golden-v1-aggregated-f32-zstd1.plog");
    let o = pathlog(&[
        "eval",
        "--json",
        s(&golden),
        "--lpe",
        "C.*L",
        "--out",
        s(&dir.path("g.exr")),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    let skipped = v["logs"][0]["nonfinite_skipped"].as_u64().unwrap();
    assert!(skipped > 0, "the golden log has NaN/inf entries");
    let note = format!("warning: {skipped} non-finite (NaN/inf) entries were skipped");
    let tiny = dir.path("tiny.plog");
    tiny_log(&tiny);
    for cmd in [
        &["explain", "--lpe", "C.*L"][..],
        &["strings", "--lpe", "C.*L"],
        &["strings"],
    ] {
        let run = |log: &Path, json: bool| {
            let mut args = vec![cmd[0], s(log)];
            args.extend(&cmd[1..]);
            if json {
                args.push("--json");
            }
            let o = pathlog(&args);
            assert!(o.status.success(), "{cmd:?}: {}", stderr(&o));
            stdout(&o)
        };
        let text = run(&golden, false);
        assert!(text.contains(&note), "{cmd:?}: {text}");
        let j: serde_json::Value = serde_json::from_str(&run(&golden, true)).expect("JSON");
        assert_eq!(j["nonfinite_skipped"], skipped, "{cmd:?}");
        // A log without them says nothing.
        let text = run(&tiny, false);
        assert!(!text.contains("non-finite"), "{cmd:?}: {text}");
    }
}

#[test]
fn salvage_skips_a_corrupt_block_of_a_log_that_opens_strictly() {
    let dir = TempDir::new("cli-salvage-block");
    let log = golden_with_block_1_corrupt(&dir);
    let out = dir.path("g1.exr");
    let o = pathlog(&["eval", s(&log), "--preset", "gi", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("checksum mismatch"), "{}", stderr(&o));
    // Found while reading, the damage gets the hint a log that does not open gets.
    assert!(stderr(&o).contains("--salvage evaluates"), "{}", stderr(&o));
    for cmd in ["explain", "strings"] {
        let o = pathlog(&[cmd, s(&log), "--preset", "gi"]);
        assert_eq!(o.status.code(), Some(1), "{cmd}");
        assert!(
            stderr(&o).contains("checksum mismatch"),
            "{cmd}: {}",
            stderr(&o)
        );
        assert!(
            stderr(&o).contains("--salvage evaluates"),
            "{cmd}: {}",
            stderr(&o)
        );
    }
    let o = eval_salvage_json(&log, &out);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    let l = &v["logs"][0];
    assert_eq!(l["salvaged"], true);
    assert!(l["missing_pixels"]["count"].as_u64().unwrap() > 0, "{l}");
    for cmd in ["explain", "strings"] {
        let o = pathlog(&[cmd, s(&log), "--preset", "gi", "--salvage"]);
        assert_eq!(o.status.code(), Some(0), "{cmd}: {}", stderr(&o));
    }
}

#[test]
fn explain_and_strings_with_salvage_report_missing_pixels() {
    let dir = TempDir::new("cli-salvage-missing");
    let log = golden_with_block_1_corrupt(&dir);
    let out = dir.path("g1.exr");
    let o = eval_salvage_json(&log, &out);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
    let expected = v["logs"][0]["missing_pixels"].clone();
    let count = expected["count"].as_u64().unwrap();
    assert!(count > 0);
    for cmd in ["explain", "strings"] {
        let o = pathlog(&[cmd, s(&log), "--preset", "gi", "--salvage", "--json"]);
        assert_eq!(o.status.code(), Some(0), "{cmd}: {}", stderr(&o));
        let j: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
        assert_eq!(j["salvaged"], true, "{cmd}");
        assert_eq!(j["missing_pixels"], expected, "{cmd}");
        let o = pathlog(&[cmd, s(&log), "--preset", "gi", "--salvage"]);
        assert!(
            stdout(&o).contains(&format!("missing: {count} pixels")),
            "{cmd}: {}",
            stdout(&o)
        );
        // An intact log says nothing of missing pixels.
        let golden = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/log/golden-v1-aggregated-f32-zstd1.plog");
        let o = pathlog(&[cmd, s(&golden), "--preset", "gi", "--salvage", "--json"]);
        let j: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
        assert_eq!(j["salvaged"], false, "{cmd}");
        assert!(j.get("missing_pixels").is_none(), "{cmd}");
    }
}

#[test]
fn an_image_too_large_to_allocate_is_an_error_not_an_abort() {
    let dir = TempDir::new("cli-huge-image");
    let log = dir.path("huge.plog");
    let mut t = TestLog::new(256, 256, 0);
    t.add(0, 0, "C<RD'floor'><L'key'>", [1.0, 2.0, 3.0]);
    t.write(&log);
    // Forge a 65535 × 65535 header (3-byte varints, as 256 takes) with valid CRCs: a
    // 51.5 GB image, which `vec!` aborted on.
    let mut b = std::fs::read(&log).unwrap();
    let (frame, start) = (64, 96);
    assert_eq!(&b[start..start + 6], &[0xFB, 0, 1, 0xFB, 0, 1]);
    b[start..start + 6].copy_from_slice(&[0xFB, 0xFF, 0xFF, 0xFB, 0xFF, 0xFF]);
    let stored = u64::from_le_bytes(b[frame + 8..frame + 16].try_into().unwrap()) as usize;
    let crc = crc32fast::hash(&b[start..start + stored]);
    b[frame + 24..frame + 28].copy_from_slice(&crc.to_le_bytes());
    let crc = crc32fast::hash(&b[frame..frame + 28]);
    b[frame + 28..frame + 32].copy_from_slice(&crc.to_le_bytes());
    std::fs::write(&log, &b).unwrap();
    assert!(pathlog(&["verify", s(&log)]).status.success());
    let o = pathlog(&[
        "eval",
        s(&log),
        "--preset",
        "gi",
        "--out",
        s(&dir.path("huge.exr")),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("huge.plog: cannot allocate 51538034700 bytes"),
        "{e}"
    );
    assert!(e.contains("65535 × 65535"), "{e}");
}

#[test]
fn a_missing_log_gets_no_salvage_hint() {
    let dir = TempDir::new("cli-missing-log");
    let none = dir.path("none.plog");
    let o = pathlog(&[
        "eval",
        s(&none),
        "--preset",
        "gi",
        "--out",
        s(&dir.path("x.exr")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("none.plog"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("--salvage"), "{}", stderr(&o));
    for cmd in ["explain", "strings"] {
        let o = pathlog(&[cmd, s(&none), "--preset", "gi"]);
        assert_eq!(o.status.code(), Some(1), "{cmd}");
        assert!(!stderr(&o).contains("--salvage"), "{cmd}: {}", stderr(&o));
    }
    // A damaged log still gets it.
    let cut = dir.path("cut.plog");
    tiny_log(&cut);
    let b = std::fs::read(&cut).unwrap();
    std::fs::write(&cut, &b[..b.len() - 1]).unwrap();
    let o = pathlog(&["strings", s(&cut)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--salvage"), "{}", stderr(&o));
}

#[test]
fn a_file_that_is_not_a_log_says_what_it_starts_with_and_gets_no_salvage_hint() {
    let dir = TempDir::new("cli-not-a-log");
    let log = dir.path("tiny.plog");
    tiny_log(&log);
    let exr = dir.path("tiny.exr");
    let o = pathlog(&["eval", s(&log), "--lpe", "C.*L", "--out", s(&exr)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let empty = dir.path("empty.plog");
    std::fs::write(&empty, b"").unwrap();
    let readme = Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md");
    let out = dir.path("x.exr");
    let cases: [(&Path, &str); 3] = [
        (&exr, "not a pathlog log (file starts with 76 2f 31 01"),
        (&readme, "not a pathlog log (file starts with \""),
        (&empty, "not a pathlog log (the file is empty)"),
    ];
    for (file, says) in cases {
        let runs = [
            pathlog(&["eval", s(file), "--lpe", "C.*L", "--out", s(&out)]),
            pathlog(&["explain", s(file), "--lpe", "C.*L"]),
            pathlog(&["strings", s(file)]),
            pathlog(&["info", s(file)]),
            pathlog(&["index", s(file)]),
        ];
        for o in runs {
            let e = stderr(&o);
            assert_eq!(o.status.code(), Some(1), "{e}");
            assert!(e.contains(says), "{e}");
            assert!(!e.contains("at byte"), "{e}");
            assert!(!e.contains("salvage"), "{e}");
            assert!(!e.contains("pathlog verify"), "{e}");
        }
        let o = pathlog(&["verify", s(file)]);
        assert_eq!(o.status.code(), Some(1));
        let text = stdout(&o);
        assert!(text.contains(says), "{text}");
        assert!(
            !text.contains("at byte") && !text.contains("salvage"),
            "{text}"
        );
        assert!(
            stderr(&o).contains("is not a pathlog log"),
            "{}",
            stderr(&o)
        );
    }
    // An expression given where a log is expected is taken for a log: said so.
    let o = pathlog(&["eval", s(&exr), "C.*L", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--lpe 'C.*L'"), "{}", stderr(&o));
    // A log cut inside its header is a log, truncated, that salvage cannot read either.
    let cut = dir.path("cut.plog");
    std::fs::write(&cut, &std::fs::read(&log).unwrap()[..100]).unwrap();
    let o = pathlog(&["eval", s(&cut), "--lpe", "C.*L", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("truncated"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("--salvage"), "{}", stderr(&o));
}

#[test]
fn every_command_prints_json_when_its_log_cannot_be_opened() {
    let dir = TempDir::new("cli-json-open-error");
    let none = dir.path("none.plog");
    let out = dir.path("x.exr");
    let runs: [(&[&str], &str); 6] = [
        (
            &["eval", s(&none), "--preset", "gi", "--out", s(&out)],
            "/logs/0",
        ),
        (&["index", s(&none)], "/logs/0"),
        (&["explain", s(&none), "--preset", "gi"], ""),
        (&["strings", s(&none)], ""),
        (&["info", s(&none)], ""),
        (&["verify", s(&none)], ""),
    ];
    for (args, at) in runs {
        let mut args = args.to_vec();
        args.push("--json");
        let o = pathlog(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let v: serde_json::Value = serde_json::from_str(&stdout(&o))
            .unwrap_or_else(|e| panic!("{args:?}: {e}: {}", stdout(&o)));
        let l = v.pointer(at).expect("the log's object");
        assert_eq!(l["ok"], false, "{args:?}");
        assert!(
            l["error"].as_str().is_some_and(|e| e.contains("none.plog")),
            "{args:?}: {l}"
        );
        // The one-log commands also say it on stderr (eval and index sum up their batch).
        if at.is_empty() {
            assert!(stderr(&o).contains("none.plog"), "{args:?}");
        }
    }
}

/// Output names of 250 bytes are valid, though `<name>.tmp-<pid>-<n>` would pass the
/// 255-byte limit: the log (245 bytes, written through the writer), its index `LOG.pidx`
/// (250 bytes, `pathlog index`) and the EXR (250 bytes, `pathlog eval`) are all written,
/// and no temporary file is left.
#[test]
fn outputs_with_250_byte_names_are_written() {
    let dir = TempDir::new("cli-long-names");
    let log_name = format!("{}.plog", "g".repeat(240));
    let index_name = format!("{log_name}.pidx");
    let exr_name = format!("{}.exr", "e".repeat(246));
    assert_eq!((index_name.len(), exr_name.len()), (250, 250));
    let log = dir.path(&log_name);
    tiny_log(&log);
    let o = pathlog(&["index", s(&log)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let out = dir.path(&exr_name);
    let o = pathlog(&["eval", s(&log), "--preset", "gi", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let img = read_exr(&out).unwrap();
    assert_eq!((img.width, img.height), (2, 1));
    assert_eq!(img.channels["gi.R"], [0.0, 0.5]);
    let mut want = vec![log_name, index_name, exr_name];
    want.sort();
    assert_eq!(file_names(&dir.0), want);
}

/// The file names in `dir`, sorted.
fn file_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A `width × height` log with one entry per pixel (one of a few paths, a pseudo-random
/// colour, so the EXR does not compress to nothing), one block per row, written straight
/// through the writer (fast for large logs).
fn wide_log(path: &Path, width: u32, height: u32) {
    use pathlog::event::{Alphabet, EventString};
    use pathlog::log::{LogWriter, PixelId, RenderInfo, WriterOptions};
    let mut alphabet = Alphabet::new();
    let paths: Vec<_> = [
        "C<RD'floor'><L'key'>",
        "C<RD'wall'><RG'floor'><L'fill'>",
        "C<RG'box'>B",
        "C<RD'floor'><RD'wall'><L'key'>",
    ]
    .iter()
    .map(|p| EventString::parse(p, &mut alphabet).unwrap().0)
    .collect();
    let info = RenderInfo {
        width,
        height,
        spp: 1,
        sample_range: (0, 1),
        scene_path: "hand-made".into(),
        software: "pathlog eval tests".into(),
        ..RenderInfo::default()
    };
    let w = LogWriter::create(path, info, &alphabet, WriterOptions::default()).unwrap();
    let nodes: Vec<_> = paths.iter().map(|p| w.trie().path(p)).collect();
    for y in 0..height {
        let mut b = w.new_block();
        for x in 0..width {
            let p = PixelId::new(x, y, width);
            let h = (u64::from(p.0) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let v = |k: u32| ((h >> (k * 16)) & 0xFFFF) as f32 / 65536.0;
            b.add(
                p,
                nodes[(h >> 60) as usize % nodes.len()],
                0,
                [v(0), v(1), v(2)],
            );
            b.add_samples(p, 1);
        }
        w.submit(b).unwrap();
    }
    w.finish().unwrap();
}

/// Runs `pathlog ARGS` and, as soon as a temporary file (`*.tmp-*`) appears in `dir` (polled,
/// no fixed wait), sends it SIGINT with `kill`. `None` if it finished (successfully) before
/// the signal could stop it, the caller then tries a larger job; else its status and stderr.
#[cfg(unix)]
fn interrupt_while_writing(
    args: &[String],
    dir: &Path,
) -> Option<(std::process::ExitStatus, String)> {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_pathlog"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut pipe = child.stderr.take().unwrap();
    let err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = pipe.read_to_string(&mut s);
        s
    });
    let writing = || file_names(dir).iter().any(|n| n.contains(".tmp-"));
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if writing() {
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    let status = match status {
        Some(s) => s,
        None => {
            let sent = Command::new("kill")
                .args(["-INT", &child.id().to_string()])
                .status()
                .unwrap();
            assert!(sent.success(), "kill -INT failed");
            child.wait().unwrap()
        }
    };
    let err = err.join().unwrap();
    let left: Vec<String> = file_names(dir)
        .into_iter()
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(left.is_empty(), "{status:?} left {left:?}: {err}");
    if status.success() {
        return None;
    }
    Some((status, err))
}

/// Ctrl-C while `eval` writes its EXR: the partial file is removed, the previous file under
/// the output's name is untouched, the exit status is 130.
#[cfg(unix)]
#[test]
fn an_interrupted_eval_leaves_no_partial_file_and_the_old_output() {
    let dir = TempDir::new("cli-eval-sigint");
    let log = dir.path("big.plog");
    let out = dir.path("out.exr");
    let mut height = 256;
    for _ in 0..4 {
        wide_log(&log, 1024, height);
        std::fs::write(&out, b"the previous output").unwrap();
        let mut args: Vec<String> = [s(&log), "--compression", "zip", "--out", s(&out)]
            .iter()
            .map(|a| a.to_string())
            .collect();
        args.insert(0, "eval".into());
        for i in 0..8 {
            args.push("--lpe".into());
            args.push(format!("C.*=l{i}"));
        }
        if let Some((status, err)) = interrupt_while_writing(&args, &dir.0) {
            assert_eq!(status.code(), Some(130), "{status:?}: {err}");
            assert!(err.contains("interrupted"), "{err}");
            assert_eq!(std::fs::read(&out).unwrap(), b"the previous output");
            assert_eq!(file_names(&dir.0), ["big.plog", "out.exr"]);
            return;
        }
        // It finished first: a complete image replaced the old one; try a larger one.
        assert_eq!(read_exr(&out).unwrap().height, height);
        height *= 2;
    }
    panic!("eval finished before the signal every time (up to 1024 × {height})");
}

/// Ctrl-C while `index` writes `LOG.pidx`: as for eval.
#[cfg(unix)]
#[test]
fn an_interrupted_index_leaves_no_partial_file_and_the_old_index() {
    let dir = TempDir::new("cli-index-sigint");
    let log = dir.path("big.plog");
    let index = dir.path("big.plog.pidx");
    let mut height = 512;
    for _ in 0..4 {
        wide_log(&log, 1024, height);
        std::fs::write(&index, b"the previous index").unwrap();
        let args = vec!["index".to_string(), s(&log).to_string()];
        if let Some((status, err)) = interrupt_while_writing(&args, &dir.0) {
            assert_eq!(status.code(), Some(130), "{status:?}: {err}");
            assert!(err.contains("interrupted"), "{err}");
            assert_eq!(std::fs::read(&index).unwrap(), b"the previous index");
            assert_eq!(file_names(&dir.0), ["big.plog", "big.plog.pidx"]);
            return;
        }
        height *= 2;
    }
    panic!("index finished before the signal every time (up to 1024 × {height})");
}
