//! From user input to named expressions: `EXPR[=name]`, `NAME[=name]` presets, LPE files.
//!
//! Layer names become EXR channel prefixes (`name.R`), so they are checked by
//! [`validate_layer_name`]: ASCII letters, digits, `_` and `-`, starting with a letter or
//! `_`, at most 64 characters, and not `beauty` (reserved for the beauty layer).
//!
//! Default names: a preset is named after itself (`indirect_object:floor` becomes
//! `indirect_object_floor`); an expression without a name is `lpe1`, `lpe2`, … in the order
//! given (command line first, then LPE file entries).
//!
//! An LPE file is TOML (or JSON, by the `.json` extension):
//!
//! ```toml
//! [[lpe]]
//! name = "direct_key"      # optional for presets
//! expr = "C<RD>L"          # or: preset = "gi"
//! lights = ["key"]         # optional light select
//! dialect = "osl"          # optional: vray (default) or osl
//! ```

use std::path::Path;

use crate::diag::{ParseError, Warning};
use crate::lpe::presets::{self, PresetError};
use crate::lpe::{Dialect, LpeSpec};

/// The name reserved for the beauty layer.
pub const BEAUTY: &str = "beauty";

/// Longest layer name accepted.
pub const MAX_NAME_LEN: usize = 64;

/// Why user input did not give a usable expression list.
#[derive(Debug, Clone, thiserror::Error)]
pub enum SpecError {
    #[error("expression `{name}`: {error}")]
    Parse { name: String, error: ParseError },
    #[error("{0}")]
    Preset(#[from] PresetError),
    #[error("layer name `{name}` {reason}")]
    BadName { name: String, reason: String },
    #[error("layer name `{name}` is used twice (give one of them another name with `=name`)")]
    Duplicate { name: String },
    #[error("{path}: {detail}")]
    File { path: String, detail: String },
    #[error("no expressions given (pass --lpe EXPR, --preset NAME or --lpe-file FILE)")]
    Empty,
}

/// Checks that `name` can prefix EXR channels (`name.R`): see the module documentation.
pub fn validate_layer_name(name: &str) -> Result<(), SpecError> {
    let bad = |reason: &str| {
        Err(SpecError::BadName {
            name: name.to_string(),
            reason: reason.to_string(),
        })
    };
    let Some(first) = name.chars().next() else {
        return bad("is empty");
    };
    if name.len() > MAX_NAME_LEN {
        return bad(&format!("is longer than {MAX_NAME_LEN} characters"));
    }
    if !(first.is_ascii_alphabetic() || first == '_') {
        return bad("must start with an ASCII letter or `_`");
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        return bad(&format!(
            "contains `{c}`: use only ASCII letters, digits, `_` and `-` (it becomes the EXR \
             channel prefix `{name}.R`)"
        ));
    }
    if name == BEAUTY {
        return bad("is reserved for the beauty layer");
    }
    Ok(())
}

/// A layer name made from a preset spec: `indirect_object:floor` → `indirect_object_floor`.
pub fn preset_layer_name(canonical: &str) -> String {
    let mut s: String = canonical
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if !s.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_') {
        s.insert(0, '_');
    }
    s.truncate(MAX_NAME_LEN);
    s
}

/// Splits `TEXT=name` at the last `=` outside single quotes (`=` is not LPE syntax, but
/// may occur inside a label).
pub fn split_name(arg: &str) -> (&str, Option<&str>) {
    let mut quoted = false;
    let mut at = None;
    for (i, c) in arg.char_indices() {
        match c {
            '\'' => quoted = !quoted,
            '=' if !quoted => at = Some(i),
            _ => {}
        }
    }
    match at {
        Some(i) => (&arg[..i], Some(&arg[i + 1..])),
        None => (arg, None),
    }
}

/// Where an expression came from.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExprSource {
    /// Expression text.
    Expr(String),
    /// A preset spec (`gi`, `indirect_object:floor`).
    Preset(String),
}

