//! Scene loading: a documented subset of Mitsuba 3's XML scene format.
//!
//! [`load_scene`] parses a scene file (and the files it includes) into a [`SceneDesc`]: a
//! plain description of the sensor, integrator, BSDFs, shapes and emitters, with Mitsuba 3's
//! defaults filled in. Nothing is built here (no meshes are read, no BVH); the tracer does
//! that from the description.
//!
//! The subset, every parameter with its type and default, and what is an error or a warning
//! are listed in `docs/scene-reference.md`. In short:
//! - `scene` (with `version` 2.x or 3.x), `default` + `$name` substitution in every attribute
//!   value (`-D name=value` overrides), `include filename=…` (relative to the including
//!   file), `ref id=…` (a bsdf, as a shape's or `twosided`'s child; forward references work,
//!   as in Mitsuba);
//! - `integrator` `path`; `sensor` `perspective` with `film` `hdrfilm`, `rfilter` and `sampler`;
//! - shapes `rectangle`, `cube`, `sphere`, `disk`, `obj`, `ply`;
//! - bsdfs `diffuse`, `conductor`, `roughconductor`, `dielectric`, `roughdielectric`,
//!   `plastic`, `roughplastic`, `twosided`;
//! - emitters `area` (in a shape), `point`, `constant`.
//!
//! As in Mitsuba, a property or child that no plugin reads is an error naming it, with
//! file:line:column; only things that cannot change the image (an output pixel format, a
//! sampler's seed, …) are accepted with a warning.
//!
//! Labels (pathlog extension): a shape's, bsdf's or emitter's `lpe_label` string property is
//! its label in event strings; without it the `id` is used, and without an id a generated
//! name (`<plugin type>_<index>`, e.g. `diffuse_3`). An area emitter without `lpe_label` or
//! `id` takes its shape's label; an anonymous bsdf nested in a `twosided` takes the
//! `twosided`'s label.

use std::cell::RefCell;
use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

use glam::{DMat4, DVec3, Mat4, Vec3};

/// Deepest chain of `include`s (each file including the next) a scene may have.
const MAX_INCLUDE_DEPTH: usize = 32;

/// Where an element starts in a scene file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SrcLoc {
    pub file: PathBuf,
    pub line: u32,
    pub column: u32,
}

impl fmt::Display for SrcLoc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.file.display(), self.line, self.column)
    }
}

/// A scene file that could not be loaded. Prints as `file:line:col: message` (`file: message`
/// when there is no position, e.g. an unreadable top-level file).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneError {
    pub file: PathBuf,
    pub line: u32,
    pub column: u32,
    pub message: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}: {}", self.file.display(), self.message)
        } else {
            write!(
                f,
                "{}:{}:{}: {}",
                self.file.display(),
                self.line,
                self.column,
                self.message
            )
        }
    }
}

impl std::error::Error for SceneError {}

impl SceneError {
    fn at(loc: &SrcLoc, message: impl Into<String>) -> SceneError {
        SceneError {
            file: loc.file.clone(),
            line: loc.line,
            column: loc.column,
            message: message.into(),
        }
    }
}

/// A parsed scene, with Mitsuba 3's defaults filled in.
#[derive(Debug, Clone)]
pub struct SceneDesc {
    /// The top-level scene file, as given.
    pub source: PathBuf,
    pub sensor: SensorDesc,
    pub integrator: IntegratorDesc,
    /// Every bsdf of the scene: top-level ones, ones nested in shapes and in `twosided`.
    pub bsdfs: Vec<BsdfDesc>,
    pub shapes: Vec<ShapeDesc>,
    /// Scene-level emitters (`point`, `constant`); area emitters live on their shape.
    pub emitters: Vec<EmitterDesc>,
    /// `file:line: …` for things that were ignored and cannot change the image.
    pub warnings: Vec<String>,
}

/// The axis `fov` is measured along (Mitsuba's `fov_axis`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FovAxis {
    X,
    Y,
    /// The smaller image axis.
    Smaller,
    /// The larger image axis.
    Larger,
    Diagonal,
}

/// A `perspective` sensor.
#[derive(Debug, Clone)]
pub struct SensorDesc {
    /// Field of view in degrees along `fov_axis` (from `focal_length` when `fov` is absent).
    pub fov: f32,
    pub fov_axis: FovAxis,
    pub near_clip: f32,
    pub far_clip: f32,
    /// Camera to world; the camera looks along its +z, +y up (Mitsuba's convention).
    pub to_world: Mat4,
    pub film: FilmDesc,
    pub sample_count: u32,
    pub at: SrcLoc,
}

impl SensorDesc {
    /// The horizontal field of view in degrees, converted from `fov`/`fov_axis` exactly as
    /// Mitsuba's `parse_fov` does (aspect = width / height).
    pub fn x_fov(&self) -> f32 {
        let aspect = self.film.width as f64 / self.film.height as f64;
        let fov = self.fov as f64;
        let axis = match self.fov_axis {
            FovAxis::Smaller if aspect > 1.0 => FovAxis::Y,
            FovAxis::Smaller => FovAxis::X,
            FovAxis::Larger if aspect > 1.0 => FovAxis::X,
            FovAxis::Larger => FovAxis::Y,
            a => a,
        };
        let x = match axis {
            FovAxis::Y => 2.0 * ((fov.to_radians() / 2.0).tan() * aspect).atan(),
            FovAxis::Diagonal => {
                let diagonal = 2.0 * (fov.to_radians() / 2.0).tan();
                let width = diagonal / (1.0 + 1.0 / (aspect * aspect)).sqrt();
                2.0 * (width / 2.0).atan()
            }
            _ => fov.to_radians(),
        };
        x.to_degrees() as f32
    }
}

/// An `hdrfilm`.
#[derive(Debug, Clone)]
pub struct FilmDesc {
    pub width: u32,
    pub height: u32,
    pub filter: FilterDesc,
}

/// The reconstruction filter. Only the box filter is supported; others load as box with a
/// warning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FilterDesc {
    Box,
}

/// The `path` integrator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IntegratorDesc {
    /// Longest path in vertices as Mitsuba counts them (1 = emitters seen directly,
    /// 2 = direct lighting); -1 = unbounded.
    pub max_depth: i32,
    /// Depth at which Russian roulette starts.
    pub rr_depth: i32,
    /// Emitters seen directly by the camera are black.
    pub hide_emitters: bool,
}

impl Default for IntegratorDesc {
    fn default() -> Self {
        IntegratorDesc {
            max_depth: -1,
            rr_depth: 5,
            hide_emitters: false,
        }
    }
}

/// Microfacet normal distribution of the rough bsdfs (Mitsuba's default is Beckmann).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Distribution {
    Beckmann,
    Ggx,
}

/// A bsdf.
#[derive(Debug, Clone)]
pub struct BsdfDesc {
    pub id: Option<String>,
    /// The material label in event strings.
    pub label: String,
    pub kind: BsdfKind,
    pub at: SrcLoc,
}

/// The bsdfs of the subset, with Mitsuba 3's parameters (defaults in parentheses; colours are
/// linear RGB). Full table: `docs/scene-reference.md`.
#[derive(Debug, Clone, PartialEq)]
pub enum BsdfKind {
    /// `diffuse`: reflectance (default 0.5).
    Diffuse { reflectance: Vec3 },
    /// `conductor`: smooth metal; eta (default 0), k (default 1) (= Mitsuba's `material="none"`, a perfect
    /// mirror), specular_reflectance (default 1).
    Conductor {
        eta: Vec3,
        k: Vec3,
        specular_reflectance: Vec3,
    },
    /// `roughconductor`: as `Conductor` with microfacet roughness alpha_u = alpha_v (default 0.1)
    /// and distribution (default Beckmann).
    RoughConductor {
        alpha_u: f32,
        alpha_v: f32,
        distribution: Distribution,
        eta: Vec3,
        k: Vec3,
        specular_reflectance: Vec3,
    },
    /// `dielectric`: smooth glass; int_ior (default bk7 = 1.5046), ext_ior (default air = 1.000277),
    /// specular_reflectance, specular_transmittance (default 1).
    Dielectric {
        int_ior: f32,
        ext_ior: f32,
        specular_reflectance: Vec3,
        specular_transmittance: Vec3,
    },
    /// `roughdielectric`: as `Dielectric` with alpha_u = alpha_v (default 0.1), distribution
    /// (default Beckmann).
    RoughDielectric {
        alpha_u: f32,
        alpha_v: f32,
        distribution: Distribution,
        int_ior: f32,
        ext_ior: f32,
        specular_reflectance: Vec3,
        specular_transmittance: Vec3,
    },
    /// `plastic`: diffuse base under a smooth dielectric coat; diffuse_reflectance (default 0.5),
    /// specular_reflectance (default 1), int_ior (default polypropylene = 1.49), ext_ior (default air), nonlinear
    /// (default false).
    Plastic {
        diffuse_reflectance: Vec3,
        specular_reflectance: Vec3,
        int_ior: f32,
        ext_ior: f32,
        nonlinear: bool,
    },
    /// `roughplastic`: as `Plastic` with an isotropic rough coat, alpha (default 0.1), distribution
    /// (default Beckmann).
    RoughPlastic {
        alpha: f32,
        distribution: Distribution,
        diffuse_reflectance: Vec3,
        specular_reflectance: Vec3,
        int_ior: f32,
        ext_ior: f32,
        nonlinear: bool,
    },
    /// `twosided`: the same bsdf on both sides.
    TwoSided {
        /// Index into [`SceneDesc::bsdfs`].
        inner: usize,
    },
}

