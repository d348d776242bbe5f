//! V-Ray's LPE presets by name (every row of its preset tables, in the intended forms).
//!
//! A preset is a named expression in the default (V-Ray) dialect. Parameterised presets
//! take labels: `indirect_object:floor`, `indirect_all_but_objects:floor,wall`,
//! `rgb_material:red`. [`resolve`] turns such a spec into the expression text.
//!
//! Two rows of V-Ray's own table are garbled (GI printed as `C<RD>(.+L).*[OB])`, the
//! all-but row as `CR[^'1'2'].+L`); the presets here are the intended forms
//! `C<RD>(.+L|.*[OB])` and `CR[^'1''2'].+L`.
//!
//! Label substitution: an object-label parameter `X` becomes `'X'`, or `o'X'` when `X`
//! begins with `m` (V-Ray's `m` prefix would otherwise read `'mirror'` as material
//! `irror`); a material-label parameter becomes `'mX'`. Arguments are separated by commas;
//! whitespace around the name and each argument is ignored.

use std::fmt;

/// One preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Preset {
    /// Stable snake_case name, e.g. `gi`, `indirect_object`.
    pub name: &'static str,
    /// The row's name in V-Ray's preset tables, e.g. `GI`, `Indirect for object label 1`.
    pub vray_name: &'static str,
    /// `render element`, `light select`, `misc`, `object/material select`, `sss`,
    /// `coat/sheen`.
    pub category: &'static str,
    /// The expression; parameterised presets write their labels as `'{X}'` (object label)
    /// or `'m{X}'` (material label).
    pub template: &'static str,
    /// The parameters, in argument order (`&["X"]`, `&["X", "Y"]`).
    pub params: &'static [&'static str],
    /// What the preset captures, one sentence.
    pub description: &'static str,
}

/// What a preset parameter names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// An object label (`'X'`).
    Object,
    /// A material label (`'mX'`).
    Material,
}

impl Preset {
    /// What parameter `param` names, read from how the template writes it.
    pub fn param_kind(&self, param: &str) -> ParamKind {
        if self.template.contains(&format!("'m{{{param}}}'")) {
            ParamKind::Material
        } else {
            ParamKind::Object
        }
    }

    /// How to call the preset: `gi`, `indirect_object:LABEL`, `rgb_material:MATERIAL`.
    pub fn usage(&self) -> String {
        if self.params.is_empty() {
            return self.name.to_string();
        }
        let args: Vec<&str> = self
            .params
            .iter()
            .map(|p| match self.param_kind(p) {
                ParamKind::Object => "LABEL",
                ParamKind::Material => "MATERIAL",
            })
            .collect();
        format!("{}:{}", self.name, args.join(","))
    }

    /// What the preset takes, in words: `no arguments`, `one object label`, ...
    fn takes(&self) -> String {
        let kinds: Vec<ParamKind> = self.params.iter().map(|p| self.param_kind(p)).collect();
        let noun = |k: ParamKind| match k {
            ParamKind::Object => "object label",
            ParamKind::Material => "material label",
        };
        match kinds.as_slice() {
            [] => "no arguments".to_string(),
            [k] => format!("one {}", noun(*k)),
            [k, rest @ ..] if rest.iter().all(|r| r == k) => {
                format!("{} {}s", number_word(kinds.len()), noun(*k))
            }
            _ => format!("{} labels", number_word(kinds.len())),
        }
    }
}

fn number_word(n: usize) -> String {
    match n {
        1 => "one".into(),
        2 => "two".into(),
        3 => "three".into(),
        n => n.to_string(),
    }
}

macro_rules! preset {
    ($name:literal, $vray:literal, $cat:literal, $tpl:literal, [$($p:literal),*], $desc:literal) => {
        Preset {
            name: $name,
            vray_name: $vray,
            category: $cat,
            template: $tpl,
            params: &[$($p),*],
            description: $desc,
        }
    };
}

