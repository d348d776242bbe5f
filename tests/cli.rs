//! The real `pathlog` binary, run as a user would.

use std::process::{Command, Output};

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

#[test]
fn check_prints_one_line_per_path() {
    let o = pathlog(&[
        "check",
        "C<RD>L",
        "C<RD'floor''mwhite'><L'key'>",
        "C<RG'floor'><L'key'>",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(
        stdout(&o),
        "match\tC<RD'floor''mwhite'><L'key'>\nno match\tC<RG'floor'><L'key'>\n"
    );
}

#[test]
fn check_json_is_an_array_of_path_and_matched() {
    let o = pathlog(&["check", "--json", "C<RD>L", "C<RD><L'key'>", "CB"]);
    assert_eq!(o.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("valid JSON");
    let rows = v.as_array().expect("array");
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["path"], "C<RD><L'key'>");
    assert_eq!(rows[0]["matched"], true);
    assert_eq!(rows[1]["path"], "CB");
    assert_eq!(rows[1]["matched"], false);
}

#[test]
fn malformed_expression_exits_2_with_a_caret() {
    let o = pathlog(&["check", "C<RD", "C<RD>L"]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(err.contains("C<RD"), "{err}");
    assert!(err.contains('^'), "{err}");
    assert!(err.contains("column"), "{err}");
}

#[test]
fn malformed_path_exits_2() {
    let o = pathlog(&["check", "C<RD>L", "C<RD>"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("terminator"), "{}", stderr(&o));
}

#[test]
fn expressions_beginning_with_caret_or_minus_work_after_double_dash() {
    let o = pathlog(&["check", "--", "^C<RD>L", "C<RG><L'key'>", "C<RD><L'key'>"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(
        stdout(&o),
        "match\tC<RG><L'key'>\nno match\tC<RD><L'key'>\n"
    );
}

#[test]
fn light_select_filters_l_paths_only() {
    let o = pathlog(&[
        "check",
        "--lights",
        "key",
        "C.*",
        "C<RD><L'key'>",
        "C<RD><L'fill'>",
        "C<RD>B",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(
        stdout(&o),
        "match\tC<RD><L'key'>\nno match\tC<RD><L'fill'>\nmatch\tC<RD>B\n"
    );
}

#[test]
fn presets_can_be_checked_by_name() {
    let o = pathlog(&[
        "check",
        "--preset",
        "gi",
        "C<RD'floor'><RD'wall'>B",
        "C<RD'floor'><L'key'>",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(
        stdout(&o),
        "match\tC<RD'floor'><RD'wall'>B\nno match\tC<RD'floor'><L'key'>\n"
    );
    let bad = pathlog(&["check", "--preset", "gii", "CB"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("gi"), "{}", stderr(&bad));
}

#[test]
fn unknown_label_warns_with_the_nearest_label() {
    let o = pathlog(&["check", "CR'flor'.*L", "C<RD'floor'><L'key'>"]);
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(stdout(&o), "no match\tC<RD'floor'><L'key'>\n");
    let err = stderr(&o);
    assert!(err.contains("warning") && err.contains("floor"), "{err}");
}

#[test]
fn explain_names_the_failing_event() {
    let o = pathlog(&["check", "--explain", "C<RD>.+L", "C<RG'floor'><L'key'>"]);
    assert_eq!(o.status.code(), Some(0));
    let out = stdout(&o);
    assert!(out.starts_with("no match\t"), "{out}");
    assert!(out.contains("event 2 `<RG'floor'>`"), "{out}");
    assert!(out.contains("<RD"), "{out}");
}

#[test]
fn translate_prints_tree_pattern_and_dfa() {
    let o = pathlog(&["translate", "--json", "C<RD>(.+L|.*[OB])-(C<RD>.*B)"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("valid JSON");
    let tree = v["tree"].as_str().expect("tree");
    assert!(tree.contains(" - "), "{tree}");
    assert_eq!(v["patterns"].as_array().expect("patterns").len(), 2);
    assert!(
        v["patterns"][0]
            .as_str()
            .expect("pattern")
            .starts_with("(?-u)")
    );
    assert!(v["dfa_states"].as_u64().expect("states") > 2);
    assert!(v["dfa_memory_bytes"].as_u64().expect("memory") > 0);
    let text = pathlog(&["translate", "C<RD>L"]);
    assert_eq!(text.status.code(), Some(0));
    let out = stdout(&text);
    assert!(
        out.contains("tree:") && out.contains("pattern 1:") && out.contains("states"),
        "{out}"
    );
}

#[test]
fn presets_lists_every_preset() {
    let o = pathlog(&["presets", "--json"]);
    assert_eq!(o.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("valid JSON");
    let names: Vec<&str> = v
        .as_array()
        .expect("array")
        .iter()
        .map(|p| p["name"].as_str().expect("name"))
        .collect();
    for n in [
        "rgb",
        "gi",
        "lighting",
        "sss",
        "atmosphere",
        "coat_specular",
        "indirect_object:X",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    let text = pathlog(&["presets"]);
    assert!(stdout(&text).contains("C<RD>(.+L|.*[OB])"));
}

#[test]
fn hostile_expressions_fail_cleanly() {
    // A single argv string is limited to 128 KiB; the parser test covers 100,000 levels.
    let deep = format!("{}C{}", "(".repeat(60_000), ")".repeat(60_000));
    for e in [deep.as_str(), "C.{1000000}L", "", "C[^]L", "C<<R>>L"] {
        let o = pathlog(&["check", e, "C<RD><L'key'>"]);
        assert_eq!(o.status.code(), Some(2), "{:.40}: {}", e, stderr(&o));
        assert!(stderr(&o).contains("error"), "{:.40}", e);
    }
}

#[test]
fn check_with_an_empty_light_select_takes_every_light() {
    for empty in ["", ","] {
        let o = pathlog(&["check", "--lights", empty, "C.*L", "C<RD><L'key'>"]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        assert_eq!(stdout(&o), "match\tC<RD><L'key'>\n", "--lights {empty:?}");
        assert!(!stderr(&o).contains("no light named"), "{}", stderr(&o));
    }
}

#[test]
fn a_preset_means_its_vray_text_whatever_the_dialect() {
    let path = "C<RD'floor'><RD'back'><L'k'>";
    for dialect in ["vray", "osl"] {
        let o = pathlog(&[
            "check",
            "--preset",
            "indirect_object:floor",
            "--dialect",
            dialect,
            path,
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        assert_eq!(
            stdout(&o),
            format!("match\t{path}\n"),
            "--dialect {dialect}"
        );
    }
    let tree = |args: &[&str]| {
        let o = pathlog(&[&["translate", "--json"], args].concat());
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
        (v["tree"].clone(), v["patterns"].clone())
    };
    let vray = tree(&["--preset", "rgb_material:red"]);
    assert_eq!(
        tree(&["--preset", "rgb_material:red", "--dialect", "osl"]),
        vray
    );
}

#[test]
fn translate_json_names_the_dialect_as_the_flag_does() {
    for (flag, want) in [("vray", "vray"), ("osl", "osl")] {
        let o = pathlog(&["translate", "--json", "--dialect", flag, "C<RD>L"]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON");
        assert_eq!(v["dialect"], want);
    }
}
