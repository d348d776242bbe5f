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
                "--beauty".into(),
                d.join("b.exr").display().to_string(),
                "--reference-lpe".into(),
                "C<RX>L".into(),
            ],
            "--reference-lpe C<RX>L",
        ),
        (
            vec![
                scene.clone(),
                "--no-log".into(),
                "--beauty".into(),
                d.join("b.exr").display().to_string(),
                "--reference-lpe".into(),
                "indirect_object".into(),
            ],
            "preset `indirect_object` takes one object label, but 0 were given",
        ),
        (
            vec![
                scene.clone(),
                "--out".into(),
                d.join("z.plog").display().to_string(),
                "--zstd".into(),
                "100".into(),
            ],
            "--zstd 100: the level must be in",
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
    // A bsdf the tracer refuses: its location once, then what is wrong.
    let scene = d.join("twosided.xml");
    std::fs::write(
        &scene,
        "<scene version=\"3.0.0\">\n  <sensor type=\"perspective\"/>\n  <bsdf type=\"twosided\" id=\"a\"><bsdf type=\"dielectric\"/></bsdf>\n  <shape type=\"rectangle\"><ref id=\"a\"/></shape>\n</scene>\n",
    )
    .unwrap();
    let out = pathlog(&["render", scene.to_str().unwrap(), "--no-log"]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("error:"))
        .unwrap_or_default();
    assert_eq!(line.matches("twosided.xml:").count(), 1, "{err}");
    assert!(line.contains("twosided.xml:3:"), "{err}");
    assert!(
        err.contains("bsdf \"a\": twosided around a transmissive"),
        "{err}"
    );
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

#[test]
fn outputs_that_would_be_lost_or_destroy_an_input_are_refused_before_rendering() {
    let d = dir("outputs");
    let scene = d.join("scene.xml");
    std::fs::copy(fixture("cbox.xml"), &scene).unwrap();
    let original = std::fs::read(&scene).unwrap();
    let p = |name: &str| d.join(name).display().to_string();
    let s = scene.display().to_string();
    let small = ["--width", "8", "--height", "8", "--spp", "1"];
    let cases: Vec<(Vec<String>, String)> = vec![
        (
            vec![s.clone(), "-o".into(), s.clone()],
            "the log (--out)".into(),
        ),
        (
            vec![
                s.clone(),
                "-o".into(),
                p("a.plog"),
                "--beauty".into(),
                p("a.plog.pidx"),
            ],
            "the beauty EXR (--beauty) and the log's index are one file".into(),
        ),
        (
            vec![
                s.clone(),
                "-o".into(),
                p("a.plog"),
                "--beauty".into(),
                format!("{}/../outputs/a.plog", d.display()),
            ],
            "the beauty EXR (--beauty) and the log (--out) are one file".into(),
        ),
        (
            vec![s.clone(), "--no-log".into(), "--beauty".into(), s.clone()],
            "is the scene file".into(),
        ),
        (
            vec![
                s.clone(),
                "--no-log".into(),
                "--beauty".into(),
                p("missing/b.exr"),
            ],
            "the folder".into(),
        ),
        (
            vec![
                s.clone(),
                "--no-log".into(),
                "--beauty".into(),
                d.display().to_string(),
            ],
            "is a folder".into(),
        ),
        (
            vec![
                s.clone(),
                "--no-log".into(),
                "--reference-lpe".into(),
                "gi".into(),
            ],
            "give --beauty FILE".into(),
        ),
    ];
    for (args, want) in cases {
        let mut a = vec!["render".to_string()];
        a.extend(args);
        a.extend(small.iter().map(|x| x.to_string()));
        let refs: Vec<&str> = a.iter().map(String::as_str).collect();
        let out = pathlog(&refs);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{a:?}: {err}");
        assert!(err.contains(&want), "{a:?}: {err}");
        assert_eq!(
            std::fs::read(&scene).unwrap(),
            original,
            "{a:?} changed the scene"
        );
        let mut names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["scene.xml"], "{a:?} wrote something");
    }
}

#[test]
fn reference_expressions_get_the_warnings_eval_gives() {
    let d = dir("reference-warnings");
    let out = pathlog(&[
        "render",
        &fixture("cbox.xml"),
        "--no-log",
        "--beauty",
        &d.join("b.exr").display().to_string(),
        "--width",
        "8",
        "--height",
        "8",
        "--spp",
        "1",
        "--reference-lpe",
        "C<RD'whit'>L=typo",
        "--reference-lpe",
        "C<RD>=open",
    ]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains(
            "warning: --reference-lpe: expression `typo`: column 5: label `whit` is in no \
             label table"
        ) && err.contains("'mwhite'"),
        "{err}"
    );
    assert!(
        err.contains("expression `open`: can match no complete path"),
        "{err}"
    );
}