/// A shape.
#[derive(Debug, Clone)]
pub struct ShapeDesc {
    pub id: Option<String>,
    /// The object label in event strings.
    pub label: String,
    pub kind: ShapeKind,
    pub to_world: Mat4,
    pub flip_normals: bool,
    /// `obj`/`ply` only: shade with the triangles' own normals, ignoring (or not computing)
    /// vertex normals (Mitsuba's `face_normals`). Always false for the built-in shapes.
    pub face_normals: bool,
    /// Index into [`SceneDesc::bsdfs`]; `None` = Mitsuba's default, diffuse with
    /// reflectance 0.5, or 0 (black) for a shape with an area emitter.
    pub bsdf: Option<usize>,
    pub emitter: Option<EmitterDesc>,
    pub at: SrcLoc,
}

/// Shape geometry in object space (before `to_world`).
#[derive(Debug, Clone, PartialEq)]
pub enum ShapeKind {
    /// The square [-1, 1]² in the plane z = 0, normal +z.
    Rectangle,
    /// The cube [-1, 1]³, normals outwards.
    Cube,
    /// A sphere; the full transform is `to_world · translate(center) · scale(radius)`, as
    /// Mitsuba's.
    Sphere { center: Vec3, radius: f32 },
    /// The unit disk in the plane z = 0, normal +z.
    Disk,
    /// A Wavefront OBJ mesh; the path is resolved against the file that names it.
    Obj { path: PathBuf },
    /// A PLY mesh; the path is resolved against the file that names it.
    Ply { path: PathBuf },
}

/// An emitter.
#[derive(Debug, Clone)]
pub struct EmitterDesc {
    pub id: Option<String>,
    /// The light name in event strings.
    pub label: String,
    pub kind: EmitterKind,
    pub at: SrcLoc,
}

#[derive(Debug, Clone, PartialEq)]
pub enum EmitterKind {
    /// An isotropic point light; intensity in W/sr (per RGB channel).
    Point { position: Vec3, intensity: Vec3 },
    /// Uniform radiance from every direction at infinity.
    Constant { radiance: Vec3 },
    /// One-sided emission from the front of its shape.
    Area { radiance: Vec3 },
}

/// Mitsuba's table of named indices of refraction (`ior.h`), checked against Mitsuba 3.9.
pub const NAMED_IORS: &[(&str, f32)] = &[
    ("vacuum", 1.0),
    ("helium", 1.000036),
    ("hydrogen", 1.000132),
    ("air", 1.000277),
    ("carbon dioxide", 1.00045),
    ("water", 1.3330),
    ("acetone", 1.36),
    ("ethanol", 1.361),
    ("carbon tetrachloride", 1.461),
    ("glycerol", 1.4729),
    ("benzene", 1.501),
    ("silicone oil", 1.52045),
    ("bromine", 1.661),
    ("water ice", 1.31),
    ("fused quartz", 1.458),
    ("pyrex", 1.470),
    ("acrylic glass", 1.49),
    ("polypropylene", 1.49),
    ("bk7", 1.5046),
    ("sodium chloride", 1.544),
    ("amber", 1.55),
    ("pet", 1.5750),
    ("diamond", 2.419),
];

/// The IOR of a name in [`NAMED_IORS`] (case-insensitive).
pub fn named_ior(name: &str) -> Option<f32> {
    let lower = name.to_ascii_lowercase();
    NAMED_IORS
        .iter()
        .find(|(n, _)| *n == lower)
        .map(|&(_, v)| v)
}

/// Loads a scene file. `defines` are `-D name=value` overrides of the scene's `<default>`s
/// (they also define parameters that have no `<default>`).
pub fn load_scene(path: &Path, defines: &[(String, String)]) -> Result<SceneDesc, SceneError> {
    let mut loader = Loader {
        params: defines.iter().cloned().collect(),
        used_params: RefCell::new(HashSet::new()),
        include_stack: Vec::new(),
        ids: HashMap::new(),
        bsdfs: Vec::new(),
        shapes: Vec::new(),
        emitters: Vec::new(),
        warnings: Vec::new(),
        sensor: None,
        integrator: None,
        pending: Vec::new(),
    };
    let top = SrcLoc {
        file: path.to_path_buf(),
        line: 0,
        column: 0,
    };
    loader.load_file(path, &top)?;
    for (name, value) in defines {
        if !loader.used_params.borrow().contains(name) {
            loader.warnings.push(format!(
                "{}: -D {name}={value}: the scene never uses ${name}",
                path.display()
            ));
        }
    }
    loader.finish(path)
}

// ---------------------------------------------------------------------------------------
// Loader state
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ObjKind {
    Bsdf,
    Shape,
    Emitter,
    Sensor,
}

impl ObjKind {
    fn name(self) -> &'static str {
        match self {
            ObjKind::Bsdf => "bsdf",
            ObjKind::Shape => "shape",
            ObjKind::Emitter => "emitter",
            ObjKind::Sensor => "sensor",
        }
    }
}

/// A `ref` resolved after every file is read (forward references are allowed).
enum Fixup {
    ShapeBsdf { shape: usize },
    TwoSidedInner { bsdf: usize },
}

struct PendingRef {
    id: String,
    at: SrcLoc,
    fixup: Fixup,
}

struct Loader {
    params: HashMap<String, String>,
    /// Parameter names substituted so far (to warn about unused `-D`s).
    used_params: RefCell<HashSet<String>>,
    include_stack: Vec<PathBuf>,
    ids: HashMap<String, (ObjKind, usize, SrcLoc)>,
    bsdfs: Vec<BsdfDesc>,
    shapes: Vec<ShapeDesc>,
    emitters: Vec<EmitterDesc>,
    warnings: Vec<String>,
    sensor: Option<SensorDesc>,
    integrator: Option<(IntegratorDesc, SrcLoc)>,
    pending: Vec<PendingRef>,
}

/// One open file.
struct FileCx<'a, 'input> {
    path: &'a Path,
    doc: &'a roxmltree::Document<'input>,
}

type Node<'a, 'input> = roxmltree::Node<'a, 'input>;

impl FileCx<'_, '_> {
    fn loc(&self, pos: usize) -> SrcLoc {
        let p = self.doc.text_pos_at(pos);
        SrcLoc {
            file: self.path.to_path_buf(),
            line: p.row,
            column: p.col,
        }
    }

    fn node_loc(&self, node: Node) -> SrcLoc {
        self.loc(node.range().start)
    }

    fn dir(&self) -> PathBuf {
        self.path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."))
    }
}

/// The sRGB colour of Mitsuba 3's D65 illuminant spectrum at unit scale, as its RGB variants
/// (`scalar_rgb`, `llvm_ad_rgb`; mitsuba 3.9.1) give an emitter's `<spectrum value="1"/>`.
pub const D65_SRGB: Vec3 = Vec3::new(1.204_793_9, 0.948_291, 0.908_916_06);

fn err(loc: &SrcLoc, msg: impl Into<String>) -> SceneError {
    SceneError::at(loc, msg)
}

impl Loader {
    fn warn(&mut self, loc: &SrcLoc, msg: impl fmt::Display) {
        self.warnings
            .push(format!("{}:{}: {}", loc.file.display(), loc.line, msg));
    }

    /// The value of an attribute after `$name` substitution.
    fn attr(
        &self,
        cx: &FileCx,
        node: Node,
        name: &str,
    ) -> Result<Option<(String, SrcLoc)>, SceneError> {
        let Some(a) = node.attributes().find(|a| a.name() == name) else {
            return Ok(None);
        };
        let loc = cx.loc(a.range().start);
        let value = self.substitute(a.value(), &loc)?;
        Ok(Some((value, loc)))
    }

    fn required_attr(
        &self,
        cx: &FileCx,
        node: Node,
        name: &str,
    ) -> Result<(String, SrcLoc), SceneError> {
        self.attr(cx, node, name)?.ok_or_else(|| {
            err(
                &cx.node_loc(node),
                format!(
                    "<{}> is missing its required attribute \"{name}\"",
                    node.tag_name().name()
                ),
            )
        })
    }

    fn substitute(&self, value: &str, loc: &SrcLoc) -> Result<String, SceneError> {
        if !value.contains('$') {
            return Ok(value.to_string());
        }
        let mut out = String::new();
        let mut rest = value;
        while let Some(i) = rest.find('$') {
            out.push_str(&rest[..i]);
            let after = &rest[i + 1..];
            let len = after
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(after.len());
            let name = &after[..len];
            if name.is_empty() {
                return Err(err(
                    loc,
                    format!("`$` without a parameter name in \"{value}\""),
                ));
            }
            self.used_params.borrow_mut().insert(name.to_string());
            match self.params.get(name) {
                Some(v) => out.push_str(v),
                None => {
                    let mut known: Vec<&str> = self.params.keys().map(String::as_str).collect();
                    known.sort_unstable();
                    let known = if known.is_empty() {
                        "none".to_string()
                    } else {
                        known.join(", ")
                    };
                    return Err(err(
                        loc,
                        format!(
                            "undefined parameter ${name} (declare it with <default name=\"{name}\" value=\"…\"/> before use, or pass -D {name}=…; defined: {known})"
                        ),
                    ));
                }
            }
            rest = &after[len..];
        }
        out.push_str(rest);
        Ok(out)
    }

