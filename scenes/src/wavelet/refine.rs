//! Adaptive vertex receivers: the mesh refined where neighbouring vertices' transport differs.
//!
//! Vertex receivers interpolate transport linearly across triangles, so a shadow boundary that
//! falls between two vertices comes out as a blur the size of the triangle. Refinement puts more
//! vertices where that happens, up to a vertex budget, and bakes them as receivers on the same
//! surface (new vertices are edge midpoints: the geometry the rasterizer draws does not change).
//!
//! How a difference is measured: each vertex's transport row is summarized by its radiance under a
//! set of probe lightings, one number each (by Parseval, the dot product of its Haar row with the
//! probe's coefficients): the scene's own environments at four rotations each, and twelve small
//! suns spread over the sphere (one texel each, for sharp shadows from any direction, and for
//! scenes without environments). An edge's difference is the largest, over the probes, of the two
//! ends' radiance difference in units of that probe's mean radiance over all vertices (at least a
//! thousandth of the brightest probe's), times the edge's length: an edge's share of the image
//! error grows with the area its triangles cover, and the same difference across a long edge of
//! the floor blurs more of the picture than across a short one on a finely tessellated model. Each
//! round
//! splits the edges of largest difference (at most a quarter more vertices per round, so that
//! later rounds see the refined mesh), bakes the midpoints, and measures again, until the budget
//! is spent or no edge differs by more than 0.1%.
//!
//! Splitting keeps the mesh conforming: a triangle with one, two or three split edges becomes two,
//! three (the quad cut along its shorter diagonal) or four triangles, wound as the original.
//! Midpoint normals are the normalized mean of the end normals, as subdivision's.

use std::collections::HashMap;

use glam::Vec3;
use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use protocol::{haar, CubemapLayout};
use rayon::prelude::*;

use crate::bake::{
    compress_row, receiver_rng, split_colour, BakeError, BakeSettings, Context, ShadingPoint,
    Tracer,
};
use crate::mesh::{hilbert_index, Scene};

/// A refined vertex bake, vertices ordered along a Hilbert curve per object.
pub(super) struct RefinedBake {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub tints: Vec<[f32; 3]>,
    /// Each vertex's Haar row, truncated.
    pub rows: Vec<HaarRow>,
    pub rays: u64,
}

/// A transport row in the Haar basis, truncated: `(coefficient index, value)`, ascending.
type HaarRow = Vec<(u32, f32)>;

/// Rotations of each environment probe, degrees.
const PROBE_ROTATIONS: [f32; 4] = [0.0, 90.0, 180.0, 270.0];

/// Directions of the sun probes: three elevations above the horizon at staggered azimuths, and
/// three below it (surfaces facing down see those).
fn sun_directions() -> Vec<Vec3> {
    let mut out = Vec::new();
    for (elevation, count, offset) in [(15f32, 4, 0.0f32), (40.0, 3, 30.0), (70.0, 2, 60.0)] {
        for k in 0..count {
            let azimuth = (offset + 360.0 * k as f32 / count as f32).to_radians();
            let (e, a) = (elevation.to_radians(), azimuth);
            out.push(Vec3::new(e.cos() * a.sin(), e.sin(), -e.cos() * a.cos()));
        }
    }
    for azimuth in [0f32, 120.0, 240.0] {
        let (e, a) = ((-40f32).to_radians(), azimuth.to_radians());
        out.push(Vec3::new(e.cos() * a.sin(), e.sin(), -e.cos() * a.cos()));
    }
    out
}

