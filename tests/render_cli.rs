//! `pathlog render` and `pathlog demo` on the real binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pathlog::image::read_exr;

fn pathlog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pathlog"))
        .args(args)
        .output()
        .expect("run pathlog")
}

fn fixture(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
        .display()
        .to_string()
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("render-cli")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn render_writes_log_beauty_and_reference_layers() {
    let d = dir("full");
    let log = d.join("c.plog");
    let exr = d.join("c.exr");
    let out = pathlog(&[
        "render",
        &fixture("cbox.xml"),
        "--out",
        log.to_str().unwrap(),
        "--beauty",
        exr.to_str().unwrap(),
        "--spp",
        "4",
        "--width",
        "20",
        "--height",
        "10",
        "--reference-lpe",
        "C<RD>L=direct",
        "--reference-lpe",
        "gi",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["width"], 20);
    assert_eq!(j["height"], 10);
    assert_eq!(j["samples"], 20 * 10 * 4);
    assert_eq!(j["spp"], 4);
    assert_eq!(j["sample_range"], serde_json::json!([0, 4]));
    // Not given on the command line: the scene's own max_depth (cbox.xml: 8).
    assert_eq!(j["max_depth"], 8);
    assert!(j["samples_per_second"].as_f64().unwrap() > 0.0);
    let secs = j["render_seconds"].as_f64().unwrap();
    let finish = j["log_finish_seconds"].as_f64().unwrap();
    assert!(
        secs > 0.0 && finish > 0.0 && finish < secs,
        "{secs} {finish}"
    );
    assert_eq!(j["reference_layers"], serde_json::json!(["direct", "gi"]));
    assert!(j["log"]["entries"].as_u64().unwrap() > 0);

    let img = read_exr(&exr).unwrap();
    assert_eq!((img.width, img.height), (20, 10));
    for c in [
        "R", "G", "B", "direct.R", "direct.G", "direct.B", "gi.R", "gi.G", "gi.B",
    ] {
        assert!(
            img.channels.contains_key(c),
            "no channel {c}: {:?}",
            img.channels.keys()
        );
    }
    // The mean of the plain channels is the JSON's mean colour; layers are parts of it.
    let mean = |c: &str| img.channels[c].iter().map(|&v| f64::from(v)).sum::<f64>() / 200.0;
    let want = j["mean"][0].as_f64().unwrap();
    assert!((mean("R") - want).abs() <= 1e-6 * want.abs().max(1e-9));
    assert!(mean("direct.R") > 0.0 && mean("direct.R") < mean("R"));
    assert!(mean("gi.R") > 0.0 && mean("gi.R") < mean("R"));

    // The log is intact and `info` describes it.
    let v = pathlog(&["verify", log.to_str().unwrap()]);
    assert!(v.status.success(), "{}", text(&v.stdout));
    let info = pathlog(&["info", "--json", log.to_str().unwrap()]);
    let ij: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(ij["render"]["spp"], 4, "{ij}");
    assert_eq!(ij["counts"]["samples"], 800, "{ij}");
}

#[test]
fn render_option_errors_exit_2_with_a_message() {
    let d = dir("errors");
    let scene = fixture("cbox.xml");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec![scene.clone()], "--out LOG is required"),
        (
            vec![
                scene.clone(),
                "--no-log".into(),
                "--out".into(),
                "x.plog".into(),
            ],
            "contradict",
        ),
        (
            vec![
                scene.clone(),
                "--no-log".into(),
                "--max-depth".into(),
                "-5".into(),
            ],
            "--max-depth -5",
        ),
        (
            vec![
                scene.clone(),
                "--no-log".into(),
                "--spp".into(),
                "4".into(),
                "--samples".into(),
                "2..9".into(),
            ],
            "beyond the 4 samples",
        ),
        (
            vec![
                scene.clone(),
                "--no-log".into(),
                "--reference-lpe".into(),
                "C<RX>L".into(),
            ],
            "--reference-lpe",
        ),
        (
            vec![
                d.join("missing.xml").display().to_string(),
                "--no-log".into(),
            ],
            "missing.xml",
        ),
    ];
    for (args, want) in cases {
        let mut a = vec!["render".to_string()];
        a.extend(args);
        let refs: Vec<&str> = a.iter().map(String::as_str).collect();
        let out = pathlog(&refs);
        assert_eq!(out.status.code(), Some(2), "{a:?}: {}", text(&out.stderr));
        assert!(
            text(&out.stderr).contains(want),
            "{a:?}: {}",
            text(&out.stderr)
        );
    }
}