    fn check_attributes(
        &self,
        cx: &FileCx,
        node: Node,
        allowed: &[&str],
    ) -> Result<(), SceneError> {
        for a in node.attributes() {
            if !allowed.contains(&a.name()) {
                return Err(err(
                    &cx.loc(a.range().start),
                    format!(
                        "unexpected attribute \"{}\" in <{}> (allowed: {})",
                        a.name(),
                        node.tag_name().name(),
                        allowed.join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }

    fn register_id(
        &mut self,
        id: &str,
        kind: ObjKind,
        index: usize,
        loc: &SrcLoc,
    ) -> Result<(), SceneError> {
        if let Some((_, _, prev)) = self.ids.get(id) {
            return Err(err(
                loc,
                format!("duplicate id \"{id}\" (first declared at {prev})"),
            ));
        }
        self.ids.insert(id.to_string(), (kind, index, loc.clone()));
        Ok(())
    }

    // -----------------------------------------------------------------------------------
    // Files and the scene element
    // -----------------------------------------------------------------------------------

    fn load_file(&mut self, path: &Path, from: &SrcLoc) -> Result<(), SceneError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            if from.line == 0 {
                SceneError {
                    file: path.to_path_buf(),
                    line: 0,
                    column: 0,
                    message: format!("cannot read scene file: {e}"),
                }
            } else {
                err(
                    from,
                    format!("cannot read included file {}: {e}", path.display()),
                )
            }
        })?;
        let doc = roxmltree::Document::parse(&text).map_err(|e| {
            let p = e.pos();
            // roxmltree puts the end of a truncated file at 1:1: name the file's end.
            let (line, column) = if matches!(e, roxmltree::Error::UnexpectedEndOfStream) {
                let last = text.rsplit('\n').next().unwrap_or_default();
                (
                    text.matches('\n').count() as u32 + 1,
                    last.chars().count() as u32 + 1,
                )
            } else {
                (p.row, p.col)
            };
            SceneError {
                file: path.to_path_buf(),
                line,
                column,
                message: format!("XML syntax error: {e}"),
            }
        })?;
        let cx = FileCx { path, doc: &doc };
        let root = doc.root_element();
        if root.tag_name().name() != "scene" {
            return Err(err(
                &cx.node_loc(root),
                format!(
                    "the root element must be <scene>, found <{}>",
                    root.tag_name().name()
                ),
            ));
        }
        self.check_attributes(&cx, root, &["version"])?;
        let (version, vloc) = self.attr(&cx, root, "version")?.ok_or_else(|| {
            err(
                &cx.node_loc(root),
                "missing version attribute in <scene> (e.g. version=\"3.0.0\")",
            )
        })?;
        let major = version
            .split('.')
            .next()
            .and_then(|m| m.trim().parse::<u32>().ok());
        match major {
            Some(2) | Some(3) => {}
            _ => {
                return Err(err(
                    &vloc,
                    format!(
                        "unsupported scene version \"{version}\": pathlog reads the Mitsuba 2/3 format (version 2.x or 3.x)"
                    ),
                ));
            }
        }
        for child in element_children(&cx, root)? {
            self.scene_child(&cx, child)?;
        }
        Ok(())
    }

    fn scene_child(&mut self, cx: &FileCx, node: Node) -> Result<(), SceneError> {
        let loc = cx.node_loc(node);
        match node.tag_name().name() {
            "default" => {
                self.check_attributes(cx, node, &["name", "value"])?;
                let (name, _) = self.required_attr(cx, node, "name")?;
                let (value, _) = self.required_attr(cx, node, "value")?;
                self.params.entry(name).or_insert(value);
                Ok(())
            }
            "include" => {
                self.check_attributes(cx, node, &["filename"])?;
                let (file, floc) = self.required_attr(cx, node, "filename")?;
                let path = cx.dir().join(&file);
                let canonical = path.canonicalize().map_err(|e| {
                    err(
                        &floc,
                        format!(
                            "cannot read included file \"{file}\" (resolved to {}): {e}",
                            path.display()
                        ),
                    )
                })?;
                if self.include_stack.contains(&canonical) {
                    return Err(err(
                        &floc,
                        format!("recursive include of \"{file}\" ({})", path.display()),
                    ));
                }
                if self.include_stack.len() > MAX_INCLUDE_DEPTH {
                    return Err(err(
                        &floc,
                        format!(
                            "includes nested more than {MAX_INCLUDE_DEPTH} deep, at \"{file}\" ({})",
                            path.display()
                        ),
                    ));
                }
                let own = cx.path.canonicalize().ok();
                if own.as_ref() == Some(&canonical) {
                    return Err(err(&floc, format!("file includes itself: \"{file}\"")));
                }
                if let Some(own) = own {
                    if self.include_stack.is_empty() {
                        self.include_stack.push(own);
                    }
                }
                self.include_stack.push(canonical);
                let r = self.load_file(&path, &floc);
                self.include_stack.pop();
                r
            }
            "integrator" => {
                if let Some((_, prev)) = &self.integrator {
                    return Err(err(
                        &loc,
                        format!("a second <integrator> (the first is at {prev})"),
                    ));
                }
                let integ = self.integrator(cx, node)?;
                self.integrator = Some((integ, loc));
                Ok(())
            }
            "sensor" => {
                if let Some(prev) = &self.sensor {
                    return Err(err(
                        &loc,
                        format!(
                            "a second <sensor> (the first is at {}); pathlog renders one sensor",
                            prev.at
                        ),
                    ));
                }
                let s = self.sensor(cx, node)?;
                self.sensor = Some(s);
                Ok(())
            }
            "bsdf" => self.bsdf(cx, node, None).map(|_| ()),
            "shape" => self.shape(cx, node),
            "emitter" => {
                let e = self.emitter(cx, node, None)?;
                if let EmitterKind::Area { .. } = e.kind {
                    return Err(err(
                        &loc,
                        "an area emitter must be nested in the <shape> it emits from",
                    ));
                }
                if let EmitterKind::Constant { .. } = e.kind
                    && let Some(first) = self
                        .emitters
                        .iter()
                        .find(|f| matches!(f.kind, EmitterKind::Constant { .. }))
                {
                    return Err(err(
                        &loc,
                        format!(
                            "a second constant emitter (the first is at {}:{}): only one \
                             environment emitter per scene, as in Mitsuba 3, which refuses the \
                             scene (give the sum of their radiances to one)",
                            first.at.file.display(),
                            first.at.line
                        ),
                    ));
                }
                let index = self.emitters.len();
                if let Some(id) = e.id.clone() {
                    self.register_id(&id, ObjKind::Emitter, index, &loc)?;
                }
                self.emitters.push(e);
                Ok(())
            }
            other => Err(err(
                &loc,
                format!(
                    "unsupported element <{other}> in <scene> (supported: default, include, integrator, sensor, bsdf, shape, emitter)"
                ),
            )),
        }
    }

    fn finish(mut self, path: &Path) -> Result<SceneDesc, SceneError> {
        for p in std::mem::take(&mut self.pending) {
            let index = match self.ids.get(&p.id) {
                Some((ObjKind::Bsdf, index, _)) => *index,
                Some((kind, _, prev)) => {
                    return Err(err(
                        &p.at,
                        format!(
                            "<ref id=\"{}\"> names a {} (declared at {prev}), but a bsdf is expected here",
                            p.id,
                            kind.name()
                        ),
                    ));
                }
                None => {
                    let mut known: Vec<&str> = self
                        .ids
                        .iter()
                        .filter(|(_, (k, _, _))| *k == ObjKind::Bsdf)
                        .map(|(n, _)| n.as_str())
                        .collect();
                    known.sort_unstable();
                    let hint = match strsim_nearest(&p.id, &known) {
                        Some(n) => format!("; did you mean \"{n}\"?"),
                        None => String::new(),
                    };
                    return Err(err(
                        &p.at,
                        format!("<ref id=\"{}\">: no bsdf has this id{hint}", p.id),
                    ));
                }
            };
            match p.fixup {
                Fixup::ShapeBsdf { shape } => self.shapes[shape].bsdf = Some(index),
                Fixup::TwoSidedInner { bsdf } => {
                    if matches!(self.bsdfs[index].kind, BsdfKind::TwoSided { .. }) {
                        return Err(err(
                            &p.at,
                            "a twosided bsdf cannot contain another twosided",
                        ));
                    }
                    self.bsdfs[bsdf].kind = BsdfKind::TwoSided { inner: index };
                }
            }
        }
        let sensor = self.sensor.ok_or_else(|| SceneError {
            file: path.to_path_buf(),
            line: 0,
            column: 0,
            message: "the scene has no <sensor> (pathlog needs one perspective sensor)".into(),
        })?;
        Ok(SceneDesc {
            source: path.to_path_buf(),
            sensor,
            integrator: self.integrator.map(|(i, _)| i).unwrap_or_default(),
            bsdfs: self.bsdfs,
            shapes: self.shapes,
            emitters: self.emitters,
            warnings: self.warnings,
        })
    }

    // -----------------------------------------------------------------------------------
    // Plugins
    // -----------------------------------------------------------------------------------

    /// Reads a plugin element: its type, id and properties; nested objects are returned
    /// for the caller to consume.
    fn plugin<'a, 'input>(
        &self,
        cx: &FileCx<'_, 'input>,
        node: Node<'a, 'input>,
    ) -> Result<Plugin<'a, 'input>, SceneError> {
        self.check_attributes(cx, node, &["type", "id", "name"])?;
        let (ty, _) = self.required_attr(cx, node, "type")?;
        let id = self.attr(cx, node, "id")?.map(|(v, _)| v);
        let mut plugin = Plugin {
            element: node.tag_name().name().to_string(),
            ty,
            id,
            at: cx.node_loc(node),
            props: Vec::new(),
            children: Vec::new(),
        };
        for child in element_children(cx, node)? {
            let name = child.tag_name().name();
            let cloc = cx.node_loc(child);
            let value = match name {
                "float" | "integer" | "boolean" | "string" | "rgb" | "spectrum" | "point"
                | "vector" => self.property(cx, child, name)?,
                "transform" => {
                    self.check_attributes(cx, child, &["name"])?;
                    PropValue::Transform(self.transform(cx, child)?)
                }
                "bsdf" | "shape" | "emitter" | "sensor" | "film" | "rfilter" | "sampler"
                | "integrator" | "ref" => {
                    plugin.children.push(child);
                    continue;
                }
                other => {
                    return Err(err(
                        &cloc,
                        format!(
                            "unsupported element <{other}> in <{} type=\"{}\"> (pathlog's subset has no textures, media or volumes; see docs/scene-reference.md)",
                            plugin.element, plugin.ty
                        ),
                    ));
                }
            };
            let (pname, _) = self.required_attr(cx, child, "name")?;
            if let Some(prev) = plugin.props.iter().find(|p| p.name == pname) {
                return Err(err(
                    &cloc,
                    format!(
                        "property \"{pname}\" was specified twice (first at line {})",
                        prev.at.line
                    ),
                ));
            }
            plugin.props.push(Prop {
                name: pname,
                value,
                at: cloc,
                used: false,
            });
        }
        Ok(plugin)
    }

    fn property(&self, cx: &FileCx, node: Node, tag: &str) -> Result<PropValue, SceneError> {
        let allowed: &[&str] = match tag {
            "point" | "vector" => &["name", "value", "x", "y", "z"],
            "spectrum" => &["name", "value", "filename"],
            _ => &["name", "value"],
        };
        self.check_attributes(cx, node, allowed)?;
        if tag == "spectrum" {
            if let Some((_, floc)) = self.attr(cx, node, "filename")? {
                return Err(err(
                    &floc,
                    "spectrum from a file is not supported: only a constant spectrum (value=\"0.5\")",
                ));
            }
        }
        if tag == "point" || tag == "vector" {
            let v = self.vec3_attrs(cx, node, None)?;
            return Ok(if tag == "point" {
                PropValue::Point(v)
            } else {
                PropValue::Vector(v)
            });
        }
        let (value, vloc) = self.required_attr(cx, node, "value")?;
        Ok(match tag {
            "float" => PropValue::Float(parse_f64(&value, &vloc)?),
            "integer" => {
                PropValue::Integer(value.trim().parse::<i64>().map_err(|_| {
                    err(&vloc, format!("could not parse integer value \"{value}\""))
                })?)
            }
            "boolean" => PropValue::Boolean(match value.trim().to_ascii_lowercase().as_str() {
                "true" => true,
                "false" => false,
                _ => {
                    return Err(err(
                        &vloc,
                        format!(
                            "could not parse boolean value \"{value}\" (must be \"true\" or \"false\")"
                        ),
                    ));
                }
            }),
            "string" => PropValue::String(value),
            "rgb" => {
                let v = parse_list(&value, &vloc)?;
                match v.as_slice() {
                    [s] => PropValue::Rgb(DVec3::splat(*s)),
                    [r, g, b] => PropValue::Rgb(DVec3::new(*r, *g, *b)),
                    _ => {
                        return Err(err(
                            &vloc,
                            format!(
                                "could not parse RGB value \"{value}\" (expected \"r, g, b\" or a single value)"
                            ),
                        ));
                    }
                }
            }
            _ => {
                // spectrum
                if value.contains(':') {
                    return Err(err(
                        &vloc,
                        format!(
                            "spectrum \"{value}\": only a constant spectrum (a single value) is supported"
                        ),
                    ));
                }
                let v = parse_list(&value, &vloc)?;
                match v.as_slice() {
                    [s] => PropValue::Spectrum(*s),
                    _ => {
                        return Err(err(
                            &vloc,
                            format!(
                                "spectrum \"{value}\": only a constant spectrum (a single value) is supported"
                            ),
                        ));
                    }
                }
            }
        })
    }

    /// A vector from `value="x, y, z"` or `x`/`y`/`z` attributes. With `defaults`, missing
    /// components take them (translate, scale, rotate); without, all three are required
    /// (point, vector).
    fn vec3_attrs(
        &self,
        cx: &FileCx,
        node: Node,
        defaults: Option<f64>,
    ) -> Result<DVec3, SceneError> {
        let value = self.attr(cx, node, "value")?;
        let comps = [
            self.attr(cx, node, "x")?,
            self.attr(cx, node, "y")?,
            self.attr(cx, node, "z")?,
        ];
        let tag = node.tag_name().name();
        if let Some((value, vloc)) = value {
            if comps.iter().any(Option::is_some) {
                return Err(err(
                    &vloc,
                    format!("<{tag}> takes either value=\"x, y, z\" or x/y/z attributes, not both"),
                ));
            }
            let v = parse_list(&value, &vloc)?;
            return match v.as_slice() {
                [s] if tag == "scale" => Ok(DVec3::splat(*s)),
                [x, y, z] => Ok(DVec3::new(*x, *y, *z)),
                _ => Err(err(
                    &vloc,
                    format!("<{tag}> value \"{value}\": expected three numbers \"x, y, z\""),
                )),
            };
        }
        let mut out = [0.0; 3];
        for (i, c) in comps.iter().enumerate() {
            out[i] = match (c, defaults) {
                (Some((s, l)), _) => parse_f64(s, l)?,
                (None, Some(d)) => d,
                (None, None) => {
                    return Err(err(
                        &cx.node_loc(node),
                        format!(
                            "<{tag}> needs value=\"x, y, z\" or all of the x, y, z attributes (missing \"{}\")",
                            ["x", "y", "z"][i]
                        ),
                    ));
                }
            };
        }
        Ok(DVec3::from_array(out))
    }

    fn transform(&self, cx: &FileCx, node: Node) -> Result<DMat4, SceneError> {
        let mut m = DMat4::IDENTITY;
        for op in element_children(cx, node)? {
            let oloc = cx.node_loc(op);
            let t = match op.tag_name().name() {
                "translate" => {
                    self.check_attributes(cx, op, &["x", "y", "z", "value"])?;
                    DMat4::from_translation(self.vec3_attrs(cx, op, Some(0.0))?)
                }
                "scale" => {
                    self.check_attributes(cx, op, &["x", "y", "z", "value"])?;
                    DMat4::from_scale(self.vec3_attrs(cx, op, Some(1.0))?)
                }
                "rotate" => {
                    self.check_attributes(cx, op, &["x", "y", "z", "value", "angle"])?;
                    let angle = match self.attr(cx, op, "angle")? {
                        Some((a, l)) => parse_f64(&a, &l)?,
                        None => 0.0,
                    };
                    let axis = self.vec3_attrs(cx, op, Some(0.0))?;
                    if axis.length_squared() == 0.0 {
                        return Err(err(
                            &oloc,
                            "<rotate> needs a non-zero axis (x, y, z or value)",
                        ));
                    }
                    DMat4::from_axis_angle(axis.normalize(), angle.to_radians())
                }
                "matrix" => {
                    self.check_attributes(cx, op, &["value"])?;
                    let (value, vloc) = self.required_attr(cx, op, "value")?;
                    let v = parse_list(&value, &vloc)?;
                    match v.len() {
                        16 => DMat4::from_cols_slice(&v).transpose(),
                        9 => {
                            let m3 = glam::DMat3::from_cols_slice(&v).transpose();
                            DMat4::from_mat3(m3)
                        }
                        n => {
                            return Err(err(
                                &vloc,
                                format!(
                                    "<matrix> needs 16 (4×4) or 9 (3×3) values in row-major order, found {n}"
                                ),
                            ));
                        }
                    }
                }
                "lookat" => {
                    self.check_attributes(cx, op, &["origin", "target", "up"])?;
                    let get = |name: &str| -> Result<Option<DVec3>, SceneError> {
                        match self.attr(cx, op, name)? {
                            None => Ok(None),
                            Some((s, l)) => {
                                let v = parse_list(&s, &l)?;
                                match v.as_slice() {
                                    [x, y, z] => Ok(Some(DVec3::new(*x, *y, *z))),
                                    _ => Err(err(
                                        &l,
                                        format!(
                                            "<lookat> {name}=\"{s}\": expected three numbers \"x, y, z\""
                                        ),
                                    )),
                                }
                            }
                        }
                    };
                    let missing = |name: &str| {
                        err(
                            &oloc,
                            format!("<lookat> is missing its required attribute \"{name}\""),
                        )
                    };
                    let origin = get("origin")?.ok_or_else(|| missing("origin"))?;
                    let target = get("target")?.ok_or_else(|| missing("target"))?;
                    let up = get("up")?;
                    look_at(origin, target, up).ok_or_else(|| {
                        err(&oloc, "<lookat>: degenerate (target equals origin, or up is parallel to the view direction)")
                    })?
                }
                other => {
                    return Err(err(
                        &oloc,
                        format!(
                            "unsupported element <{other}> in <transform> (supported: translate, rotate, scale, matrix, lookat)"
                        ),
                    ));
                }
            };
            // Mitsuba applies each new operation after the previous ones.
            m = t * m;
        }
        Ok(m)
    }

    fn label(
        &self,
        plugin: &mut Plugin,
        fallback: impl FnOnce() -> String,
    ) -> Result<String, SceneError> {
        let (label, at) = match plugin.take("lpe_label") {
            Some(p) => match &p.value {
                PropValue::String(s) => (s.clone(), p.at.clone()),
                other => return Err(wrong_type(p, "string", other)),
            },
            None => match &plugin.id {
                Some(id) => (id.clone(), plugin.at.clone()),
                None => (fallback(), plugin.at.clone()),
            },
        };
        if label.is_empty() || label.contains('\'') {
            return Err(err(
                &at,
                format!(
                    "label \"{label}\" cannot be used in light path expressions (it must be non-empty and contain no `'`)"
                ),
            ));
        }
        Ok(label)
    }

    fn integrator(&mut self, cx: &FileCx, node: Node) -> Result<IntegratorDesc, SceneError> {
        let mut p = self.plugin(cx, node)?;
        if p.ty != "path" {
            return Err(unknown_type(&p, &["path"]));
        }
        let d = IntegratorDesc::default();
        let max_depth = p.int("max_depth", d.max_depth as i64)?;
        let rr_depth = p.int("rr_depth", d.rr_depth as i64)?;
        let hide_emitters = p.bool("hide_emitters", d.hide_emitters)?;
        if max_depth < -1 || max_depth > i32::MAX as i64 {
            return Err(err(
                &p.at,
                format!(
                    "max_depth must be -1 (unbounded) or between 0 and {}, found {max_depth}",
                    i32::MAX
                ),
            ));
        }
        if rr_depth <= 0 || rr_depth > i32::MAX as i64 {
            return Err(err(
                &p.at,
                format!(
                    "rr_depth must be between 1 and {}, found {rr_depth}",
                    i32::MAX
                ),
            ));
        }
        p.no_children()?;
        p.finish()?;
        Ok(IntegratorDesc {
            max_depth: max_depth as i32,
            rr_depth: rr_depth as i32,
            hide_emitters,
        })
    }

    fn sensor(&mut self, cx: &FileCx, node: Node) -> Result<SensorDesc, SceneError> {
        let mut p = self.plugin(cx, node)?;
        if p.ty != "perspective" {
            return Err(unknown_type(&p, &["perspective"]));
        }
        if let Some(id) = p.id.clone() {
            self.register_id(&id, ObjKind::Sensor, 0, &p.at)?;
        }
        let has_fov = p.has("fov");
        let (fov, fov_axis) = if has_fov {
            if p.has("focal_length") {
                return Err(err(&p.at, "specify either fov or focal_length, not both"));
            }
            let fov = p.float("fov", 0.0)?;
            let axis_loc = p.loc_of("fov_axis");
            let axis = p.string("fov_axis", "x")?;
            let axis = match axis.to_ascii_lowercase().as_str() {
                "x" => FovAxis::X,
                "y" => FovAxis::Y,
                "smaller" => FovAxis::Smaller,
                "larger" => FovAxis::Larger,
                "diagonal" => FovAxis::Diagonal,
                _ => {
                    return Err(err(
                        &axis_loc,
                        format!(
                            "fov_axis \"{axis}\" must be one of x, y, smaller, larger, diagonal"
                        ),
                    ));
                }
            };
            (fov, axis)
        } else {
            let floc = p.loc_of("focal_length");
            let f = p.string("focal_length", "50mm")?;
            let mm = f.trim().strip_suffix("mm").unwrap_or(f.trim());
            let mm: f64 = mm
                .trim()
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    err(
                        &floc,
                        format!("could not parse focal_length \"{f}\" (e.g. \"50mm\")"),
                    )
                })?;
            // Mitsuba: the diagonal field of view of a 36×24 mm film.
            let diag = (36.0f64 * 36.0 + 24.0 * 24.0).sqrt();
            let fov = 2.0 * (diag / (2.0 * mm)).atan().to_degrees();
            (fov as f32, FovAxis::Diagonal)
        };
        if !(fov > 0.0 && fov < 180.0) {
            return Err(err(
                &p.at,
                format!("fov must be in (0, 180) degrees, found {fov}"),
            ));
        }
        let near_clip = p.float("near_clip", 1e-2)?;
        let far_clip = p.float("far_clip", 1e4)?;
        if !(near_clip > 0.0 && far_clip > near_clip) {
            return Err(err(
                &p.at,
                format!("need 0 < near_clip < far_clip, found {near_clip} and {far_clip}"),
            ));
        }
        // Read by Mitsuba's perspective camera too, and without effect on a pinhole.
        let _ = p.float("focus_distance", far_clip)?;
        let to_world = p.transform("to_world")?;
        let mut film = None;
        let mut sample_count = None;
        for child in std::mem::take(&mut p.children) {
            let cloc = cx.node_loc(child);
            match child.tag_name().name() {
                "film" if film.is_none() => film = Some(self.film(cx, child)?),
                "sampler" if sample_count.is_none() => {
                    sample_count = Some(self.sampler(cx, child)?)
                }
                "film" | "sampler" => {
                    return Err(err(
                        &cloc,
                        format!("a second <{}> in the sensor", child.tag_name().name()),
                    ));
                }
                other => return Err(unexpected_child(&p, other, &cloc)),
            }
        }
        let film = match film {
            Some(f) => f,
            None => {
                self.warn(&p.at, "no <film>: using hdrfilm 768×576; Mitsuba's default gaussian reconstruction filter is replaced by box");
                FilmDesc {
                    width: 768,
                    height: 576,
                    filter: FilterDesc::Box,
                }
            }
        };
        p.finish()?;
        Ok(SensorDesc {
            fov,
            fov_axis,
            near_clip,
            far_clip,
            to_world,
            film,
            sample_count: sample_count.unwrap_or(4),
            at: p.at,
        })
    }

