//! Scene geometry: glTF loading, built-in planes, transforms, normals and subdivision.

use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;

use glam::{Mat4, Quat, Vec3};

use crate::brdf::Material;
use crate::manifest::{NormalSource, ObjectSpec, SceneManifest};

/// All triangles of a scene in world space, objects concatenated.
#[derive(Clone, Debug, Default)]
pub struct SceneMesh {
    /// World-space positions.
    pub positions: Vec<Vec3>,
    /// Unit shading normals, world space.
    pub normals: Vec<Vec3>,
    /// Counter-clockwise (seen from the front) vertex triples.
    pub triangles: Vec<[u32; 3]>,
    /// Material index (into [`Scene::materials`]) of each vertex.
    pub vertex_material: Vec<u16>,
    /// Material index of each triangle.
    pub triangle_material: Vec<u16>,
    /// Per object: its name and vertex and triangle ranges.
    pub objects: Vec<ObjectRange>,
}

/// Where one object lives in a [`SceneMesh`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObjectRange {
    /// Object name.
    pub name: String,
    /// Its vertices.
    pub vertices: Range<u32>,
    /// Its triangles.
    pub triangles: Range<u32>,
}

/// Why geometry could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The glTF file could not be imported.
    #[error("cannot load glTF {path}: {message}")]
    Gltf { path: String, message: String },
    /// The glTF has no triangles or lacks a required attribute.
    #[error("glTF {path}: {message}")]
    Content { path: String, message: String },
    /// More vertices than the 32-bit indices allow.
    #[error("scene has too many vertices")]
    TooLarge,
}

/// Geometry of one object in its own frame, before the manifest transform.
#[derive(Clone, Debug, Default)]
pub struct ObjectGeometry {
    /// Positions.
    pub positions: Vec<Vec3>,
    /// Normals, when the source has them.
    pub normals: Option<Vec<Vec3>>,
    /// Triangles.
    pub triangles: Vec<[u32; 3]>,
}

/// Loads every triangle primitive of every mesh node of a glTF file, node transforms applied.
pub fn load_gltf(path: &Path) -> Result<ObjectGeometry, MeshError> {
    let name = path.display().to_string();
    let (doc, buffers, _) = gltf::import(path).map_err(|e| MeshError::Gltf {
        path: name.clone(),
        message: e.to_string(),
    })?;
    let mut out = ObjectGeometry {
        normals: Some(Vec::new()),
        ..Default::default()
    };
    let scene = doc.default_scene().or_else(|| doc.scenes().next());
    let mut stack: Vec<(gltf::Node, Mat4)> = match scene {
        Some(s) => s.nodes().map(|n| (n, Mat4::IDENTITY)).collect(),
        None => doc.nodes().map(|n| (n, Mat4::IDENTITY)).collect(),
    };
    while let Some((node, parent)) = stack.pop() {
        let m = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        stack.extend(node.children().map(|c| (c, m)));
        let Some(mesh) = node.mesh() else { continue };
        let normal_m = m.inverse().transpose();
        for prim in mesh.primitives() {
            if prim.mode() != gltf::mesh::Mode::Triangles {
                continue;
            }
            let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
            let Some(pos) = reader.read_positions() else {
                return Err(MeshError::Content {
                    path: name,
                    message: "primitive without POSITION".into(),
                });
            };
            let base = out.positions.len() as u32;
            out.positions
                .extend(pos.map(|p| m.transform_point3(Vec3::from(p))));
            let count = out.positions.len() - base as usize;
            match (reader.read_normals(), out.normals.as_mut()) {
                (Some(ns), Some(acc)) => acc.extend(ns.map(|n| {
                    normal_m
                        .transform_vector3(Vec3::from(n))
                        .normalize_or_zero()
                })),
                _ => out.normals = None,
            }
            let indices: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..count as u32).collect(),
            };
            if indices.iter().any(|&i| i as usize >= count) {
                return Err(MeshError::Content {
                    path: name,
                    message: "index out of range".into(),
                });
            }
            out.triangles.extend(
                indices
                    .chunks_exact(3)
                    .map(|t| [base + t[0], base + t[1], base + t[2]]),
            );
        }
    }
    if out.triangles.is_empty() {
        return Err(MeshError::Content {
            path: name,
            message: "no triangles".into(),
        });
    }
    Ok(out)
}