#[rustfmt::skip]
static PRESETS: &[Preset] = &[
    // Render-element equivalents.
    preset!("rgb", "RGB", "render element", "C.*", [],
        "Every contribution: the beauty image."),
    preset!("self_illumination", "Self-illumination", "render element", "C[OL]", [],
        "Lights and emissive objects seen directly by the camera."),
    preset!("background", "Background", "render element", "CB", [],
        "The environment seen directly by the camera."),
    preset!("lighting", "Lighting", "render element", "C<RD>L", [],
        "Direct light on the diffuse surfaces the camera sees."),
    preset!("specular", "Specular", "render element", "C<R[GS]>L", [],
        "Direct light in glossy and mirror reflections seen by the camera."),
    preset!("gi", "GI", "render element", "C<RD>(.+L|.*[OB])", [],
        "Indirect light on the diffuse surfaces the camera sees: from lights after at least one more bounce, and from emissive objects and the environment."),
    preset!("sss", "SSS", "render element", "C<TD>.+L", [],
        "Light scattered beneath the surfaces the camera sees (diffuse transmission first)."),
    preset!("reflection", "Reflection", "render element", "C<R[GS]>.+L", [],
        "What glossy and mirror reflections seen by the camera show, lit by lights."),
    preset!("refraction", "Refraction", "render element", "C<T[GS]>.+L", [],
        "What glossy and clear refraction seen by the camera shows, lit by lights."),
    preset!("atmosphere", "Atmosphere", "render element", "CV.*", [],
        "Light scattered in a volume before the camera ray reaches a surface."),
    // Light-select equivalents.
    preset!("direct_illumination", "Direct Illumination", "light select", "CRL", [],
        "Direct light on every surface the camera sees, any reflection type."),
    preset!("direct_diffuse", "Direct Diffuse", "light select", "C<RD>L", [],
        "Direct light on the diffuse surfaces the camera sees."),
    preset!("direct_specular", "Direct Specular", "light select", "C<R[GS]>L", [],
        "Direct light in glossy and mirror reflections seen by the camera."),
    preset!("full", "Full", "light select", "C.*L", [],
        "Every contribution that ends at a light, direct or indirect."),
    preset!("indirect", "Indirect", "light select", "CR.+L", [],
        "Light reaching the surfaces the camera sees after at least one more bounce."),
    preset!("indirect_diffuse", "Indirect Diffuse", "light select", "C<RD>.+L", [],
        "Indirect light on the diffuse surfaces the camera sees."),
    preset!("indirect_specular", "Indirect Specular", "light select", "C<R[GS]>.+L", [],
        "Indirect light in glossy and mirror reflections seen by the camera."),
    // Misc.
    preset!("self_illumination_no_lights", "Self-illumination, no lights", "misc", "CO", [],
        "Emissive objects (not lights) seen directly by the camera."),
    preset!("gi_from_self_illumination", "GI from self-illumination", "misc", "C<RD>.*O", [],
        "Light from emissive objects on the diffuse surfaces the camera sees."),
    preset!("gi_from_environment", "GI from environment", "misc", "C<RD>.*B", [],
        "Light from the environment on the diffuse surfaces the camera sees."),
    // Object/material select.
    preset!("indirect_object", "Indirect for object label 1", "object/material select",
        "CR'{X}'.+L", ["X"],
        "Indirect light seen on the object labelled X (first hit reflects off X)."),
    preset!("indirect_all_but_objects", "Indirect for all object labels but 1 and 2",
        "object/material select", "CR[^'{X}''{Y}'].+L", ["X", "Y"],
        "Indirect light seen on every object except those labelled X and Y (unlabelled objects included)."),
    preset!("rgb_material", "RGB for material label 1", "object/material select",
        "C.'m{X}'.*", ["X"],
        "Every contribution whose first hit is on material X."),
    preset!("self_reflections_material", "Self-reflections of material label 1",
        "object/material select", "C<R[GS]'m{X}'>.'m{X}'+L", ["X"],
        "Glossy or mirror reflections of material X that see material X again, then a light."),
    // SSS.
    preset!("sss_visible", "SSS visible", "sss", "C<TD>.+L", [],
        "Subsurface scattering seen directly by the camera."),
    preset!("sss_behind_reflection_refraction", "SSS behind reflection/refraction", "sss",
        "C<[RT][SG]>+<TD>.+L", [],
        "Subsurface scattering seen only through glossy or singular reflection or refraction."),
    preset!("sss_both", "SSS both", "sss", "C<[RT][SG]>*<TD>.+L", [],
        "Subsurface scattering seen directly or through glossy or singular reflection or refraction."),
    // Coat/sheen.
    preset!("coat_specular", "Coat specular", "coat/sheen", "C<R[GS]'mcoat'>L", [],
        "Direct light in the coat layer's reflection."),
    preset!("coat_reflection", "Coat reflection", "coat/sheen", "C<R[GS]'mcoat'>.+L", [],
        "Indirect light in the coat layer's reflection."),
    preset!("sheen_specular", "Sheen specular", "coat/sheen", "C<R[GS]'msheen'>L", [],
        "Direct light in the sheen layer's reflection."),
    preset!("sheen_reflection", "Sheen reflection", "coat/sheen", "C<R[GS]'msheen'>.+L", [],
        "Indirect light in the sheen layer's reflection."),
];