#[cfg(unix)]
#[test]
fn sigterm_stops_a_render_and_leaves_no_file() {
    let d = dir("sigterm");
    let log = d.join("t.plog");
    let mut child = Command::new(env!("CARGO_BIN_EXE_pathlog"))
        .args(["render", &fixture("cbox.xml"), "-o"])
        .arg(&log)
        .args([
            "--width",
            "64",
            "--height",
            "64",
            "--spp",
            "100000",
            "--threads",
            "1",
        ])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Once the spill file exists the render (and its signal handler) is under way.
    let started = std::time::Instant::now();
    let spill = || {
        std::fs::read_dir(&d)
            .unwrap()
            .any(|e| e.unwrap().file_name().to_string_lossy().contains(".spill-"))
    };
    while !spill() {
        assert!(started.elapsed().as_secs() < 60, "no spill file appeared");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = child.wait().unwrap();
    assert_eq!(
        status.code(),
        Some(1),
        "stopped as by Ctrl-C, not killed: {status:?}"
    );
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[cfg(unix)]
#[test]
fn json_names_a_path_that_is_not_utf8() {
    use std::os::unix::ffi::OsStrExt;
    let d = dir("non-utf8");
    let log = d.join(std::ffi::OsStr::from_bytes(b"n\xffx.plog"));
    let out = Command::new(env!("CARGO_BIN_EXE_pathlog"))
        .args([
            "render",
            &fixture("cbox.xml"),
            "--width",
            "4",
            "--height",
            "4",
            "--spp",
            "1",
        ])
        .arg("-o")
        .arg(&log)
        .arg("--json")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert!(
        j["log"]["path"]
            .as_str()
            .unwrap()
            .ends_with("n\u{fffd}x.plog"),
        "{j}"
    );
}

#[test]
fn no_index_removes_the_index_of_the_log_it_replaces() {
    let d = dir("stale-index");
    let log = d.join("a.plog");
    let l = log.display().to_string();
    let small = ["--width", "4", "--height", "4", "--spp", "1"];
    let scene = fixture("cbox.xml");
    let first: Vec<&str> = ["render", &scene, "-o", &l]
        .into_iter()
        .chain(small)
        .collect();
    assert!(pathlog(&first).status.success());
    let pidx = d.join("a.plog.pidx");
    assert!(pidx.is_file());
    let mut second = first.clone();
    second.extend(["--seed", "3", "--no-index"]);
    let out = pathlog(&second);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        !pidx.exists(),
        "the first log's index is left beside the second log"
    );
    assert!(
        text(&out.stderr).contains("removed"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn the_scene_hash_covers_included_files_and_meshes() {
    let d = dir("scene-hash");
    let scene = d.join("main.xml");
    std::fs::write(
        &scene,
        "<scene version=\"3.0.0\">\n  <sensor type=\"perspective\"><film type=\"hdrfilm\"><integer name=\"width\" value=\"4\"/><integer name=\"height\" value=\"4\"/><rfilter type=\"box\"/></film></sensor>\n  <include filename=\"parts.xml\"/>\n  <shape type=\"obj\"><string name=\"filename\" value=\"tri.obj\"/></shape>\n</scene>\n",
    )
    .unwrap();
    let parts = |reflectance: &str| {
        std::fs::write(
            d.join("parts.xml"),
            format!("<scene version=\"3.0.0\"><bsdf type=\"diffuse\" id=\"w\"><rgb name=\"reflectance\" value=\"{reflectance}\"/></bsdf><shape type=\"rectangle\"><ref id=\"w\"/><emitter type=\"area\"/></shape></scene>\n"),
        )
        .unwrap();
    };
    let mesh = |z: &str| {
        std::fs::write(
            d.join("tri.obj"),
            format!("v 0 0 {z}\nv 1 0 {z}\nv 0 1 {z}\nf 1 2 3\n"),
        )
        .unwrap();
    };
    let hash = || {
        let log = d.join("h.plog");
        let r = pathlog(&[
            "render",
            scene.to_str().unwrap(),
            "-o",
            log.to_str().unwrap(),
            "--spp",
            "1",
            "--no-index",
        ]);
        assert!(r.status.success(), "{}", text(&r.stderr));
        let info = pathlog(&["info", "--json", log.to_str().unwrap()]);
        let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
        v["render"]["scene_hash"].as_str().unwrap().to_string()
    };
    parts("0.5");
    mesh("-1");
    let first = hash();
    assert!(first.starts_with("crc32:"), "{first}");
    assert_eq!(hash(), first, "the same files, the same hash");
    parts("0.6");
    let included = hash();
    assert_ne!(included, first, "an included file changed");
    mesh("-2");
    assert_ne!(hash(), included, "a mesh changed");
}