#[test]
fn a_broken_scene_names_file_and_line() {
    let d = dir("broken");
    let scene = d.join("bad.xml");
    std::fs::write(
        &scene,
        "<scene version=\"3.0.0\">\n  <shape type=\"rectangle\">\n    <float name=\"x\" value=\"1\"/>\n    <bsdf type=\"diffuse\"><rgb name=\"reflectance\" value=\"0.5, oops\"/></bsdf>\n  </shape>\n</scene>\n",
    )
    .unwrap();
    let out = pathlog(&["render", scene.to_str().unwrap(), "--no-log"]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("bad.xml:"), "{err}");
}

#[test]
fn demo_renders_evaluates_and_suggests_a_next_command() {
    let d = dir("demo");
    let out = pathlog(&[
        "demo",
        "--out-dir",
        d.to_str().unwrap(),
        "--spp",
        "2",
        "--size",
        "24",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("pathlog explain"), "{stdout}");
    let img = read_exr(&d.join("presets.exr")).unwrap();
    let layers = img.channels.keys().filter(|c| c.ends_with(".R")).count();
    assert_eq!(layers, pathlog::lpe::presets::all().len());
    assert!(d.join("cbox.plog").exists() && d.join("cbox.exr").exists());
    assert!(
        d.join("cbox.plog.pidx").exists(),
        "the demo builds the index"
    );
}

#[test]
fn render_builds_the_index_that_eval_uses() {
    let d = dir("index");
    let log = d.join("c.plog");
    let out = pathlog(&[
        "render",
        &fixture("cbox.xml"),
        "--out",
        log.to_str().unwrap(),
        "--spp",
        "2",
        "--width",
        "16",
        "--height",
        "12",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let j: serde_json::Value = serde_json::from_str(&text(&out.stdout)).unwrap();
    let ix = &j["index"];
    assert_eq!(ix["depth"], pathlog::log::index::DEFAULT_DEPTH);
    assert!(ix["records"].as_u64().unwrap() > 0);
    assert!(d.join("c.plog.pidx").exists());
    let info = pathlog(&["info", log.to_str().unwrap()]);
    assert!(
        text(&info.stdout).contains("c.plog.pidx (depth"),
        "{}",
        text(&info.stdout)
    );
    let e = pathlog(&[
        "eval",
        log.to_str().unwrap(),
        "--preset",
        "gi",
        "--index",
        "require",
        "--out",
        d.join("gi.exr").to_str().unwrap(),
    ]);
    assert!(e.status.success(), "{}", text(&e.stderr));
    assert!(
        text(&e.stdout).contains("from its sums"),
        "{}",
        text(&e.stdout)
    );
    // --no-index needs a log, and skips it.
    let bad = pathlog(&["render", &fixture("cbox.xml"), "--no-log", "--no-index"]);
    assert_eq!(bad.status.code(), Some(2));
    let log2 = d.join("c2.plog");
    let out = pathlog(&[
        "render",
        &fixture("cbox.xml"),
        "--out",
        log2.to_str().unwrap(),
        "--spp",
        "1",
        "--width",
        "8",
        "--height",
        "8",
        "--no-index",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(log2.exists() && !d.join("c2.plog.pidx").exists());
}