/// A named expression before parsing: what a layer records about itself.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NamedExpr {
    pub name: String,
    pub source: ExprSource,
    /// The expression text (a preset's expression for presets).
    pub text: String,
    pub dialect: Dialect,
    /// Light select (`None`: every light).
    pub lights: Option<Vec<String>>,
    /// The LPE file and entry (from 1) it came from, named in its errors.
    #[serde(skip)]
    pub origin: Option<(String, usize)>,
}

/// Builds named expressions, giving default names and checking them.
#[derive(Debug, Default)]
pub struct ExprList {
    pub items: Vec<NamedExpr>,
    unnamed: usize,
}

impl ExprList {
    pub fn new() -> ExprList {
        ExprList::default()
    }

    /// Adds expression text with an optional explicit name.
    pub fn add_expr(
        &mut self,
        text: &str,
        name: Option<&str>,
        dialect: Dialect,
        lights: Option<Vec<String>>,
    ) -> Result<(), SpecError> {
        let name = match name {
            Some(n) => {
                validate_layer_name(n)?;
                n.to_string()
            }
            None => {
                self.unnamed += 1;
                format!("lpe{}", self.unnamed)
            }
        };
        self.push(NamedExpr {
            name,
            source: ExprSource::Expr(text.to_string()),
            text: text.to_string(),
            dialect,
            lights,
            origin: None,
        })
    }

    /// Adds a preset (`gi`, `indirect_object:floor`) with an optional explicit name.
    /// Presets are written in the default dialect.
    pub fn add_preset(
        &mut self,
        spec: &str,
        name: Option<&str>,
        lights: Option<Vec<String>>,
    ) -> Result<(), SpecError> {
        let r = presets::resolve(spec)?;
        let name = match name {
            Some(n) => {
                validate_layer_name(n)?;
                n.to_string()
            }
            None => preset_layer_name(&r.name),
        };
        self.push(NamedExpr {
            name,
            source: ExprSource::Preset(r.name),
            text: r.expr,
            dialect: Dialect::VRay,
            lights,
            origin: None,
        })
    }

    /// Adds `EXPR[=name]` as given on the command line.
    pub fn add_expr_arg(
        &mut self,
        arg: &str,
        dialect: Dialect,
        lights: Option<Vec<String>>,
    ) -> Result<(), SpecError> {
        let (text, name) = split_name(arg);
        self.add_expr(text, name, dialect, lights)
    }

    /// Adds `NAME[=name]` as given on the command line.
    pub fn add_preset_arg(
        &mut self,
        arg: &str,
        lights: Option<Vec<String>>,
    ) -> Result<(), SpecError> {
        let (spec, name) = match arg.rsplit_once('=') {
            Some((s, n)) => (s, Some(n)),
            None => (arg, None),
        };
        self.add_preset(spec, name, lights)
    }

    /// Adds every entry of an LPE file. Entries without `lights` get `default_lights`;
    /// entries without `dialect` get `default_dialect`.
    pub fn add_file(
        &mut self,
        file: &LpeFile,
        path: &str,
        default_dialect: Dialect,
        default_lights: &Option<Vec<String>>,
    ) -> Result<(), SpecError> {
        for (i, e) in file.lpe.iter().enumerate() {
            let at = |detail: String| entry_error(path, i + 1, detail);
            // As on the command line, blank names are dropped (an entry's `lights = [""]`
            // is every light, like `lights = []`, whatever `--lights` says).
            let lights = match &e.lights {
                Some(names) => Some(light_select(names).unwrap_or_default()),
                None => default_lights.clone(),
            };
            let dialect = match e.dialect.as_deref() {
                None => default_dialect,
                Some("vray") => Dialect::VRay,
                Some("osl") => Dialect::Osl,
                Some(other) => {
                    return Err(at(format!(
                        "unknown dialect `{other}` (write `vray` or `osl`)"
                    )));
                }
            };
            let r = match (&e.expr, &e.preset) {
                (Some(x), None) => self.add_expr(x, e.name.as_deref(), dialect, lights),
                (None, Some(p)) => self.add_preset(p, e.name.as_deref(), lights),
                (Some(_), Some(_)) => {
                    return Err(at("give either `expr` or `preset`, not both".into()));
                }
                (None, None) => return Err(at("needs `expr = \"…\"` or `preset = \"…\"`".into())),
            };
            r.map_err(|err| at(err.to_string()))?;
            if let Some(x) = self.items.last_mut() {
                x.origin = Some((path.to_string(), i + 1));
            }
        }
        Ok(())
    }

