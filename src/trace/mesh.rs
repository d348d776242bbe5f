//! Triangle meshes: the OBJ and PLY loaders and the built-in shapes as meshes.
//!
//! Every loader returns a [`TriMesh`] in object space (before the shape's `to_world`), with
//! polygons fan-triangulated and one index per corner shared by position, normal and uv.
//! Errors are [`SceneError`]s placed at the shape's element in the scene file; the message
//! names the mesh file and, where known, the line in it.
//!
//! Conventions (as Mitsuba 3's loaders):
//! - OBJ texture coordinates are stored with `v` flipped (`1 - v`), PLY ones as in the file.
//! - Normals and uvs are kept only when every face corner has one; otherwise the mesh has
//!   none of them. (For a mesh without normals the tracer computes smooth, angle-weighted
//!   vertex normals, as Mitsuba does, unless the shape sets `face_normals`.)
//! - Out-of-range or zero indices, non-finite positions and meshes without a face are errors.
//!
//! OBJ is read by a small parser of its own rather than the `tobj` crate: `tobj`'s errors
//! carry no position, and a broken mesh must be reported with the line of the mesh file
//! (the scene-format contract: errors name the file and the line). PLY, a binary format
//! with typed properties, is read with `ply-rs-bw`.

use std::collections::HashMap;
use std::path::Path;

use glam::{Vec2, Vec3};

use crate::trace::scene::{SceneError, SrcLoc};