/// A square of side `size` in the xz plane centred at the origin, normal +Y, `k × k` quads.
pub fn plane(size: f32, k: u32) -> ObjectGeometry {
    let mut g = ObjectGeometry::default();
    for j in 0..=k {
        for i in 0..=k {
            let x = size * (i as f32 / k as f32 - 0.5);
            let z = size * (j as f32 / k as f32 - 0.5);
            g.positions.push(Vec3::new(x, 0.0, z));
        }
    }
    let idx = |i: u32, j: u32| j * (k + 1) + i;
    for j in 0..k {
        for i in 0..k {
            // Counter-clockwise seen from +Y: (x, z) → (x, z+1) → (x+1, z+1).
            let (a, b, c, d) = (idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j));
            g.triangles.push([a, b, c]);
            g.triangles.push([a, c, d]);
        }
    }
    g.normals = Some(vec![Vec3::Y; g.positions.len()]);
    g
}

/// Vertex normals weighted by each face's angle at the vertex (Thürmer and Wüthrich), as Mitsuba
/// computes them.
pub fn angle_weighted_normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; positions.len()];
    for t in triangles {
        let p = t.map(|i| positions[i as usize]);
        let face = (p[1] - p[0]).cross(p[2] - p[0]);
        if face.length_squared() == 0.0 {
            continue;
        }
        let face = face.normalize();
        for k in 0..3 {
            let e1 = (p[(k + 1) % 3] - p[k]).normalize_or_zero();
            let e2 = (p[(k + 2) % 3] - p[k]).normalize_or_zero();
            let angle = e1.dot(e2).clamp(-1.0, 1.0).acos();
            n[t[k] as usize] += face * angle;
        }
    }
    n.into_iter().map(|v| v.normalize_or_zero()).collect()
}

/// Splits every triangle into four at its edge midpoints until the mesh has at least `target`
/// vertices. The surface is unchanged (midpoints lie on the edges); new normals are the normalized
/// mean of the edge's end normals.
pub fn subdivide(g: &mut ObjectGeometry, normals: &mut Vec<Vec3>, target: u32) {
    while (g.positions.len() as u32) < target {
        let mut midpoint: HashMap<(u32, u32), u32> = HashMap::new();
        let mut tris = Vec::with_capacity(g.triangles.len() * 4);
        for t in &g.triangles {
            let mut mid = |a: u32, b: u32| -> u32 {
                let key = (a.min(b), a.max(b));
                *midpoint.entry(key).or_insert_with(|| {
                    let (pa, pb) = (g.positions[a as usize], g.positions[b as usize]);
                    g.positions.push(0.5 * (pa + pb));
                    let (na, nb) = (normals[a as usize], normals[b as usize]);
                    normals.push((na + nb).normalize_or(na));
                    (g.positions.len() - 1) as u32
                })
            };
            let (ab, bc, ca) = (mid(t[0], t[1]), mid(t[1], t[2]), mid(t[2], t[0]));
            tris.extend([[t[0], ab, ca], [ab, t[1], bc], [ca, bc, t[2]], [ab, bc, ca]]);
        }
        g.triangles = tris;
    }
}

/// Renumbers the vertices of `g` (positions, normals, triangle indices) along a 3D Hilbert curve
/// over its bounding box, 16 bits per axis. Vertex order is otherwise arbitrary (a glTF's, or
/// subdivision's, which appends midpoints level by level), and transport rows are stored by receiver
/// index: with neighbours in space next to each other in index, the receivers that see a direction
/// form long runs of consecutive rows, which relighting walks without reading row indices.
/// Deterministic; ties keep their order.
pub fn order_along_hilbert_curve(g: &mut ObjectGeometry) {
    let (lo, hi) = g.positions.iter().fold(
        (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
        |(a, b), &p| (a.min(p), b.max(p)),
    );
    let extent = (hi - lo).max_element().max(f32::MIN_POSITIVE);
    let cell = |p: Vec3| {
        let q = ((p - lo) / extent * 65535.0).clamp(Vec3::ZERO, Vec3::splat(65535.0));
        [q.x as u32, q.y as u32, q.z as u32]
    };
    let mut order: Vec<u32> = (0..g.positions.len() as u32).collect();
    order.sort_by_cached_key(|&v| hilbert_index(cell(g.positions[v as usize]), 16));
    let mut new_index = vec![0u32; order.len()];
    for (new, &old) in order.iter().enumerate() {
        new_index[old as usize] = new as u32;
    }
    g.positions = order.iter().map(|&v| g.positions[v as usize]).collect();
    if let Some(n) = &mut g.normals {
        *n = order.iter().map(|&v| n[v as usize]).collect();
    }
    for t in &mut g.triangles {
        *t = t.map(|v| new_index[v as usize]);
    }
}

/// Position along the 3D Hilbert curve of `bits` bits per axis of the cell with coordinates `x`
/// (each below `2^bits`, `bits` ≤ 21): consecutive indices are cells that share a face. Skilling's
/// transpose ("Programming the Hilbert curve", 2004), then the transposed bits interleaved, most
/// significant first.
pub fn hilbert_index(mut x: [u32; 3], bits: u32) -> u64 {
    let top = 1u32 << (bits - 1);
    // Inverse undo of the rotations and reflections, from the top bit down.
    let mut q = top;
    while q > 1 {
        let p = q - 1;
        for i in 0..3 {
            if x[i] & q != 0 {
                x[0] ^= p;
            } else {
                let t = (x[0] ^ x[i]) & p;
                x[0] ^= t;
                x[i] ^= t;
            }
        }
        q >>= 1;
    }
    // Gray encode.
    x[1] ^= x[0];
    x[2] ^= x[1];
    let mut t = 0;
    let mut q = top;
    while q > 1 {
        if x[2] & q != 0 {
            t ^= q - 1;
        }
        q >>= 1;
    }
    for v in &mut x {
        *v ^= t;
    }
    let mut h = 0u64;
    for b in (0..bits).rev() {
        for v in x {
            h = (h << 1) | ((v >> b) & 1) as u64;
        }
    }
    h
}

/// A scene ready to bake: manifest, world-space geometry and materials.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The manifest it came from.
    pub manifest: SceneManifest,
    /// World-space geometry.
    pub mesh: SceneMesh,
    /// Materials, indexed by [`SceneMesh::vertex_material`].
    pub materials: Vec<(String, Material)>,
    /// SHA-256 (hex) of the geometry and materials: bakes record it to detect stale transport.
    pub hash: String,
}