    fn film(&mut self, cx: &FileCx, node: Node) -> Result<FilmDesc, SceneError> {
        let mut p = self.plugin(cx, node)?;
        if p.ty != "hdrfilm" {
            return Err(unknown_type(&p, &["hdrfilm"]));
        }
        let width = p.int("width", 768)?;
        let height = p.int("height", 576)?;
        for (name, v) in [("width", width), ("height", height)] {
            if !(1..=1 << 20).contains(&v) {
                return Err(err(
                    &p.at,
                    format!("film {name} must be in 1..=1048576, found {v}"),
                ));
            }
        }
        for name in ["pixel_format", "component_format", "file_format"] {
            if let Some(prop) = p.take(name) {
                let at = prop.at.clone();
                self.warn(&at, format_args!("hdrfilm \"{name}\" ignored (pathlog chooses its own output format; pixel values are unchanged)"));
            }
        }
        let mut filter = None;
        for child in std::mem::take(&mut p.children) {
            let cloc = cx.node_loc(child);
            match child.tag_name().name() {
                "rfilter" if filter.is_none() => {
                    let f = self.plugin(cx, child)?;
                    match f.ty.as_str() {
                        "box" => {
                            f.no_children()?;
                            f.finish()?;
                        }
                        "gaussian" | "tent" | "lanczos" | "mitchell" | "catmullrom" => {
                            self.warn(&f.at, format_args!("rfilter \"{}\" replaced by box (pathlog: each sample belongs to one pixel)", f.ty));
                        }
                        _ => {
                            return Err(unknown_type(
                                &f,
                                &[
                                    "box",
                                    "gaussian",
                                    "tent",
                                    "lanczos",
                                    "mitchell",
                                    "catmullrom",
                                ],
                            ));
                        }
                    }
                    filter = Some(FilterDesc::Box);
                }
                "rfilter" => return Err(err(&cloc, "a second <rfilter> in the film")),
                other => return Err(unexpected_child(&p, other, &cloc)),
            }
        }
        if filter.is_none() {
            self.warn(&p.at, "no <rfilter>: Mitsuba's default is gaussian; pathlog uses box (add <rfilter type=\"box\"/> to match Mitsuba)");
        }
        p.finish()?;
        Ok(FilmDesc {
            width: width as u32,
            height: height as u32,
            filter: FilterDesc::Box,
        })
    }