/// The probe lightings as dense Haar coefficients (luminance).
fn probes(scene: &Scene, layout: CubemapLayout) -> Vec<Vec<f32>> {
    let mut probes = Vec::new();
    for path in scene.manifest.environments.values() {
        // A map that cannot be read is no reason to fail the bake: the suns still probe it.
        let Ok(env) = crate::environment::load_environment(&scene.manifest.resolve(path)) else {
            tracing::warn!(environment = %path.display(), "cannot load environment; refinement probes without it");
            continue;
        };
        let sampling = protocol::environment::CubemapSampling::new(
            layout,
            env.image.width,
            env.image.height,
            0,
        );
        let padded = protocol::environment::PaddedImage::new(&env.image);
        for rotation_deg in PROBE_ROTATIONS {
            let cube = sampling.project(
                &padded,
                EnvironmentTransform {
                    rotation_deg,
                    exposure_ev: 0.0,
                },
            );
            let luminance: Vec<f32> = cube
                .texels
                .iter()
                .map(|t| 0.2126 * t[0] + 0.7152 * t[1] + 0.0722 * t[2])
                .collect();
            probes.push(haar::forward_cubemap(layout, &luminance));
        }
    }
    for d in sun_directions() {
        let mut texels = vec![0f32; layout.texel_count()];
        texels[layout.texel_of_direction(d)] = 1.0;
        probes.push(haar::forward_cubemap(layout, &texels));
    }
    probes
}

/// The mesh being refined, with every vertex's bake.
struct Refinement {
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    material: Vec<u16>,
    object: Vec<u16>,
    triangles: Vec<[u32; 3]>,
    rows: Vec<HaarRow>,
    /// `probes` radiances per vertex.
    signatures: Vec<f32>,
}

/// Bakes `scene`'s vertices, refining the mesh to at most `budget` vertices (see the module docs).
pub(super) fn bake_refined(
    scene: &Scene,
    settings: &BakeSettings,
    layout: CubemapLayout,
    budget: u32,
    progress: &ProgressBar,
) -> Result<RefinedBake, BakeError> {
    let m = &scene.mesh;
    if (budget as usize) < m.positions.len() {
        return Err(BakeError::Settings(format!(
            "adaptive_vertices {budget} is below the scene's {} vertices",
            m.positions.len()
        )));
    }
    let tracer = Tracer::new(scene);
    let ctx = Context::new(scene, &tracer, layout, settings);
    let probes = probes(scene, layout);
    let count = probes.len();
    let mut object = vec![0u16; m.positions.len()];
    for (k, o) in m.objects.iter().enumerate() {
        object[o.vertices.start as usize..o.vertices.end as usize].fill(k as u16);
    }
    let mut mesh = Refinement {
        positions: m.positions.clone(),
        normals: m.normals.clone(),
        material: m.vertex_material.clone(),
        object,
        triangles: m.triangles.clone(),
        rows: Vec::new(),
        signatures: Vec::new(),
    };
    progress.set_length(budget as u64);
    // Bakes the vertices from `first` on: rows and signatures, in parallel, deterministically.
    let bake_from = |mesh: &mut Refinement, first: usize| {
        let texels = layout.texel_count();
        let baked: Vec<(HaarRow, Vec<f32>)> = (first..mesh.positions.len())
            .into_par_iter()
            .map_init(
                || vec![0f32; texels],
                |row, v| {
                    let point = ShadingPoint {
                        position: mesh.positions[v],
                        normal: mesh.normals[v],
                        offset_normal: mesh.normals[v],
                        wo: None,
                        material: mesh.material[v],
                    };
                    let mut rng = receiver_rng(settings.seed, 1, v);
                    ctx.trace_row(&[Some(point)], &mut rng, row, false);
                    let compressed = compress_row(layout, row, settings.truncation);
                    let signature = probes
                        .iter()
                        .map(|p| compressed.iter().map(|&(i, x)| x * p[i as usize]).sum())
                        .collect();
                    progress.inc(1);
                    (compressed, signature)
                },
            )
            .collect();
        for (row, signature) in baked {
            mesh.rows.push(row);
            mesh.signatures.extend_from_slice(&signature);
        }
    };
    bake_from(&mut mesh, 0);
    // Each probe's mean radiance over the scene's own vertices: the unit of difference; at least a
    // thousandth of the brightest probe's, so that a probe that lights almost nothing (a sun below
    // a floor) does not magnify rounding into differences.
    let means: Vec<f64> = (0..count)
        .map(|p| {
            let sum: f64 = mesh
                .signatures
                .chunks_exact(count)
                .map(|s| s[p].abs() as f64)
                .sum();
            sum / mesh.positions.len() as f64
        })
        .collect();
    let floor = 1e-3 * means.iter().fold(0f64, |m, &x| m.max(x));
    let scale: Vec<f32> = means
        .iter()
        .map(|&m| m.max(floor).max(1e-30) as f32)
        .collect();
    while mesh.positions.len() < budget as usize {
        let split = edges_to_split(&mesh, &scale, count, budget as usize);
        if split.is_empty() {
            break;
        }
        let first = mesh.positions.len();
        split_edges(&mut mesh, &split);
        bake_from(&mut mesh, first);
    }
    let rays = ctx.rays.load(std::sync::atomic::Ordering::Relaxed);
    Ok(finish(scene, mesh, rays))
}