/// Why a scene could not be assembled.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The manifest.
    #[error(transparent)]
    Manifest(#[from] crate::manifest::ManifestError),
    /// An object's geometry.
    #[error("object {object:?}: {source}")]
    Mesh { object: String, source: MeshError },
}

impl Scene {
    /// Loads a manifest file and everything it references.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        Self::from_manifest(SceneManifest::load(path)?)
    }

    /// Loads the geometry of a parsed manifest.
    pub fn from_manifest(manifest: SceneManifest) -> Result<Self, SceneError> {
        let materials: Vec<(String, Material)> = manifest
            .materials
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let mut mesh = SceneMesh::default();
        for o in &manifest.objects {
            let mat = materials
                .iter()
                .position(|(n, _)| *n == o.material)
                .unwrap() as u16;
            let err = |source| SceneError::Mesh {
                object: o.name.clone(),
                source,
            };
            let g = object_geometry(&manifest, o).map_err(err)?;
            append(&mut mesh, o, g, mat).map_err(err)?;
        }
        let hash = geometry_hash(&mesh, &materials);
        Ok(Self {
            manifest,
            mesh,
            materials,
            hash,
        })
    }
}

fn object_geometry(manifest: &SceneManifest, o: &ObjectSpec) -> Result<ObjectGeometry, MeshError> {
    let mut g = match (&o.mesh, o.plane) {
        (Some(path), _) => load_gltf(&manifest.resolve(path))?,
        (None, Some(p)) => plane(p.size, p.subdivisions),
        (None, None) => unreachable!("validated manifest"),
    };
    let mut normals = match (o.normals, g.normals.take()) {
        (NormalSource::File, Some(n)) => n,
        _ => angle_weighted_normals(&g.positions, &g.triangles),
    };
    if let Some(target) = o.subdivide_to {
        subdivide(&mut g, &mut normals, target);
    }
    g.normals = Some(normals);
    order_along_hilbert_curve(&mut g);
    Ok(g)
}

fn append(
    mesh: &mut SceneMesh,
    o: &ObjectSpec,
    g: ObjectGeometry,
    mat: u16,
) -> Result<(), MeshError> {
    let rot = Quat::from_rotation_y(o.rotation_y_deg.to_radians())
        * Quat::from_rotation_x(o.rotation_x_deg.to_radians());
    let m =
        Mat4::from_scale_rotation_translation(Vec3::splat(o.scale), rot, Vec3::from(o.translation));
    let base = mesh.positions.len();
    if base + g.positions.len() >= u32::MAX as usize {
        return Err(MeshError::TooLarge);
    }
    let tri_base = mesh.triangles.len() as u32;
    mesh.positions
        .extend(g.positions.iter().map(|&p| m.transform_point3(p)));
    mesh.normals
        .extend(g.normals.unwrap().iter().map(|&n| rot * n));
    mesh.vertex_material
        .extend(std::iter::repeat_n(mat, g.positions.len()));
    mesh.triangles
        .extend(g.triangles.iter().map(|t| t.map(|i| i + base as u32)));
    mesh.triangle_material
        .extend(std::iter::repeat_n(mat, g.triangles.len()));
    mesh.objects.push(ObjectRange {
        name: o.name.clone(),
        vertices: base as u32..mesh.positions.len() as u32,
        triangles: tri_base..mesh.triangles.len() as u32,
    });
    Ok(())
}