    fn push(&mut self, x: NamedExpr) -> Result<(), SpecError> {
        if self.items.iter().any(|y| y.name == x.name) {
            return Err(SpecError::Duplicate { name: x.name });
        }
        self.items.push(x);
        Ok(())
    }

    /// Parses every expression. Parse warnings are returned with the expression's name.
    pub fn parse(&self) -> Result<(Vec<LpeSpec>, Vec<Warning>), SpecError> {
        if self.items.is_empty() {
            return Err(SpecError::Empty);
        }
        let mut specs = Vec::with_capacity(self.items.len());
        let mut warnings = Vec::new();
        for x in &self.items {
            let p = crate::lpe::parse::parse(&x.text, x.dialect).map_err(|error| {
                let e = SpecError::Parse {
                    name: x.name.clone(),
                    error,
                };
                match &x.origin {
                    Some((path, entry)) => entry_error(path, *entry, e.to_string()),
                    None => e,
                }
            })?;
            warnings.extend(p.warnings.into_iter().map(|w| Warning {
                span: None,
                message: format!("`{}` ({}): {w}", x.name, x.text),
                expression: None,
            }));
            specs.push(LpeSpec {
                name: x.name.clone(),
                expr: p.expr,
                lights: x.lights.clone(),
            });
        }
        Ok((specs, warnings))
    }
}

/// An error in entry `entry` (from 1) of the LPE file `path`.
fn entry_error(path: &str, entry: usize, detail: String) -> SpecError {
    SpecError::File {
        path: path.to_string(),
        detail: format!("entry {entry} ([[lpe]] number {entry}): {detail}"),
    }
}

/// A light select as given (`--lights`, an entry's `lights`): blank names are dropped and
/// spaces around names trimmed (`'key, fill'`); no name left is `None`, every light.
pub fn light_select(names: &[String]) -> Option<Vec<String>> {
    let names: Vec<String> = names
        .iter()
        .map(|n| n.trim())
        .filter(|n| !n.is_empty())
        .map(str::to_string)
        .collect();
    (!names.is_empty()).then_some(names)
}

/// An LPE file: a list of `[[lpe]]` entries.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LpeFile {
    #[serde(default)]
    pub lpe: Vec<LpeFileEntry>,
}

/// One `[[lpe]]` entry.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LpeFileEntry {
    pub name: Option<String>,
    pub expr: Option<String>,
    pub preset: Option<String>,
    pub lights: Option<Vec<String>>,
    pub dialect: Option<String>,
}

impl LpeFile {
    /// Parses TOML text (or JSON when `json`), naming `path` in errors.
    pub fn parse(text: &str, path: &str, json: bool) -> Result<LpeFile, SpecError> {
        let file: LpeFile = if json {
            serde_json::from_str(text).map_err(|e| SpecError::File {
                path: path.to_string(),
                detail: e.to_string(),
            })?
        } else {
            toml::from_str(text).map_err(|e| SpecError::File {
                path: path.to_string(),
                detail: e.to_string(),
            })?
        };
        if file.lpe.is_empty() {
            return Err(SpecError::File {
                path: path.to_string(),
                detail: "no [[lpe]] entries".into(),
            });
        }
        Ok(file)
    }

    /// Reads and parses a file (JSON if its extension is `.json`, else TOML).
    pub fn read(path: &Path) -> Result<LpeFile, SpecError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SpecError::File {
            path: shown.clone(),
            detail: format!("cannot read: {e}"),
        })?;
        let json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        LpeFile::parse(&text, &shown, json)
    }
}