/// An indexed triangle mesh in object space.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TriMesh {
    pub positions: Vec<Vec3>,
    /// Per-vertex shading normals, same length as `positions` when present.
    pub normals: Option<Vec<Vec3>>,
    /// Per-vertex texture coordinates, same length as `positions` when present.
    pub uvs: Option<Vec<Vec2>>,
    /// Counter-clockwise (seen from the front) triangles, indices into `positions`.
    pub indices: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Checks indices, finiteness and non-emptiness; `what` names the mesh in messages.
    pub fn validate(&self, at: &SrcLoc, what: &str) -> Result<(), SceneError> {
        if self.indices.is_empty() {
            return Err(err(at, format!("{what}: mesh has no faces")));
        }
        let n = self.positions.len();
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(err(
                at,
                format!("{what}: vertex {i} has a non-finite position"),
            ));
        }
        if let Some(normals) = &self.normals
            && normals.len() != n
        {
            return Err(err(
                at,
                format!("{what}: normal count differs from vertex count"),
            ));
        }
        if let Some(uvs) = &self.uvs
            && uvs.len() != n
        {
            return Err(err(
                at,
                format!("{what}: uv count differs from vertex count"),
            ));
        }
        for (f, tri) in self.indices.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(err(
                    at,
                    format!(
                        "{what}: face {f} refers to vertex {bad}, but there are only {n} vertices"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The square [-1, 1]² in the plane z = 0, normal +z (Mitsuba's `rectangle`).
    pub fn rectangle() -> TriMesh {
        let positions = vec![
            Vec3::new(-1.0, -1.0, 0.0),
            Vec3::new(1.0, -1.0, 0.0),
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(-1.0, 1.0, 0.0),
        ];
        let uvs = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(0.0, 1.0),
        ];
        TriMesh {
            positions,
            normals: None,
            uvs: Some(uvs),
            indices: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    /// The cube [-1, 1]³ with outward normals, 12 triangles (Mitsuba's `cube`). Each face's
    /// texture coordinates run as in Mitsuba's cube mesh, so that ∂p/∂u (the tangent of
    /// anisotropic BSDFs) is the same: u along +y on the ±x faces and on +z, along −y on −z,
    /// along −x on +y and along +z on −y.
    pub fn cube() -> TriMesh {
        let mut mesh = TriMesh {
            uvs: Some(Vec::new()),
            ..TriMesh::default()
        };
        // (normal, u axis, v axis) per face; u × v = −normal.
        let faces = [
            (Vec3::X, Vec3::Y, -Vec3::Z),
            (-Vec3::X, Vec3::Y, Vec3::Z),
            (Vec3::Y, -Vec3::X, -Vec3::Z),
            (-Vec3::Y, Vec3::Z, Vec3::X),
            (Vec3::Z, Vec3::Y, Vec3::X),
            (-Vec3::Z, -Vec3::Y, Vec3::X),
        ];
        for (n, du, dv) in faces {
            let base = mesh.positions.len() as u32;
            for (u, v) in [(0.0f32, 0.0f32), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)] {
                mesh.positions
                    .push(n + du * (2.0 * u - 1.0) + dv * (2.0 * v - 1.0));
                if let Some(uvs) = &mut mesh.uvs {
                    uvs.push(Vec2::new(u, v));
                }
            }
            // Counter-clockwise seen from outside (u × v = −n).
            mesh.indices.push([base, base + 2, base + 1]);
            mesh.indices.push([base, base + 3, base + 2]);
        }
        mesh
    }

    /// Reverses every triangle's winding (for transforms that mirror).
    pub fn reverse_winding(&mut self) {
        for tri in &mut self.indices {
            tri.swap(1, 2);
        }
    }
}

fn err(at: &SrcLoc, message: String) -> SceneError {
    SceneError {
        file: at.file.clone(),
        line: at.line,
        column: at.column,
        message,
    }
}

fn read_text(path: &Path, at: &SrcLoc) -> Result<String, SceneError> {
    std::fs::read_to_string(path)
        .map_err(|e| err(at, format!("cannot read mesh `{}`: {e}", path.display())))
}

/// Loads a Wavefront OBJ file: `v`, `vt`, `vn` and `f` (with `i`, `i/t`, `i//n`, `i/t/n`
/// corners, negative = relative indices); other statements (`o`, `g`, `s`, `usemtl`, …) are
/// ignored.
pub fn load_obj(path: &Path, at: &SrcLoc) -> Result<TriMesh, SceneError> {
    let text = read_text(path, at)?;
    let name = format!("mesh `{}`", path.display());
    parse_obj(&text, at, &name)
}

fn parse_obj(text: &str, at: &SrcLoc, name: &str) -> Result<TriMesh, SceneError> {
    let mut v: Vec<Vec3> = Vec::new();
    let mut vt: Vec<Vec2> = Vec::new();
    let mut vn: Vec<Vec3> = Vec::new();
    // (position, uv, normal) corner → vertex of the output mesh, in order of first use.
    let mut corner_map: HashMap<(u32, Option<u32>, Option<u32>), u32> = HashMap::new();
    let mut corners: Vec<(u32, Option<u32>, Option<u32>)> = Vec::new();
    let mut indices = Vec::new();
    let mut all_uv = true;
    let mut all_n = true;
    let mut face = Vec::new();

    for (line_no, line) in text.lines().enumerate() {
        let line_no = line_no + 1;
        let fail = |msg: String| err(at, format!("{name}: line {line_no}: {msg}"));
        let line = line.split('#').next().unwrap_or("");
        let mut words = line.split_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        let mut floats = |n: usize| -> Result<Vec<f32>, SceneError> {
            let vals: Vec<&str> = words.by_ref().collect();
            if vals.len() < n {
                return Err(fail(format!("`{keyword}` needs {n} numbers")));
            }
            vals.iter()
                .take(n)
                .map(|s| {
                    s.parse::<f32>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| fail(format!("`{s}` is not a finite number")))
                })
                .collect()
        };
        match keyword {
            "v" => {
                let f = floats(3)?;
                v.push(Vec3::new(f[0], f[1], f[2]));
            }
            "vt" => {
                let f = floats(2)?;
                vt.push(Vec2::new(f[0], 1.0 - f[1]));
            }
            "vn" => {
                let f = floats(3)?;
                vn.push(Vec3::new(f[0], f[1], f[2]));
            }
            "f" => {
                face.clear();
                for word in words {
                    let mut parts = word.split('/');
                    let resolve = |s: Option<&str>, len: usize, what: &str| match s {
                        None | Some("") => Ok(None),
                        Some(s) => {
                            let i: i64 = s
                                .parse()
                                .map_err(|_| fail(format!("bad {what} index `{s}` in `{word}`")))?;
                            let idx = if i > 0 {
                                i - 1
                            } else if i < 0 {
                                len as i64 + i
                            } else {
                                -1
                            };
                            if idx < 0 || idx >= len as i64 {
                                Err(fail(format!(
                                    "{what} index {i} out of range (there are {len} so far)"
                                )))
                            } else {
                                Ok(Some(idx as u32))
                            }
                        }
                    };
                    let p = resolve(parts.next(), v.len(), "vertex")?
                        .ok_or_else(|| fail(format!("face corner `{word}` has no vertex")))?;
                    let t = resolve(parts.next(), vt.len(), "texture coordinate")?;
                    let n = resolve(parts.next(), vn.len(), "normal")?;
                    all_uv &= t.is_some();
                    all_n &= n.is_some();
                    let key = (p, t, n);
                    let next = corners.len() as u32;
                    let id = *corner_map.entry(key).or_insert_with(|| {
                        corners.push(key);
                        next
                    });
                    face.push(id);
                }
                if face.len() < 3 {
                    return Err(fail("a face needs at least 3 vertices".into()));
                }
                for k in 1..face.len() - 1 {
                    indices.push([face[0], face[k], face[k + 1]]);
                }
            }
            _ => {}
        }
    }

    let positions = corners.iter().map(|c| v[c.0 as usize]).collect();
    // `all_*` implies every corner has Some; the fallbacks only satisfy the type.
    let uvs = all_uv.then(|| {
        corners
            .iter()
            .map(|c| c.1.map_or(Vec2::ZERO, |i| vt[i as usize]))
            .collect()
    });
    let normals = all_n.then(|| {
        corners
            .iter()
            .map(|c| c.2.map_or(Vec3::ZERO, |i| vn[i as usize]))
            .collect()
    });
    let mesh = TriMesh {
        positions,
        normals,
        uvs,
        indices,
    };
    mesh.validate(at, name)?;
    Ok(mesh)
}

/// Loads a PLY file (ascii or binary): element `vertex` with `x y z`, optional `nx ny nz`
/// and `u v` (or `s t`, `texture_u texture_v`); element `face` with a `vertex_indices` (or
/// `vertex_index`) list. Polygons are fan-triangulated.
pub fn load_ply(path: &Path, at: &SrcLoc) -> Result<TriMesh, SceneError> {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::DefaultElement;

    let name = format!("mesh `{}`", path.display());
    let mut file =
        std::fs::File::open(path).map_err(|e| err(at, format!("cannot read {name}: {e}")))?;
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut file)
        .map_err(|e| {
            // ply-rs's text may start with its own "Line N: " and go on with a debug dump
            // of the parser's state on further lines: one line, one "line N".
            let text = e.to_string();
            let first = text.lines().next().unwrap_or_default().trim();
            match e.line() {
                Some(line) => {
                    let own = format!("Line {line}: ");
                    let msg = first.strip_prefix(own.as_str()).unwrap_or(first);
                    err(at, format!("{name}: line {line}: {msg}"))
                }
                None => err(at, format!("{name}: {first}")),
            }
        })?;

    let empty = Vec::new();
    let verts = ply.payload.get("vertex").unwrap_or(&empty);
    let faces = ply.payload.get("face").unwrap_or(&empty);
    let fail = |msg: String| err(at, format!("{name}: {msg}"));

    let mut positions = Vec::with_capacity(verts.len());
    let has = |keys: [&str; 2]| {
        verts
            .first()
            .is_some_and(|v| keys.iter().all(|k| v.contains_key(*k)))
    };
    let has_n = verts
        .first()
        .is_some_and(|v| v.contains_key("nx") && v.contains_key("ny") && v.contains_key("nz"));
    let uv_keys = [["u", "v"], ["s", "t"], ["texture_u", "texture_v"]]
        .into_iter()
        .find(|k| has(*k));
    let mut normals = has_n.then(|| Vec::with_capacity(verts.len()));
    let mut uvs = uv_keys.map(|_| Vec::with_capacity(verts.len()));
    for (i, vert) in verts.iter().enumerate() {
        let get = |key: &str| -> Result<f32, SceneError> {
            vert.get(key)
                .and_then(scalar)
                .ok_or_else(|| fail(format!("vertex {i}: missing or non-numeric `{key}`")))
        };
        positions.push(Vec3::new(get("x")?, get("y")?, get("z")?));
        if let Some(n) = &mut normals {
            n.push(Vec3::new(get("nx")?, get("ny")?, get("nz")?));
        }
        if let (Some(uv), Some([ku, kv])) = (&mut uvs, uv_keys) {
            uv.push(Vec2::new(get(ku)?, get(kv)?));
        }
    }

    let mut indices = Vec::with_capacity(faces.len());
    for (f, face) in faces.iter().enumerate() {
        let list = face
            .get("vertex_indices")
            .or_else(|| face.get("vertex_index"))
            .and_then(index_list)
            .ok_or_else(|| fail(format!("face {f}: missing or non-integer `vertex_indices`")))?;
        if list.len() < 3 {
            return Err(fail(format!("face {f}: a face needs at least 3 vertices")));
        }
        let mut checked = Vec::with_capacity(list.len());
        for i in list {
            if i < 0 || i as usize >= positions.len() {
                return Err(fail(format!(
                    "face {f} refers to vertex {i}, but there are only {} vertices",
                    positions.len()
                )));
            }
            checked.push(i as u32);
        }
        for k in 1..checked.len() - 1 {
            indices.push([checked[0], checked[k], checked[k + 1]]);
        }
    }

    let mesh = TriMesh {
        positions,
        normals,
        uvs,
        indices,
    };
    mesh.validate(at, &name)?;
    Ok(mesh)
}

fn scalar(p: &ply_rs_bw::ply::Property) -> Option<f32> {
    use ply_rs_bw::ply::Property as P;
    Some(match *p {
        P::Char(x) => x as f32,
        P::UChar(x) => x as f32,
        P::Short(x) => x as f32,
        P::UShort(x) => x as f32,
        P::Int(x) => x as f32,
        P::UInt(x) => x as f32,
        P::Float(x) => x,
        P::Double(x) => x as f32,
        _ => return None,
    })
}

fn index_list(p: &ply_rs_bw::ply::Property) -> Option<Vec<i64>> {
    use ply_rs_bw::ply::Property as P;
    Some(match p {
        P::ListChar(v) => v.iter().map(|&x| x as i64).collect(),
        P::ListUChar(v) => v.iter().map(|&x| x as i64).collect(),
        P::ListShort(v) => v.iter().map(|&x| x as i64).collect(),
        P::ListUShort(v) => v.iter().map(|&x| x as i64).collect(),
        P::ListInt(v) => v.iter().map(|&x| x as i64).collect(),
        P::ListUInt(v) => v.iter().map(|&x| x as i64).collect(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn at() -> SrcLoc {
        SrcLoc {
            file: PathBuf::from("scene.xml"),
            line: 7,
            column: 3,
        }
    }

    #[test]
    fn obj_quad_is_fan_triangulated_with_normals_and_flipped_v() {
        let text =
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0.25\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1 4/1/1\n";
        let m = parse_obj(text, &at(), "m").unwrap();
        assert_eq!(m.indices, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.normals.as_ref().unwrap()[2], Vec3::Z);
        assert_eq!(m.uvs.as_ref().unwrap()[0], Vec2::new(0.0, 0.75));
    }

    #[test]
    fn obj_negative_indices_and_missing_normals() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf -3//1 -2 -1\n";
        let m = parse_obj(text, &at(), "m").unwrap();
        assert_eq!(m.indices, vec![[0, 1, 2]]);
        assert!(m.normals.is_none());
        assert!(m.uvs.is_none());
    }

    #[test]
    fn obj_errors_name_the_line() {
        let e = parse_obj("v 0 0 0\nv 1 0 0\nf 1 2 3\n", &at(), "mesh `x.obj`").unwrap_err();
        assert_eq!(e.line, 7);
        assert!(e.message.contains("mesh `x.obj`: line 3"), "{}", e.message);
        let e = parse_obj("v 0 0 nan\n", &at(), "m").unwrap_err();
        assert!(e.message.contains("line 1"), "{}", e.message);
        let e = parse_obj("v 0 0 0\n", &at(), "m").unwrap_err();
        assert!(e.message.contains("no faces"), "{}", e.message);
        let e = parse_obj("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 x\n", &at(), "m").unwrap_err();
        assert!(e.message.contains("line 4"), "{}", e.message);
    }

    #[test]
    fn cube_faces_point_outwards() {
        let m = TriMesh::cube();
        assert_eq!(m.indices.len(), 12);
        for t in &m.indices {
            let [a, b, c] = t.map(|i| m.positions[i as usize]);
            let n = (b - a).cross(c - a);
            let centroid = (a + b + c) / 3.0;
            assert!(n.dot(centroid) > 0.0);
        }
    }
}