    fn sampler(&mut self, cx: &FileCx, node: Node) -> Result<u32, SceneError> {
        let mut p = self.plugin(cx, node)?;
        match p.ty.as_str() {
            "independent" | "stratified" => {}
            "multijitter" | "orthogonal" | "ldsampler" => {
                self.warn(
                    &p.at,
                    format_args!(
                        "sampler \"{}\": pathlog uses its own sampler; only sample_count is used",
                        p.ty
                    ),
                );
            }
            _ => {
                return Err(unknown_type(
                    &p,
                    &[
                        "independent",
                        "stratified",
                        "multijitter",
                        "orthogonal",
                        "ldsampler",
                    ],
                ));
            }
        }
        let n = p.int("sample_count", 4)?;
        if !(1..=u32::MAX as i64).contains(&n) {
            return Err(err(
                &p.at,
                format!("sample_count must be between 1 and {}, found {n}", u32::MAX),
            ));
        }
        for name in ["seed", "jitter", "strength"] {
            if let Some(prop) = p.take(name) {
                let at = prop.at.clone();
                self.warn(&at, format_args!("sampler \"{name}\" ignored (pathlog's --seed sets the random sequence; only the noise changes)"));
            }
        }
        p.no_children()?;
        p.finish()?;
        Ok(n as u32)
    }