/// Every preset, grouped by category in V-Ray's order.
pub fn all() -> &'static [Preset] {
    PRESETS
}

/// The preset named `name` (exactly, without arguments).
pub fn find(name: &str) -> Option<&'static Preset> {
    PRESETS.iter().find(|p| p.name == name)
}

/// A preset with its arguments substituted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolvedPreset {
    /// The spec in canonical form: `gi`, `indirect_object:1`, `indirect_all_but_objects:1,2`.
    pub name: String,
    /// The expression text (default dialect).
    pub expr: String,
}

/// Why a preset spec could not be resolved.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PresetError {
    /// No preset has this name.
    #[error("unknown preset `{name}`{}", Suggestions(.suggestions))]
    Unknown {
        name: String,
        /// Up to three preset names close to `name`, best first.
        suggestions: Vec<&'static str>,
    },
    /// The preset takes a different number of arguments.
    #[error(
        "preset `{name}` takes {takes}, but {given} {were} given: write `{usage}`",
        were = if *.given == 1 { "was" } else { "were" }
    )]
    WrongArity {
        name: &'static str,
        takes: String,
        given: usize,
        usage: String,
    },
    /// An argument is not a usable label.
    #[error("preset `{name}`: argument {index} `{arg}` is not a label: {reason} (write `{usage}`)")]
    BadLabel {
        name: &'static str,
        /// 1-based.
        index: usize,
        arg: String,
        reason: &'static str,
        usage: String,
    },
}

struct Suggestions<'a>(&'a [&'static str]);

impl fmt::Display for Suggestions<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            [] => write!(f, " (`pathlog presets` lists them all)"),
            [one] => write!(f, "; did you mean `{one}`?"),
            many => {
                let quoted: Vec<String> = many.iter().map(|s| format!("`{s}`")).collect();
                write!(f, "; did you mean one of {}?", quoted.join(", "))
            }
        }
    }
}

/// Up to three preset names close to `name`: by edit distance and Jaro-Winkler similarity
/// to the name and to V-Ray's row name, so `gl`, `GI`, `Direct Diffuse` and `indirect_obj`
/// all find theirs.
fn suggest(name: &str) -> Vec<&'static str> {
    let norm = |s: &str| -> String {
        s.trim()
            .to_lowercase()
            .chars()
            .map(|c| if c.is_alphanumeric() { c } else { '_' })
            .collect()
    };
    let wanted = norm(name);
    if wanted.is_empty() {
        return Vec::new();
    }
    let similarity = |candidate: &str| -> f64 {
        let jw = strsim::jaro_winkler(&wanted, candidate);
        let len = wanted.chars().count().max(candidate.chars().count());
        let edits = strsim::damerau_levenshtein(&wanted, candidate);
        // One edit in a short name, or a few in a long one, is a typo.
        let by_edits = if edits == 0 {
            1.0
        } else if edits <= (len / 4).max(1) {
            0.9 - 0.05 * edits as f64
        } else {
            0.0
        };
        // A prefix or a part of the name (`sss_behind`, `all_but`).
        let by_part = if wanted.len() < 3 {
            0.0
        } else if candidate.starts_with(&wanted) {
            0.95
        } else if candidate.contains(&wanted) {
            0.8
        } else {
            0.0
        };
        jw.max(by_edits).max(by_part)
    };
    let mut scored: Vec<(f64, &'static str)> = PRESETS
        .iter()
        .map(|p| {
            (
                similarity(p.name).max(similarity(&norm(p.vray_name))),
                p.name,
            )
        })
        .filter(|&(s, _)| s >= 0.75 || (s >= 0.5 && wanted.len() <= 3))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0).then_with(|| a.1.cmp(b.1)));
    // Only a different spelling of one name (`GI`, `Direct Diffuse`): suggest just that.
    if scored.first().is_some_and(|&(s, _)| s >= 1.0) {
        scored.retain(|&(s, _)| s >= 1.0);
    }
    scored.into_iter().take(3).map(|(_, n)| n).collect()
}