/// The edges to split this round: the largest differences above 0.1%, at most a quarter of the
/// vertex count and what is left of the budget.
fn edges_to_split(
    mesh: &Refinement,
    scale: &[f32],
    count: usize,
    budget: usize,
) -> Vec<(u32, u32)> {
    let mut edges: Vec<(u32, u32)> = mesh
        .triangles
        .iter()
        .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
        .map(|(a, b)| (a.min(b), a.max(b)))
        .collect();
    edges.par_sort_unstable();
    edges.dedup();
    let signature = |v: u32| &mesh.signatures[v as usize * count..][..count];
    let mut scored: Vec<(f32, (u32, u32))> = edges
        .par_iter()
        .map(|&(a, b)| {
            let (sa, sb) = (signature(a), signature(b));
            let d = (0..count)
                .map(|p| (sa[p] - sb[p]).abs() / scale[p])
                .fold(0f32, f32::max);
            let length = mesh.positions[a as usize].distance(mesh.positions[b as usize]);
            (d * length, (a, b))
        })
        .filter(|(d, _)| *d > 0.0)
        .collect();
    let room = (budget - mesh.positions.len()).min((mesh.positions.len() / 4).max(1));
    if scored.len() > room {
        scored.select_nth_unstable_by(room, |x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        scored.truncate(room);
    }
    let mut split: Vec<(u32, u32)> = scored.into_iter().map(|(_, e)| e).collect();
    split.sort_unstable();
    split
}

/// Splits `edges` (sorted) at their midpoints and re-triangulates, conforming.
fn split_edges(mesh: &mut Refinement, edges: &[(u32, u32)]) {
    let mut midpoint: HashMap<(u32, u32), u32> = HashMap::with_capacity(edges.len());
    for &(a, b) in edges {
        let (pa, pb) = (mesh.positions[a as usize], mesh.positions[b as usize]);
        let (na, nb) = (mesh.normals[a as usize], mesh.normals[b as usize]);
        midpoint.insert((a, b), mesh.positions.len() as u32);
        mesh.positions.push(0.5 * (pa + pb));
        mesh.normals.push((na + nb).normalize_or(na));
        mesh.material.push(mesh.material[a as usize]);
        mesh.object.push(mesh.object[a as usize]);
    }
    let mid = |a: u32, b: u32| midpoint.get(&(a.min(b), a.max(b))).copied();
    let positions = &mesh.positions;
    let mut triangles = Vec::with_capacity(mesh.triangles.len() + 3 * edges.len());
    for &t in &mesh.triangles {
        let m = [mid(t[0], t[1]), mid(t[1], t[2]), mid(t[2], t[0])];
        match m.iter().filter(|x| x.is_some()).count() {
            0 => triangles.push(t),
            3 => {
                let [m0, m1, m2] = m.map(Option::unwrap);
                triangles.extend([[t[0], m0, m2], [m0, t[1], m1], [m2, m1, t[2]], [m0, m1, m2]]);
            }
            1 => {
                let k = m.iter().position(Option::is_some).unwrap();
                let (a, b, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
                let mk = m[k].unwrap();
                triangles.extend([[a, mk, c], [mk, b, c]]);
            }
            _ => {
                // The unsplit edge is (c, a); edges (a, b) and (b, c) carry midpoints.
                let k = (0..3)
                    .find(|&k| m[k].is_some() && m[(k + 1) % 3].is_some())
                    .unwrap();
                let (a, b, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
                let (mab, mbc) = (m[k].unwrap(), m[(k + 1) % 3].unwrap());
                triangles.push([mab, b, mbc]);
                let p = |v: u32| positions[v as usize];
                // The quad a, mab, mbc, c along its shorter diagonal.
                if (p(a) - p(mbc)).length_squared() <= (p(mab) - p(c)).length_squared() {
                    triangles.extend([[a, mab, mbc], [a, mbc, c]]);
                } else {
                    triangles.extend([[a, mab, c], [mab, mbc, c]]);
                }
            }
        }
    }
    mesh.triangles = triangles;
}

/// Orders the refined vertices by object, then along a Hilbert curve over each object's bounding
/// box (as `mesh::order_along_hilbert_curve` does for every scene), and assembles the bake.
fn finish(scene: &Scene, mesh: Refinement, rays: u64) -> RefinedBake {
    let objects = scene.mesh.objects.len();
    let mut bounds = vec![(Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)); objects];
    for (p, &o) in mesh.positions.iter().zip(&mesh.object) {
        let b = &mut bounds[o as usize];
        *b = (b.0.min(*p), b.1.max(*p));
    }
    let key = |v: usize| {
        let (lo, hi) = bounds[mesh.object[v] as usize];
        let extent = (hi - lo).max_element().max(f32::MIN_POSITIVE);
        let q =
            ((mesh.positions[v] - lo) / extent * 65535.0).clamp(Vec3::ZERO, Vec3::splat(65535.0));
        (
            mesh.object[v],
            hilbert_index([q.x as u32, q.y as u32, q.z as u32], 16),
        )
    };
    let mut order: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    order.sort_by_cached_key(|&v| key(v as usize));
    let mut new_index = vec![0u32; order.len()];
    for (new, &old) in order.iter().enumerate() {
        new_index[old as usize] = new as u32;
    }
    let tint_of: Vec<[f32; 3]> = scene
        .materials
        .iter()
        .map(|(_, m)| split_colour(m.diffuse_albedo()).1)
        .collect();
    let mut rows: Vec<Option<HaarRow>> = mesh.rows.into_iter().map(Some).collect();
    RefinedBake {
        positions: order
            .iter()
            .map(|&v| mesh.positions[v as usize].to_array())
            .collect(),
        normals: order
            .iter()
            .map(|&v| mesh.normals[v as usize].to_array())
            .collect(),
        triangles: mesh
            .triangles
            .iter()
            .map(|t| t.map(|v| new_index[v as usize]))
            .collect(),
        tints: order
            .iter()
            .map(|&v| tint_of[mesh.material[v as usize] as usize])
            .collect(),
        rows: order
            .iter()
            .map(|&v| rows[v as usize].take().unwrap())
            .collect(),
        rays,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifest::SceneManifest;
    use crate::transport::ReceiverGeometry;
    use crate::wavelet::WaveletTransportFile;

    /// A 4×4 floor (a 17×17 grid) under a small square roof, low enough that its shadows under
    /// every probe sun (15° and more above the horizon) fall within a unit of the centre.
    const SHADOWED_FLOOR: &str = r#"
name = "shadowed-floor"
[[objects]]
name = "floor"
plane = { size = 4.0, subdivisions = 16 }
material = "m"
[[objects]]
name = "roof"
plane = { size = 0.6 }
translation = [0.0, 0.1, 0.0]
material = "m"
[materials.m]
type = "lambertian"
albedo = [0.8, 0.8, 0.8]
"#;

    fn refined_bake(budget: Option<u32>) -> (Scene, WaveletTransportFile) {
        let manifest =
            SceneManifest::parse(SHADOWED_FLOOR, std::path::PathBuf::from("."), "t").unwrap();
        let scene = Scene::from_manifest(manifest).unwrap();
        // Enough rays that texel noise stays below the shadows' differences.
        let settings = BakeSettings {
            resolution: 16,
            samples_per_texel: 4,
            adaptive_vertices: budget,
            ..BakeSettings::default()
        };
        let file = crate::wavelet::bake_wavelet(
            &scene,
            &crate::bake::ReceiverSpec::Vertices,
            &settings,
            &ProgressBar::hidden(),
        )
        .unwrap();
        (scene, file)
    }

    fn mesh(file: &WaveletTransportFile) -> (&[[f32; 3]], &[[u32; 3]]) {
        match &file.geometry {
            ReceiverGeometry::Vertices {
                positions,
                triangles,
                ..
            } => (positions, triangles),
            ReceiverGeometry::Pixels { .. } => panic!("vertex receivers"),
        }
    }

    #[test]
    fn refinement_keeps_the_surface_and_refines_where_shadows_fall() {
        let (scene, file) = refined_bake(Some(600));
        let initial = scene.mesh.positions.len();
        let (positions, triangles) = mesh(&file);
        assert_eq!(positions.len(), 600);
        assert_eq!(file.transport.receivers as usize, 600);
        assert_eq!(file.tints.len(), 600);
        let p = |v: u32| Vec3::from(positions[v as usize]);
        // The same surface: total area, every triangle still facing up, and a conforming mesh
        // (no edge shared by more than two triangles, every edge of a triangle inside the floor
        // shared by exactly two).
        let area = |t: &[u32; 3]| (p(t[1]) - p(t[0])).cross(p(t[2]) - p(t[0]));
        let total: f32 = triangles.iter().map(|t| area(t).length() * 0.5).sum();
        let original: f32 = scene
            .mesh
            .triangles
            .iter()
            .map(|t| {
                let q = |v: u32| scene.mesh.positions[v as usize];
                (q(t[1]) - q(t[0])).cross(q(t[2]) - q(t[0])).length() * 0.5
            })
            .sum();
        assert!(
            (total - original).abs() < 1e-4 * original,
            "{total} vs {original}"
        );
        assert!(triangles.iter().all(|t| area(t).y > 0.0));
        let mut uses: HashMap<(u32, u32), u32> = HashMap::new();
        for t in triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *uses.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        for (&(a, b), &n) in &uses {
            let on_border = |v: u32| {
                let q = p(v);
                q.x.abs().max(q.z.abs()) > 1.999 || q.y > 0.05
            };
            if on_border(a) && on_border(b) {
                assert!(n <= 2);
            } else {
                assert_eq!(n, 2, "edge {a}-{b} ({}, {}) in {n} triangles", p(a), p(b));
            }
        }
        // The new floor vertices gather around the roof's shadows: most lie within a unit of the
        // centre (a fifth of the floor's area).
        let floor: Vec<Vec3> = positions
            .iter()
            .map(|&q| Vec3::from(q))
            .filter(|q| q.y.abs() < 1e-6)
            .collect();
        let near = floor.iter().filter(|q| q.x.hypot(q.z) < 1.0).count();
        let original_floor = 17 * 17;
        let original_near = scene
            .mesh
            .positions
            .iter()
            .filter(|q| q.y.abs() < 1e-6 && q.x.hypot(q.z) < 1.0)
            .count();
        let added = floor.len() - original_floor;
        assert!(added > 100, "{added} floor vertices added");
        assert!(
            (near - original_near) as f64 > 0.6 * added as f64,
            "{} of {added} new floor vertices near the roof",
            near - original_near
        );
        assert!(600 > initial);
    }

    #[test]
    fn refinement_is_deterministic_and_bounded() {
        let (_, a) = refined_bake(Some(450));
        let (_, b) = refined_bake(Some(450));
        assert_eq!(a.geometry, b.geometry);
        assert_eq!(a.transport, b.transport);
        // A budget of the scene's own vertex count refines nothing; a smaller one is refused.
        let (scene, same) = refined_bake(Some(293));
        assert_eq!(scene.mesh.positions.len(), 293);
        let (_, plain) = refined_bake(None);
        assert_eq!(mesh(&same).1.len(), mesh(&plain).1.len());
        let settings = BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            adaptive_vertices: Some(100),
            ..BakeSettings::default()
        };
        assert!(matches!(
            crate::wavelet::bake_wavelet(
                &scene,
                &crate::bake::ReceiverSpec::Vertices,
                &settings,
                &ProgressBar::hidden()
            ),
            Err(BakeError::Settings(_))
        ));
        let bounces = BakeSettings {
            bounces: 1,
            adaptive_vertices: Some(400),
            ..settings
        };
        assert!(matches!(bounces.validate(), Err(BakeError::Settings(_))));
    }
}