    /// Parses a bsdf element, appends it (after any nested bsdf) and returns its index.
    fn bsdf(
        &mut self,
        cx: &FileCx,
        node: Node,
        parent_label: Option<&str>,
    ) -> Result<usize, SceneError> {
        let mut p = self.plugin(cx, node)?;
        const TYPES: &[&str] = &[
            "diffuse",
            "conductor",
            "roughconductor",
            "dielectric",
            "roughdielectric",
            "plastic",
            "roughplastic",
            "twosided",
        ];
        if !TYPES.contains(&p.ty.as_str()) {
            return Err(unknown_type(&p, TYPES));
        }
        let next = self.bsdfs.len();
        let ty = p.ty.clone();
        let label = self.label(&mut p, || match parent_label {
            Some(l) => l.to_string(),
            None => format!("{ty}_{next}"),
        })?;
        let one = Vec3::ONE;
        let mut twosided_ref: Option<(String, SrcLoc)> = None;
        let kind = match p.ty.as_str() {
            "diffuse" => BsdfKind::Diffuse {
                reflectance: p.reflectance("reflectance", Vec3::splat(0.5))?,
            },
            "conductor" | "roughconductor" => {
                let rough = p.ty == "roughconductor";
                let (alpha_u, alpha_v, distribution) = if rough {
                    let (u, v) = p.alpha_uv()?;
                    (u, v, p.distribution()?)
                } else {
                    (0.0, 0.0, Distribution::Beckmann)
                };
                if rough {
                    self.sample_visible(&mut p)?;
                }
                let mloc = p.loc_of("material");
                let material = p.string("material", "none")?;
                if material != "none" {
                    if p.has("eta") || p.has("k") {
                        return Err(err(&mloc, "specify either eta/k or material, not both"));
                    }
                    return Err(err(
                        &mloc,
                        format!(
                            "<bsdf type=\"{}\">: conductor material \"{material}\" is not supported; supported: \"none\" (a perfect mirror, the default) or explicit eta and k (rgb or float)",
                            p.ty
                        ),
                    ));
                }
                let eta = p.color("eta", Vec3::ZERO)?;
                let k = p.color("k", Vec3::ONE)?;
                let specular_reflectance = p.reflectance("specular_reflectance", one)?;
                if rough {
                    BsdfKind::RoughConductor {
                        alpha_u,
                        alpha_v,
                        distribution,
                        eta,
                        k,
                        specular_reflectance,
                    }
                } else {
                    BsdfKind::Conductor {
                        eta,
                        k,
                        specular_reflectance,
                    }
                }
            }
            "dielectric" | "roughdielectric" => {
                let int_ior = p.ior("int_ior", "bk7")?;
                let ext_ior = p.ior("ext_ior", "air")?;
                let specular_reflectance = p.reflectance("specular_reflectance", one)?;
                let specular_transmittance = p.reflectance("specular_transmittance", one)?;
                if p.ty == "roughdielectric" {
                    distinct_iors(&p, int_ior, ext_ior)?;
                    let (alpha_u, alpha_v) = p.alpha_uv()?;
                    let distribution = p.distribution()?;
                    self.sample_visible(&mut p)?;
                    BsdfKind::RoughDielectric {
                        alpha_u,
                        alpha_v,
                        distribution,
                        int_ior,
                        ext_ior,
                        specular_reflectance,
                        specular_transmittance,
                    }
                } else {
                    BsdfKind::Dielectric {
                        int_ior,
                        ext_ior,
                        specular_reflectance,
                        specular_transmittance,
                    }
                }
            }
            "plastic" | "roughplastic" => {
                let int_ior = p.ior("int_ior", "polypropylene")?;
                let ext_ior = p.ior("ext_ior", "air")?;
                let diffuse_reflectance = p.reflectance("diffuse_reflectance", Vec3::splat(0.5))?;
                let specular_reflectance = p.reflectance("specular_reflectance", one)?;
                let nonlinear = p.bool("nonlinear", false)?;
                if p.ty == "roughplastic" {
                    distinct_iors(&p, int_ior, ext_ior)?;
                    if let Some(l) = p.loc_of_opt("alpha_u").or(p.loc_of_opt("alpha_v")) {
                        return Err(err(
                            &l,
                            "roughplastic is isotropic: use alpha, not alpha_u/alpha_v",
                        ));
                    }
                    let alpha = p.float("alpha", 0.1)?;
                    let distribution = p.distribution()?;
                    self.sample_visible(&mut p)?;
                    BsdfKind::RoughPlastic {
                        alpha,
                        distribution,
                        diffuse_reflectance,
                        specular_reflectance,
                        int_ior,
                        ext_ior,
                        nonlinear,
                    }
                } else {
                    BsdfKind::Plastic {
                        diffuse_reflectance,
                        specular_reflectance,
                        int_ior,
                        ext_ior,
                        nonlinear,
                    }
                }
            }
            _ => {
                // twosided: exactly one nested bsdf or ref.
                let children = std::mem::take(&mut p.children);
                let mut inner = None;
                for child in children {
                    let cloc = cx.node_loc(child);
                    if inner.is_some() || twosided_ref.is_some() {
                        return Err(err(
                            &cloc,
                            "twosided with two different bsdfs (front and back) is not supported; give one bsdf",
                        ));
                    }
                    match child.tag_name().name() {
                        "bsdf" => {
                            let i = self.bsdf(cx, child, Some(&label))?;
                            if matches!(self.bsdfs[i].kind, BsdfKind::TwoSided { .. }) {
                                return Err(err(
                                    &cloc,
                                    "a twosided bsdf cannot contain another twosided",
                                ));
                            }
                            inner = Some(i);
                        }
                        "ref" => twosided_ref = Some(self.reference(cx, child)?),
                        other => return Err(unexpected_child(&p, other, &cloc)),
                    }
                }
                match (inner, &twosided_ref) {
                    (Some(i), _) => BsdfKind::TwoSided { inner: i },
                    (None, Some(_)) => BsdfKind::TwoSided { inner: usize::MAX },
                    (None, None) => {
                        return Err(err(&p.at, "twosided needs a nested <bsdf> or <ref id=…/>"));
                    }
                }
            }
        };
        p.no_children()?;
        p.finish()?;
        let index = self.bsdfs.len();
        if let Some(id) = &p.id {
            self.register_id(id, ObjKind::Bsdf, index, &p.at)?;
        }
        self.bsdfs.push(BsdfDesc {
            id: p.id.clone(),
            label,
            kind,
            at: p.at.clone(),
        });
        if let Some((id, at)) = twosided_ref {
            // The placeholder inner index is replaced in `finish`.
            self.pending.push(PendingRef {
                id,
                at,
                fixup: Fixup::TwoSidedInner { bsdf: index },
            });
        }
        Ok(index)
    }

    fn sample_visible(&mut self, p: &mut Plugin) -> Result<(), SceneError> {
        let at = p.loc_of("sample_visible");
        if !p.bool("sample_visible", true)? {
            self.warn(&at, "sample_visible=false ignored: pathlog samples visible normals (only the noise changes)");
        }
        Ok(())
    }

    /// A `<ref id=…/>` child: returns the id and where it is.
    fn reference(&self, cx: &FileCx, node: Node) -> Result<(String, SrcLoc), SceneError> {
        self.check_attributes(cx, node, &["id", "name"])?;
        let (id, _) = self.required_attr(cx, node, "id")?;
        Ok((id, cx.node_loc(node)))
    }