/// Resolves `name` or `name:arg[,arg…]` to an expression.
///
/// ```
/// use pathlog::lpe::presets::resolve;
/// assert_eq!(resolve("gi").unwrap().expr, "C<RD>(.+L|.*[OB])");
/// assert_eq!(resolve("indirect_object:mirror").unwrap().expr, "CRo'mirror'.+L");
/// assert_eq!(resolve("rgb_material:red").unwrap().expr, "C.'mred'.*");
/// assert!(resolve("gl").unwrap_err().to_string().contains("`gi`"));
/// ```
pub fn resolve(spec: &str) -> Result<ResolvedPreset, PresetError> {
    let (name, args) = match spec.split_once(':') {
        Some((n, a)) => (n.trim(), Some(a)),
        None => (spec.trim(), None),
    };
    let Some(preset) = find(name) else {
        return Err(PresetError::Unknown {
            name: name.to_string(),
            suggestions: suggest(name),
        });
    };
    let args: Vec<&str> = match args {
        Some(a) => a.split(',').map(str::trim).collect(),
        None => Vec::new(),
    };
    if args.len() != preset.params.len() {
        return Err(PresetError::WrongArity {
            name: preset.name,
            takes: preset.takes(),
            given: args.len(),
            usage: preset.usage(),
        });
    }
    let mut expr = preset.template.to_string();
    for (i, (param, arg)) in preset.params.iter().zip(&args).enumerate() {
        let reason = if arg.is_empty() {
            Some("it is empty")
        } else if arg.contains('\'') {
            Some("labels cannot contain `'`")
        } else if arg.chars().any(char::is_control) {
            Some("labels cannot contain control characters")
        } else {
            None
        };
        if let Some(reason) = reason {
            return Err(PresetError::BadLabel {
                name: preset.name,
                index: i + 1,
                arg: arg.to_string(),
                reason,
                usage: preset.usage(),
            });
        }
        expr = match preset.param_kind(param) {
            ParamKind::Material => expr.replace(&format!("'m{{{param}}}'"), &format!("'m{arg}'")),
            ParamKind::Object => {
                let label = if arg.starts_with('m') {
                    format!("o'{arg}'")
                } else {
                    format!("'{arg}'")
                };
                expr.replace(&format!("'{{{param}}}'"), &label)
            }
        };
    }
    let name = if args.is_empty() {
        preset.name.to_string()
    } else {
        format!("{}:{}", preset.name, args.join(","))
    };
    Ok(ResolvedPreset { name, expr })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lpe::ast::Dialect;

    /// Sample arguments for a preset: object labels, one beginning with `m`.
    fn samples(p: &Preset) -> Vec<String> {
        match p.params.len() {
            0 => vec![p.name.to_string()],
            1 => ["1", "floor", "mirror", "m", "my label"]
                .iter()
                .map(|a| format!("{}:{a}", p.name))
                .collect(),
            _ => ["1,2", "floor,mirror", "mx,my"]
                .iter()
                .map(|a| format!("{}:{a}", p.name))
                .collect(),
        }
    }

    #[test]
    fn names_are_unique_snake_case_and_templates_use_their_params() {
        let cats = [
            "render element",
            "light select",
            "misc",
            "object/material select",
            "sss",
            "coat/sheen",
        ];
        for (i, p) in all().iter().enumerate() {
            assert!(
                p.name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
                "{}",
                p.name
            );
            assert!(
                all()[..i].iter().all(|q| q.name != p.name),
                "duplicate {}",
                p.name
            );
            assert!(cats.contains(&p.category), "{}: {}", p.name, p.category);
            assert!(!p.description.is_empty() && p.description.ends_with('.'));
            for param in p.params {
                assert!(p.template.contains(&format!("{{{param}}}")), "{}", p.name);
            }
            assert_eq!(p.template.contains('{'), !p.params.is_empty(), "{}", p.name);
            assert_eq!(find(p.name), Some(p));
        }
        assert_eq!(all().len(), 31);
    }

    #[test]
    fn every_preset_parses_with_sample_arguments() {
        for p in all() {
            for spec in samples(p) {
                let r = resolve(&spec).unwrap_or_else(|e| panic!("{spec}: {e}"));
                assert!(!r.expr.contains('{'), "{spec}: {}", r.expr);
                if let Err(e) = crate::lpe::parse::parse(&r.expr, Dialect::VRay) {
                    panic!("preset {spec} = {} does not parse:\n{e}", r.expr);
                }
            }
        }
    }

    #[test]
    fn intended_forms_of_the_garbled_rows() {
        assert_eq!(find("gi").unwrap().template, "C<RD>(.+L|.*[OB])");
        assert_eq!(
            resolve("indirect_all_but_objects:1,2").unwrap(),
            ResolvedPreset {
                name: "indirect_all_but_objects:1,2".into(),
                expr: "CR[^'1''2'].+L".into()
            }
        );
    }

    #[test]
    fn label_substitution() {
        let r = |s: &str| resolve(s).unwrap().expr;
        assert_eq!(r("indirect_object:1"), "CR'1'.+L");
        assert_eq!(r("indirect_object:mirror"), "CRo'mirror'.+L");
        assert_eq!(r("indirect_object: floor "), "CR'floor'.+L");
        assert_eq!(
            r("indirect_all_but_objects:floor,mirror"),
            "CR[^'floor'o'mirror'].+L"
        );
        assert_eq!(r("rgb_material:red"), "C.'mred'.*");
        assert_eq!(r("rgb_material:metal"), "C.'mmetal'.*");
        assert_eq!(
            r("self_reflections_material:chrome"),
            "C<R[GS]'mchrome'>.'mchrome'+L"
        );
        assert_eq!(
            resolve("indirect_object:floor").unwrap().name,
            "indirect_object:floor"
        );
        assert_eq!(resolve(" gi ").unwrap().name, "gi");
        let p = find("indirect_all_but_objects").unwrap();
        assert_eq!(p.param_kind("X"), ParamKind::Object);
        assert_eq!(
            find("rgb_material").unwrap().param_kind("X"),
            ParamKind::Material
        );
        assert_eq!(p.usage(), "indirect_all_but_objects:LABEL,LABEL");
    }

    #[test]
    fn unknown_names_suggest_close_ones() {
        let msg = |s: &str| resolve(s).unwrap_err().to_string();
        let e = resolve("gl").unwrap_err();
        let PresetError::Unknown { suggestions, .. } = &e else {
            panic!("{e:?}")
        };
        assert!(suggestions.contains(&"gi"), "{suggestions:?}");
        assert!(suggestions.len() <= 3);
        assert!(msg("GI").contains("did you mean `gi`"), "{}", msg("GI"));
        assert!(msg("indirect_obj").contains("`indirect_object`"));
        assert!(msg("Direct Diffuse").contains("`direct_diffuse`"));
        assert!(msg("refelction").contains("`reflection`"));
        assert!(msg("coat_spec:1").contains("`coat_specular`"));
        assert!(
            msg("zzzzzzzz").contains("pathlog presets"),
            "{}",
            msg("zzzzzzzz")
        );
        assert!(msg("").contains("unknown preset ``"));
        for name in ["sss_behind", "sheen", "self_illum"] {
            let e = resolve(name).unwrap_err();
            let PresetError::Unknown { suggestions, .. } = e else {
                panic!()
            };
            assert!(!suggestions.is_empty() && suggestions.len() <= 3, "{name}");
        }
    }

    #[test]
    fn wrong_arity_says_what_the_preset_takes() {
        let msg = |s: &str| resolve(s).unwrap_err().to_string();
        assert_eq!(
            msg("indirect_object"),
            "preset `indirect_object` takes one object label, but 0 were given: \
             write `indirect_object:LABEL`"
        );
        assert!(msg("indirect_object:1,2").contains("but 2 were given"));
        assert!(msg("gi:1").contains("takes no arguments, but 1 was given: write `gi`"));
        assert!(msg("gi:").contains("takes no arguments"));
        assert!(msg("indirect_all_but_objects:1").contains(
            "two object labels, but 1 was given: write `indirect_all_but_objects:LABEL,LABEL`"
        ));
        assert!(msg("rgb_material").contains("one material label"));
        assert!(msg("rgb_material").contains("rgb_material:MATERIAL"));
        assert!(matches!(
            resolve("indirect_all_but_objects:1,2,3"),
            Err(PresetError::WrongArity { given: 3, .. })
        ));
    }

    #[test]
    fn bad_labels_are_rejected() {
        let msg = |s: &str| resolve(s).unwrap_err().to_string();
        assert!(
            msg("indirect_object:").contains("empty"),
            "{}",
            msg("indirect_object:")
        );
        assert!(msg("indirect_object:a'b").contains("`'`"));
        assert!(msg("indirect_all_but_objects:1,").contains("argument 2"));
        assert!(msg("rgb_material: ").contains("empty"));
        assert!(matches!(
            resolve("indirect_object:a\tb"),
            Err(PresetError::BadLabel { index: 1, .. })
        ));
        // The message repeats the usage.
        assert!(msg("indirect_object:'x'").contains("indirect_object:LABEL"));
    }
}