fn geometry_hash(mesh: &SceneMesh, materials: &[(String, Material)]) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for p in &mesh.positions {
        h.update(bytemuck_vec3(*p));
    }
    for n in &mesh.normals {
        h.update(bytemuck_vec3(*n));
    }
    for t in &mesh.triangles {
        for i in t {
            h.update(i.to_le_bytes());
        }
    }
    for m in &mesh.vertex_material {
        h.update(m.to_le_bytes());
    }
    h.update(serde_json::to_vec(materials).unwrap_or_default());
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

fn bytemuck_vec3(v: Vec3) -> [u8; 12] {
    let mut b = [0u8; 12];
    b[..4].copy_from_slice(&v.x.to_le_bytes());
    b[4..8].copy_from_slice(&v.y.to_le_bytes());
    b[8..].copy_from_slice(&v.z.to_le_bytes());
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_is_ccw_from_above() {
        let g = plane(2.0, 3);
        assert_eq!(g.positions.len(), 16);
        for t in &g.triangles {
            let p = t.map(|i| g.positions[i as usize]);
            assert!((p[1] - p[0]).cross(p[2] - p[0]).y > 0.0);
        }
    }

    #[test]
    fn subdivision_keeps_the_surface() {
        let mut g = plane(2.0, 1);
        let mut n = g.normals.take().unwrap();
        subdivide(&mut g, &mut n, 20);
        assert!(g.positions.len() >= 20);
        assert_eq!(g.positions.len(), n.len());
        // 2 → 8 → 32 triangles; total area unchanged.
        assert_eq!(g.triangles.len(), 32);
        let area: f32 = g
            .triangles
            .iter()
            .map(|t| {
                let p = t.map(|i| g.positions[i as usize]);
                0.5 * (p[1] - p[0]).cross(p[2] - p[0]).length()
            })
            .sum();
        assert!((area - 4.0).abs() < 1e-5);
    }

    #[test]
    fn hilbert_curve_steps_to_a_face_neighbour() {
        // Every cell of an 8³ grid once, each next to the one before.
        let mut cells: Vec<[u32; 3]> = (0..512).map(|i| [i % 8, i / 8 % 8, i / 64]).collect();
        cells.sort_by_key(|&c| hilbert_index(c, 3));
        let keys: Vec<u64> = cells.iter().map(|&c| hilbert_index(c, 3)).collect();
        assert_eq!(keys, (0..512).collect::<Vec<u64>>());
        for w in cells.windows(2) {
            let d: u32 = (0..3).map(|k| w[0][k].abs_diff(w[1][k])).sum();
            assert_eq!(d, 1, "{:?} → {:?}", w[0], w[1]);
        }
    }

    #[test]
    fn hilbert_order_renumbers_consistently() {
        let mut g = plane(2.0, 15);
        let before: Vec<[Vec3; 3]> = g
            .triangles
            .iter()
            .map(|t| t.map(|i| g.positions[i as usize]))
            .collect();
        order_along_hilbert_curve(&mut g);
        let after: Vec<[Vec3; 3]> = g
            .triangles
            .iter()
            .map(|t| t.map(|i| g.positions[i as usize]))
            .collect();
        assert_eq!(before, after);
        assert_eq!(g.normals.as_ref().unwrap().len(), 256);
        let steps: Vec<f32> = g
            .positions
            .windows(2)
            .map(|w| (w[1] - w[0]).length() / (2.0 / 15.0))
            .collect();
        // Along the curve, nearly every step is to a grid neighbour (238 of 255 here; the 3D curve
        // leaves the plane's slice now and then) and none is long.
        let neighbours = steps.iter().filter(|&&d| (d - 1.0).abs() < 1e-4).count();
        assert!(
            neighbours >= 230,
            "{neighbours} of 255 steps to a neighbour"
        );
        assert!(steps.iter().all(|&d| d < 8.0), "{steps:?}");
    }

    #[test]
    fn bundled_bunny_loads_and_matches_the_reference_bounds() {
        let g = load_gltf(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/models/bunny.gltf"
        )))
        .unwrap();
        assert_eq!(g.positions.len(), 2826);
        assert_eq!(g.triangles.len(), 5648);
        let min = g
            .positions
            .iter()
            .fold(Vec3::splat(f32::MAX), |a, &b| a.min(b));
        assert!((min - Vec3::new(-0.913_770_8, -0.891_041_6, -0.696_372_4)).length() < 1e-6);
    }
}