    fn shape(&mut self, cx: &FileCx, node: Node) -> Result<(), SceneError> {
        let mut p = self.plugin(cx, node)?;
        const TYPES: &[&str] = &["rectangle", "cube", "sphere", "disk", "obj", "ply"];
        if !TYPES.contains(&p.ty.as_str()) {
            return Err(unknown_type(&p, TYPES));
        }
        let index = self.shapes.len();
        let ty = p.ty.clone();
        let label = self.label(&mut p, || format!("{ty}_{index}"))?;
        let mut face_normals = false;
        let kind = match p.ty.as_str() {
            "rectangle" => ShapeKind::Rectangle,
            "cube" => ShapeKind::Cube,
            "disk" => ShapeKind::Disk,
            "sphere" => {
                let center = p.point("center", Vec3::ZERO)?;
                let radius = p.float("radius", 1.0)?;
                if radius.is_nan() || radius <= 0.0 {
                    return Err(err(
                        &p.at,
                        format!("sphere radius must be > 0, found {radius}"),
                    ));
                }
                ShapeKind::Sphere { center, radius }
            }
            _ => {
                let floc = p.loc_of_opt("filename").ok_or_else(|| {
                    err(
                        &p.at,
                        format!(
                            "<shape type=\"{}\"> needs a string property \"filename\"",
                            p.ty
                        ),
                    )
                })?;
                let file = p.string("filename", "")?;
                let path = cx.dir().join(&file);
                if !path.is_file() {
                    return Err(err(
                        &floc,
                        format!(
                            "mesh file \"{file}\" not found (resolved to {})",
                            path.display()
                        ),
                    ));
                }
                face_normals = p.bool("face_normals", false)?;
                if p.ty == "obj" {
                    if let Some(prop) = p.take("flip_tex_coords") {
                        let at = prop.at.clone();
                        self.warn(
                            &at,
                            "obj \"flip_tex_coords\" ignored (pathlog's subset has no textures)",
                        );
                    }
                    ShapeKind::Obj { path }
                } else {
                    ShapeKind::Ply { path }
                }
            }
        };
        let to_world = p.transform("to_world")?;
        if let ShapeKind::Sphere { .. } = kind {
            let m = glam::Mat3::from_mat4(to_world);
            let (lx, ly, lz) = (m.x_axis.length(), m.y_axis.length(), m.z_axis.length());
            let tol = 1e-3 * lx.max(ly).max(lz);
            if (lx - ly).abs() > tol || (lx - lz).abs() > tol {
                let at = p.at.clone();
                self.warn(
                    &at,
                    format!(
                        "sphere: to_world scales non-uniformly (axes {lx}, {ly}, {lz}); as in \
                         Mitsuba 3 (which warns too) the shape is the sphere of radius \
                         |to_world · x̂| = {lx} (times radius) about its centre, not an ellipsoid"
                    ),
                );
            }
        }
        let flip_normals = p.bool("flip_normals", false)?;
        let mut bsdf = None;
        let mut bsdf_ref = None;
        let mut emitter = None;
        for child in std::mem::take(&mut p.children) {
            let cloc = cx.node_loc(child);
            match child.tag_name().name() {
                "bsdf" | "ref" if bsdf.is_some() || bsdf_ref.is_some() => {
                    return Err(err(&cloc, "a shape has at most one bsdf"));
                }
                "bsdf" => bsdf = Some(self.bsdf(cx, child, None)?),
                "ref" => bsdf_ref = Some(self.reference(cx, child)?),
                "emitter" if emitter.is_some() => {
                    return Err(err(&cloc, "a shape has at most one emitter"));
                }
                "emitter" => {
                    let e = self.emitter(cx, child, Some(&label))?;
                    if !matches!(e.kind, EmitterKind::Area { .. }) {
                        return Err(err(&cloc, "only an area emitter can be nested in a shape"));
                    }
                    if let Some(id) = &e.id {
                        self.register_id(id, ObjKind::Emitter, index, &e.at)?;
                    }
                    emitter = Some(e);
                }
                other => return Err(unexpected_child(&p, other, &cloc)),
            }
        }
        p.finish()?;
        if let Some(id) = &p.id {
            self.register_id(id, ObjKind::Shape, index, &p.at)?;
        }
        if let Some((id, at)) = bsdf_ref {
            self.pending.push(PendingRef {
                id,
                at,
                fixup: Fixup::ShapeBsdf { shape: index },
            });
        }
        self.shapes.push(ShapeDesc {
            id: p.id.clone(),
            label,
            kind,
            to_world,
            flip_normals,
            face_normals,
            bsdf,
            emitter,
            at: p.at,
        });
        Ok(())
    }

    fn emitter(
        &mut self,
        cx: &FileCx,
        node: Node,
        shape_label: Option<&str>,
    ) -> Result<EmitterDesc, SceneError> {
        let mut p = self.plugin(cx, node)?;
        const TYPES: &[&str] = &["area", "point", "constant"];
        if !TYPES.contains(&p.ty.as_str()) {
            return Err(unknown_type(&p, TYPES));
        }
        let n = self.emitters.len();
        let ty = p.ty.clone();
        let label = self.label(&mut p, || match shape_label {
            Some(l) => l.to_string(),
            None => format!("{ty}_{n}"),
        })?;
        let kind = match p.ty.as_str() {
            "area" => EmitterKind::Area {
                radiance: p.emission("radiance")?,
            },
            "constant" => EmitterKind::Constant {
                radiance: p.emission("radiance")?,
            },
            _ => {
                let position = if p.has("position") {
                    if p.has("to_world") {
                        return Err(err(
                            &p.at,
                            "point emitter: specify either position or to_world, not both",
                        ));
                    }
                    p.point("position", Vec3::ZERO)?
                } else {
                    p.transform("to_world")?.transform_point3(Vec3::ZERO)
                };
                EmitterKind::Point {
                    position,
                    intensity: p.emission("intensity")?,
                }
            }
        };
        if let Some(prop) = p.take("sampling_weight") {
            let at = prop.at.clone();
            self.warn(&at, "emitter \"sampling_weight\" ignored (pathlog chooses lights itself; only the noise changes)");
        }
        p.no_children()?;
        p.finish()?;
        Ok(EmitterDesc {
            id: p.id.clone(),
            label,
            kind,
            at: p.at,
        })
    }
}

// ---------------------------------------------------------------------------------------
// Properties of one plugin element
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone)]
enum PropValue {
    Float(f64),
    Integer(i64),
    Boolean(bool),
    String(String),
    Rgb(DVec3),
    Spectrum(f64),
    Point(DVec3),
    Vector(DVec3),
    Transform(DMat4),
}

impl PropValue {
    fn type_name(&self) -> &'static str {
        match self {
            PropValue::Float(_) => "float",
            PropValue::Integer(_) => "integer",
            PropValue::Boolean(_) => "boolean",
            PropValue::String(_) => "string",
            PropValue::Rgb(_) => "rgb",
            PropValue::Spectrum(_) => "spectrum",
            PropValue::Point(_) => "point",
            PropValue::Vector(_) => "vector",
            PropValue::Transform(_) => "transform",
        }
    }
}

struct Prop {
    name: String,
    value: PropValue,
    at: SrcLoc,
    used: bool,
}

struct Plugin<'a, 'input> {
    element: String,
    ty: String,
    id: Option<String>,
    at: SrcLoc,
    props: Vec<Prop>,
    /// Nested objects and refs not yet consumed.
    children: Vec<Node<'a, 'input>>,
}

fn wrong_type(p: &Prop, expected: &str, found: &PropValue) -> SceneError {
    err(
        &p.at,
        format!(
            "property \"{}\" has the wrong type (expected {expected}, got {})",
            p.name,
            found.type_name()
        ),
    )
}

/// A rough interface needs a change of index (Mitsuba 3 refuses equal ones too): with
/// int_ior = ext_ior its microfacet refraction is undefined.
fn distinct_iors(p: &Plugin, int_ior: f32, ext_ior: f32) -> Result<(), SceneError> {
    if int_ior == ext_ior {
        let at = p.loc_of_opt("int_ior").or(p.loc_of_opt("ext_ior"));
        return Err(err(
            &at.unwrap_or_else(|| p.at.clone()),
            format!(
                "<bsdf type=\"{}\">: int_ior and ext_ior are both {int_ior}; a rough interface needs them to differ (Mitsuba 3 refuses this too; use a smooth dielectric for an index-matched boundary)",
                p.ty
            ),
        ));
    }
    Ok(())
}

impl Plugin<'_, '_> {
    fn has(&self, name: &str) -> bool {
        self.props.iter().any(|p| p.name == name)
    }

    /// Marks a property read and returns it.
    fn take(&mut self, name: &str) -> Option<&Prop> {
        let p = self.props.iter_mut().find(|p| p.name == name)?;
        p.used = true;
        Some(p)
    }

    /// Where a property is, or the plugin element when it is absent.
    fn loc_of(&self, name: &str) -> SrcLoc {
        self.loc_of_opt(name).unwrap_or_else(|| self.at.clone())
    }

    fn loc_of_opt(&self, name: &str) -> Option<SrcLoc> {
        self.props
            .iter()
            .find(|p| p.name == name)
            .map(|p| p.at.clone())
    }

    fn float(&mut self, name: &str, default: f32) -> Result<f32, SceneError> {
        match self.take(name) {
            None => Ok(default),
            Some(p) => match p.value {
                PropValue::Float(v) => Ok(v as f32),
                PropValue::Integer(v) => Ok(v as f32),
                ref other => Err(wrong_type(p, "float", other)),
            },
        }
    }

    fn int(&mut self, name: &str, default: i64) -> Result<i64, SceneError> {
        match self.take(name) {
            None => Ok(default),
            Some(p) => match p.value {
                PropValue::Integer(v) => Ok(v),
                ref other => Err(wrong_type(p, "integer", other)),
            },
        }
    }

    fn bool(&mut self, name: &str, default: bool) -> Result<bool, SceneError> {
        match self.take(name) {
            None => Ok(default),
            Some(p) => match p.value {
                PropValue::Boolean(v) => Ok(v),
                ref other => Err(wrong_type(p, "boolean", other)),
            },
        }
    }

    fn string(&mut self, name: &str, default: &str) -> Result<String, SceneError> {
        match self.take(name) {
            None => Ok(default.to_string()),
            Some(p) => match &p.value {
                PropValue::String(v) => Ok(v.clone()),
                other => Err(wrong_type(p, "string", other)),
            },
        }
    }

    /// A colour: `rgb`, a constant `spectrum`, or a `float`/`integer` (grey), as Mitsuba
    /// accepts for its spectral parameters.
    fn color(&mut self, name: &str, default: Vec3) -> Result<Vec3, SceneError> {
        match self.take(name) {
            None => Ok(default),
            Some(p) => match p.value {
                PropValue::Rgb(v) => Ok(v.as_vec3()),
                PropValue::Spectrum(v) | PropValue::Float(v) => Ok(Vec3::splat(v as f32)),
                PropValue::Integer(v) => Ok(Vec3::splat(v as f32)),
                ref other => Err(wrong_type(p, "rgb, spectrum or float", other)),
            },
        }
    }

    /// An emitter's `radiance` or `intensity` ([`Self::color`]), except that a constant
    /// `spectrum` is an illuminant: Mitsuba 3's RGB variants turn `<spectrum value="v"/>` on an
    /// emitter into v times the D65 spectrum's sRGB colour, [`D65_SRGB`] (not grey v, as
    /// `rgb`, `float` and the bsdfs' spectra).
    fn emission(&mut self, name: &str) -> Result<Vec3, SceneError> {
        let spectrum = self
            .props
            .iter()
            .any(|p| p.name == name && matches!(p.value, PropValue::Spectrum(_)));
        let v = self.color(name, Vec3::ONE)?;
        Ok(if spectrum { v * D65_SRGB } else { v })
    }

    /// A reflectance or transmittance ([`Self::color`]): an `rgb` value must lie in [0, 1],
    /// as Mitsuba 3 requires of its sRGB reflectance spectra (a `float` or constant
    /// `spectrum` is not checked, as there).
    fn reflectance(&mut self, name: &str, default: Vec3) -> Result<Vec3, SceneError> {
        let rgb = self
            .props
            .iter()
            .any(|p| p.name == name && matches!(p.value, PropValue::Rgb(_)));
        let v = self.color(name, default)?;
        if rgb && !(v.cmpge(Vec3::ZERO).all() && v.cmple(Vec3::ONE).all()) {
            return Err(err(
                &self.loc_of(name),
                format!(
                    "\"{name}\" = rgb {}, {}, {} is outside [0, 1] (a reflectance or transmittance; Mitsuba 3 refuses it too)",
                    v.x, v.y, v.z
                ),
            ));
        }
        Ok(v)
    }

    fn point(&mut self, name: &str, default: Vec3) -> Result<Vec3, SceneError> {
        match self.take(name) {
            None => Ok(default),
            Some(p) => match p.value {
                PropValue::Point(v) | PropValue::Vector(v) => Ok(v.as_vec3()),
                ref other => Err(wrong_type(p, "point", other)),
            },
        }
    }

    fn transform(&mut self, name: &str) -> Result<Mat4, SceneError> {
        match self.take(name) {
            None => Ok(Mat4::IDENTITY),
            Some(p) => match p.value {
                PropValue::Transform(m) => Ok(m.as_mat4()),
                ref other => Err(wrong_type(p, "transform", other)),
            },
        }
    }

    /// An index of refraction: a number or a name from [`NAMED_IORS`].
    fn ior(&mut self, name: &str, default: &str) -> Result<f32, SceneError> {
        let v = match self.take(name) {
            None => return Ok(named_ior(default).unwrap_or(1.0)),
            Some(p) => match &p.value {
                PropValue::Float(v) => *v as f32,
                PropValue::Integer(v) => *v as f32,
                PropValue::String(s) => match named_ior(s) {
                    Some(v) => v,
                    None => {
                        let names: Vec<&str> = NAMED_IORS.iter().map(|(n, _)| *n).collect();
                        return Err(err(
                            &p.at,
                            format!(
                                "unknown IOR name \"{s}\" for \"{name}\"; known: {}",
                                names.join(", ")
                            ),
                        ));
                    }
                },
                other => return Err(wrong_type(p, "float or string", other)),
            },
        };
        if v.is_nan() || v <= 0.0 {
            return Err(err(
                &self.loc_of(name),
                format!("\"{name}\" must be > 0, found {v}"),
            ));
        }
        Ok(v)
    }

    /// `alpha`, or both `alpha_u` and `alpha_v` (Mitsuba's microfacet parameters).
    fn alpha_uv(&mut self) -> Result<(f32, f32), SceneError> {
        let (has_u, has_v) = (self.has("alpha_u"), self.has("alpha_v"));
        if self.has("alpha") && (has_u || has_v) {
            return Err(err(
                &self.loc_of("alpha"),
                "specify either alpha or alpha_u/alpha_v, not both",
            ));
        }
        if has_u != has_v {
            let l = self.loc_of(if has_u { "alpha_u" } else { "alpha_v" });
            return Err(err(&l, "both alpha_u and alpha_v must be specified"));
        }
        if has_u {
            Ok((self.float("alpha_u", 0.1)?, self.float("alpha_v", 0.1)?))
        } else {
            let a = self.float("alpha", 0.1)?;
            Ok((a, a))
        }
    }

    fn distribution(&mut self) -> Result<Distribution, SceneError> {
        let l = self.loc_of("distribution");
        let d = self.string("distribution", "beckmann")?;
        match d.to_ascii_lowercase().as_str() {
            "beckmann" => Ok(Distribution::Beckmann),
            "ggx" => Ok(Distribution::Ggx),
            _ => Err(err(
                &l,
                format!("distribution \"{d}\" must be \"beckmann\" or \"ggx\""),
            )),
        }
    }

    fn no_children(&self) -> Result<(), SceneError> {
        match self.children.first() {
            None => Ok(()),
            Some(c) => Err(err(
                &self.at,
                format!(
                    "<{} type=\"{}\"> does not take a nested <{}>",
                    self.element,
                    self.ty,
                    c.tag_name().name()
                ),
            )),
        }
    }

    /// Every property must have been read (Mitsuba's "unreferenced property" check).
    fn finish(&self) -> Result<(), SceneError> {
        match self.props.iter().find(|p| !p.used) {
            None => Ok(()),
            Some(p) => Err(err(
                &p.at,
                format!(
                    "unreferenced property {} \"{}\" in {} plugin of type \"{}\" (not read by pathlog's subset; see docs/scene-reference.md)",
                    p.value.type_name(),
                    p.name,
                    self.element,
                    self.ty
                ),
            )),
        }
    }
}

fn unknown_type(p: &Plugin, supported: &[&str]) -> SceneError {
    err(
        &p.at,
        format!(
            "unsupported {} plugin type \"{}\" (supported: {})",
            p.element,
            p.ty,
            supported.join(", ")
        ),
    )
}

fn unexpected_child(p: &Plugin, child: &str, at: &SrcLoc) -> SceneError {
    err(
        at,
        format!(
            "<{} type=\"{}\"> does not take a nested <{child}>",
            p.element, p.ty
        ),
    )
}

// ---------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------

/// Element children; non-blank text is an error, comments are skipped.
fn element_children<'a, 'input>(
    cx: &FileCx,
    node: Node<'a, 'input>,
) -> Result<Vec<Node<'a, 'input>>, SceneError> {
    let mut out = Vec::new();
    for c in node.children() {
        if c.is_element() {
            out.push(c);
        } else if c.is_text() && c.text().is_some_and(|t| !t.trim().is_empty()) {
            return Err(err(
                &cx.node_loc(c),
                format!("unexpected text in <{}>", node.tag_name().name()),
            ));
        }
    }
    Ok(out)
}

fn parse_f64(s: &str, loc: &SrcLoc) -> Result<f64, SceneError> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| err(loc, format!("could not parse floating point value \"{s}\"")))
}

/// Numbers separated by commas and/or whitespace.
fn parse_list(s: &str, loc: &SrcLoc) -> Result<Vec<f64>, SceneError> {
    s.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    err(
                        loc,
                        format!("could not parse floating point value \"{t}\" in \"{s}\""),
                    )
                })
        })
        .collect()
}

/// Mitsuba's `Transform4f::look_at`; without `up`, one from Mitsuba's `coordinate_system`.
fn look_at(origin: DVec3, target: DVec3, up: Option<DVec3>) -> Option<DMat4> {
    let dir = (target - origin).try_normalize()?;
    let up = match up {
        Some(u) => u,
        None => coordinate_system(dir).0,
    };
    let left = up.cross(dir).try_normalize()?;
    let new_up = dir.cross(left);
    Some(DMat4::from_cols(
        left.extend(0.0),
        new_up.extend(0.0),
        dir.extend(0.0),
        origin.extend(1.0),
    ))
}

/// Duff et al.'s orthonormal basis, as Mitsuba's `coordinate_system`.
fn coordinate_system(n: DVec3) -> (DVec3, DVec3) {
    let sign = 1.0f64.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    let s = DVec3::new(n.x * n.x * a * sign + 1.0, b * sign, -n.x * sign);
    let t = DVec3::new(b, sign + n.y * n.y * a, -n.y);
    (s, t)
}

fn strsim_nearest<'a>(name: &str, known: &[&'a str]) -> Option<&'a str> {
    known
        .iter()
        .map(|k| (strsim::levenshtein(name, k), *k))
        .filter(|(d, _)| *d <= 2)
        .min()
        .map(|(_, k)| k)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_without_up_matches_mitsuba() {
        // Mitsuba 3.9: lookat origin="0 0 1" target="0 0 0" gives columns (0,1,0), (1,0,0), (0,0,-1).
        let m = look_at(DVec3::Z, DVec3::ZERO, None).unwrap();
        assert!((m.x_axis.truncate() - DVec3::Y).length() < 1e-12);
        assert!((m.y_axis.truncate() - DVec3::X).length() < 1e-12);
        assert!((m.z_axis.truncate() + DVec3::Z).length() < 1e-12);
    }
}
