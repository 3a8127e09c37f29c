//! `relight bench triple`: the triple-product mode's frame time for a full change (view and
//! lighting), a view-only change and a lighting-only change, against the paper's per-vertex lazy
//! triple product, at several vertex counts and lighting term counts, in one run.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use protocol::{CubemapLayout, Weighting};
use rayon::prelude::*;
use relight_server::gpu::{GpuContext, GpuScene};
use relight_server::lighting::ProjectedEnvironment;
use relight_server::raster::vertices_facing;
use relight_server::triple::gpu::{GpuTriple, TripleInputs};
use relight_server::triple::materials::{REFLECTION_RESOLUTION, TABLE_TOLERANCE};
use relight_server::triple::{
    relight, relight_in_order, relight_lazy, select, GatherOrder, LightingProducts, TripleMaterial,
    VertexLobe,
};
use scenes::bake::BakeSettings;
use scenes::brdf::family::{FamilyFile, FamilyKind, FamilyMeta, FamilySpec};
use scenes::brdf::lobe::ReflectionBrdf;
use scenes::brdf::table::LobeTable;
use scenes::brdf::Material;
use scenes::load_environment;
use scenes::triple::bake::bake_visibility;

/// `scene`'s vertices on `gpu` (with an empty wavelet matrix: the gather writes the frame's
/// radiance) and `visibility` beside them.
fn gpu_scene(
    gpu: &Arc<GpuContext>,
    scene: &scenes::Scene,
    visibility: &scenes::triple::VisibilityRows,
) -> Result<(GpuScene, GpuTriple)> {
    let file = crate::bench::empty_wavelet(scene, visibility.layout);
    let gpu_scene = GpuScene::upload(gpu, &file)?;
    let positions: Vec<[f32; 3]> = scene.mesh.positions.iter().map(|p| p.to_array()).collect();
    let triple = GpuTriple::upload(gpu, visibility, &positions, &scene.mesh.triangles)?;
    Ok((gpu_scene, triple))
}

/// Vertex texels (vertices × 6N²) up to which the bench keeps untruncated visibility rows: 100K
/// vertices at 6×64² (about 2.5 · 10⁹) fit in this machine's memory.
const UNTRUNCATED_TEXELS: usize = 3_000_000_000;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs the benchmark at `vertices` (the demo scene grown, every material a GGX conductor), with
/// the GPU gather beside the CPU's where `gpu` is given.
pub fn run(
    vertex_counts: &[u32],
    resolution: u32,
    term_counts: &[usize],
    gpu: Option<Arc<GpuContext>>,
) -> Result<()> {
    // The still and moving cameras and the truncation are measured at one term count: 500, or
    // the most asked for.
    let detail = match term_counts.contains(&500) {
        true => 500,
        false => *term_counts.iter().max().context("no term count")?,
    };
    println!("## triple product: frame time by change (6×{resolution}², GGX α 0.2, table tolerance {TABLE_TOLERANCE})");
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let env = load_environment(&root.join("scenes/assets/envs/studio.exr"))?;
    let layout = CubemapLayout::new(resolution)?;
    let material = Material::RoughConductor {
        alpha: 0.2,
        specular_reflectance: [0.95, 0.64, 0.54],
        eta: None,
        k: None,
    };
    let start = Instant::now();
    let brdf = ReflectionBrdf::new(&material);
    let table = LobeTable::build(
        brdf.shape,
        layout,
        CubemapLayout::new(brdf.shape.reflection_grid(REFLECTION_RESOLUTION))?,
        TABLE_TOLERANCE,
    );
    println!(
        "lobe table: 6×{}² reflection grid, {:.1} s to build, {:.2} MiB ({:.1}% of dense), {:.0} coefficients a row",
        table.reflections.resolution(),
        start.elapsed().as_secs_f64(),
        table.bytes() as f64 / (1 << 20) as f64,
        100.0 * table.bytes() as f64 / table.dense_bytes() as f64,
        table.indices.len() as f64 / table.reflections.texel_count() as f64,
    );
    let materials = vec![TripleMaterial {
        brdf: std::sync::Arc::new(brdf),
        table: std::sync::Arc::new(table),
    }];
    let (mut rows, mut truncation, mut gpu_rows) = (vec![], vec![], vec![]);
    let (mut still, mut moving, mut orders, mut sessions) = (vec![], vec![], vec![], vec![]);
    println!();
    println!("| vertices | terms | visibility B/vertex | full ms | view-only ms | lighting-only ms | lazy (paper) ms | lazy / full |");
    println!("|---|---|---|---|---|---|---|---|");
    for &n in vertex_counts {
        let mut scene = crate::bench::demo_scene(Some(n))?;
        for (_, m) in scene.materials.iter_mut() {
            *m = material.clone();
        }
        // Untruncated (every coefficient above 1e-6), and as `bake --mode triple` keeps it. Rows
        // of more than UNTRUNCATED_TEXELS vertex texels in all are baked to their 1,024 largest
        // coefficients instead (300K vertices at 6×64² untruncated took past this machine's 24 GiB),
        // and the truncation table is left out.
        let untruncated = n as usize * 6 * (resolution * resolution) as usize <= UNTRUNCATED_TEXELS;
        let settings = BakeSettings {
            resolution,
            samples_per_texel: 1,
            truncation: match untruncated {
                true => BakeSettings::default().truncation,
                false => scenes::transport::Truncation::TopK(1024),
            },
            ..BakeSettings::default()
        };
        // Rows baked to their 1,024 largest coefficients are kept under target/bench-cache (a
        // 300K-vertex bake at 6×64² takes about 17 minutes here); untruncated ones would be GiBs.
        let visibility = match untruncated {
            true => bake_visibility(&scene, &settings, &ProgressBar::hidden())?,
            false => cached_visibility(&scene, &settings)?,
        };
        let baked = visibility.top_k(512);
        let positions: Vec<[f32; 3]> = scene.mesh.positions.iter().map(|p| p.to_array()).collect();
        let normals: Vec<[f32; 3]> = scene.mesh.normals.iter().map(|p| p.to_array()).collect();
        let material_of = vec![0u16; positions.len()];
        let mesh = relight_server::raster::RasterMesh {
            positions: &positions,
            triangles: &scene.mesh.triangles,
        };
        let lens = default_camera(&scene)?;
        let camera = |eye: Vec3| protocol::Camera {
            origin: eye.to_array(),
            ..lens
        };
        let eyes: Vec<Vec3> = (0..6)
            .map(|k| {
                let a = k as f32 * 0.35;
                Vec3::new(2.6 * a.sin(), 0.8, 2.6 * a.cos())
            })
            .collect();
        let project = |rotation: f32| {
            ProjectedEnvironment::new(
                &env.image,
                layout,
                EnvironmentTransform {
                    rotation_deg: rotation,
                    exposure_ev: 0.0,
                },
            )
        };
        let projections: Vec<ProjectedEnvironment> =
            (0..6).map(|k| project(20.0 * k as f32)).collect();
        for &terms in term_counts {
            let lights = projections
                .iter()
                .map(|p| p.approximate(terms, Weighting::Area, None))
                .collect::<Result<Vec<_>, _>>()?;
            // Each change, timed from the edit to the radiance: the selection on the CPU, the
            // products on the CPU (`on_cpu`) or the GPU, then the gather on the CPU or the GPU; of
            // every vertex, or (`facing`) of those that may face the view, as a GPU frame's
            // (`raster::vertices_facing` of the scene's default camera moved to the eye).
            let changes =
                |on_cpu: bool,
                 facing: bool,
                 gather: &mut dyn FnMut(&[VertexLobe], &LightingProducts, u64)| {
                    let (mut full, mut view, mut light) = (vec![], vec![], vec![]);
                    let look = |eye: Vec3| {
                        let read = facing.then(|| vertices_facing(mesh, &camera(eye)));
                        let selection = relight_server::triple::select_for(
                            &positions,
                            &normals,
                            &material_of,
                            &materials,
                            eye,
                            read.as_deref(),
                        );
                        (selection, read)
                    };
                    let prepare = |products: &mut LightingProducts,
                               (selection, read): &(Vec<VertexLobe>, Option<Vec<bool>>)| {
                    products.prepare_rows(&materials, selection, read.as_deref(), |_| on_cpu);
                };
                    let mut looked = look(eyes[0]);
                    let mut products = LightingProducts::new(layout, &lights[0]);
                    prepare(&mut products, &looked);
                    gather(&looked.0, &products, 0);
                    for k in 1..eyes.len() {
                        // Full change: new view and new lighting (the products' buffers reused, as a
                        // session's cache reuses them).
                        let t = Instant::now();
                        looked = look(eyes[k]);
                        products.set_lighting(&lights[k]);
                        prepare(&mut products, &looked);
                        gather(&looked.0, &products, k as u64);
                        full.push(t.elapsed().as_secs_f64() * 1e3);
                        // View only: the products of this lighting are kept.
                        let t = Instant::now();
                        looked = look(eyes[k - 1]);
                        prepare(&mut products, &looked);
                        gather(&looked.0, &products, k as u64);
                        view.push(t.elapsed().as_secs_f64() * 1e3);
                        // Lighting only: the view's selection is kept.
                        let t = Instant::now();
                        products.set_lighting(&lights[k - 1]);
                        prepare(&mut products, &looked);
                        gather(&looked.0, &products, 100 + k as u64);
                        light.push(t.elapsed().as_secs_f64() * 1e3);
                    }
                    (median(full), median(view), median(light))
                };
            let (full, view, light) = changes(true, false, &mut |selection, products, _| {
                std::hint::black_box(relight(&baked, selection, products));
            });
            if let Some(gpu) = &gpu {
                let (scene, triple) = gpu_scene(gpu, &scene, &baked)?;
                // The products made on the CPU and uploaded, then made on the device.
                let ways = match triple.makes_products(&materials[0].table) {
                    true => &[true, false][..],
                    false => &[true][..],
                };
                for (&on_cpu, facing) in ways.iter().flat_map(|w| [(w, false), (w, true)]) {
                    let mut failed = None;
                    let mut device_ms = vec![];
                    let times = changes(on_cpu, facing, &mut |selection, products, key| {
                        let inputs = TripleInputs {
                            materials: &materials,
                            selection,
                            products,
                            lighting_key: key,
                        };
                        match scene.evaluate_triple(&triple, &inputs) {
                            Ok(f) => device_ms.push(f.evaluate.as_secs_f64() * 1e3),
                            Err(e) => failed = Some(e),
                        }
                    });
                    let made = if on_cpu { "CPU" } else { "device" };
                    let gathered = match facing {
                        true => {
                            let facing: usize = (eyes.iter())
                                .map(|&e| {
                                    vertices_facing(mesh, &camera(e))
                                        .iter()
                                        .filter(|&&f| f)
                                        .count()
                                })
                                .sum();
                            let share = facing as f64 / (eyes.len() * positions.len()) as f64;
                            format!("facing the view ({:.0}%)", 100.0 * share)
                        }
                        false => "every vertex".to_string(),
                    };
                    gpu_rows.push(match failed {
                        Some(e) => format!(
                            "| {} | {terms} | {made} | {gathered} | failed: {e} | | | |",
                            positions.len()
                        ),
                        None => format!(
                            "| {} | {terms} | {made} | {gathered} | {:.1} ({:.2}x) | {:.1} ({:.2}x) | {:.1} ({:.2}x) | {:.1} |",
                            positions.len(),
                            times.0,
                            full / times.0,
                            times.1,
                            view / times.1,
                            times.2,
                            light / times.2,
                            median(device_ms),
                        ),
                    });
                }
            }
            // The last view and lighting the changes left.
            let last = eyes.len() - 2;
            let selection = select(&positions, &normals, &material_of, &materials, eyes[last]);
            let mut products = LightingProducts::new(layout, &lights[last]);
            products.prepare(&materials, &selection);
            // The paper's form on a sample of vertices, scaled to the whole mesh.
            let sample = 2000.min(positions.len());
            let stride = positions.len() / sample;
            let picked: Vec<usize> = (0..sample).map(|i| i * stride).collect();
            let sub_rows: Vec<Vec<(u32, f32)>> = picked
                .iter()
                .map(|&v| baked.row(v).entries().collect())
                .collect();
            let sub = scenes::triple::VisibilityRows::from_rows(layout, &sub_rows);
            let sub_sel: Vec<_> = picked.iter().map(|&v| selection[v]).collect();
            let t = Instant::now();
            std::hint::black_box(relight_lazy(&sub, &sub_sel, &materials, &lights[0]));
            let lazy = t.elapsed().as_secs_f64() * 1e3 * positions.len() as f64 / sample as f64;
            rows.push(format!(
                "| {} | {terms} | {:.0} | {full:.1} | {view:.1} | {light:.1} | {lazy:.0} | {:.0}x |",
                positions.len(),
                baked.bytes() as f64 / positions.len() as f64,
                lazy / full,
            ));
            if terms != detail {
                continue;
            }
            // The gather over every vertex, in mesh order and grouped by reflection cell, taking
            // turns (the same radiance either way).
            let (mut by_mesh, mut by_cell) = (vec![], vec![]);
            for _ in 0..5 {
                for (order, times) in [
                    (GatherOrder::Mesh, &mut by_mesh),
                    (GatherOrder::ByCell, &mut by_cell),
                ] {
                    let t = Instant::now();
                    std::hint::black_box(relight_in_order(
                        &baked, &selection, &products, None, order,
                    ));
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            let (by_mesh, by_cell) = (median(by_mesh), median(by_cell));
            orders.push(format!(
                "| {} | {terms} | {by_mesh:.1} | {by_cell:.1} | {:.2}x |",
                positions.len(),
                by_mesh / by_cell
            ));
            still.push(still_camera(
                &scene, &baked, &materials, &positions, &normals, &lights,
            )?);
            let vertices = (positions.as_slice(), normals.as_slice());
            moving.push(moving_camera(
                &scene, &baked, &materials, vertices, &lights[0], &eyes,
            )?);
            sessions.push(full_change_in_session(
                &scene, &baked, &materials, vertices, &lights, &eyes,
            )?);
            if !untruncated {
                truncation.push(format!(
                    "| {} | (not measured: the untruncated rows were not kept) | | | |",
                    positions.len()
                ));
                continue;
            }
            // Visibility truncated to its k largest coefficients a vertex: error against the
            // untruncated rows (relative L2 over the vertices that face the camera) and frame time.
            let exact = relight(&visibility, &selection, &products);
            let norm: f64 = exact.iter().flatten().map(|&x| (x as f64).powi(2)).sum();
            for k in [64usize, 128, 256, 512, 1024] {
                let truncated = visibility.top_k(k);
                let mut times = vec![];
                let mut out = vec![];
                for _ in 0..5 {
                    let t = Instant::now();
                    out = relight(&truncated, &selection, &products);
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
                let err: f64 = out
                    .iter()
                    .flatten()
                    .zip(exact.iter().flatten())
                    .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
                    .sum();
                truncation.push(format!(
                    "| {} | {k} | {:.0} | {:.4} | {:.1} |",
                    positions.len(),
                    truncated.bytes() as f64 / positions.len() as f64,
                    (err / norm).sqrt(),
                    median(times),
                ));
            }
        }
    }
    for r in rows {
        println!("{r}");
    }
    println!();
    println!("### the gather over every vertex by the order it visits them ({detail} lighting terms, cached products)");
    println!();
    println!("| vertices | terms | mesh order ms | grouped by reflection cell ms | speed-up |");
    println!("|---|---|---|---|---|");
    for r in orders {
        println!("{r}");
    }
    println!();
    println!("### lighting-only under a still camera (the scene's default camera, 512², four samples): every vertex, or those the session's cached view reads");
    println!();
    println!("| vertices | read | rows made, every vertex | rows made, read | every vertex ms | read ms | speed-up |");
    println!("|---|---|---|---|---|---|---|");
    for r in still {
        println!("{r}");
    }
    println!();
    println!("### view-only under a moving camera (the default camera's lens at the orbit's eyes, 512², four samples): every vertex, or those the new view reads (its fragments found first, then shaded)");
    println!();
    println!("| vertices | read | every vertex ms | read ms | speed-up | find view ms | shade ms | find and shade in one pass ms |");
    println!("|---|---|---|---|---|---|---|---|");
    for r in moving {
        println!("{r}");
    }
    println!();
    println!("### full change (view and lighting) in a session (the default camera's lens at the orbit's eyes, 512², four samples): every vertex, or those the new view reads (found first), each with its frame shaded");
    println!();
    println!("| vertices | read | every vertex ms | read ms | speed-up | find view ms |");
    println!("|---|---|---|---|---|---|");
    for r in sessions {
        println!("{r}");
    }
    println!(
        "\ndense visibility: {} B/vertex (one f32 per coefficient)",
        4 * layout.texel_count()
    );
    if let Some(gpu) = &gpu {
        println!();
        println!(
            "### the same changes with the gather on the GPU ({}), the products made on the CPU and uploaded or made on the device, for every vertex or those that may face the view (a GPU frame's, `raster::vertices_facing`): ms from the edit to the radiance (speed-up over the CPU rows above, which gather every vertex), and the device's time (products and gather)",
            gpu.adapter().name
        );
        println!();
        println!(
            "| vertices | terms | products made on | vertices gathered | full ms | view-only ms | lighting-only ms | device ms |"
        );
        println!("|---|---|---|---|---|---|---|---|");
        for r in gpu_rows {
            println!("{r}");
        }
    }
    println!();
    println!(
        "### visibility truncated to k coefficients a vertex ({detail} lighting terms, cached products)"
    );
    println!();
    println!("| vertices | k | visibility B/vertex | relative L2 vs untruncated | relight ms |");
    println!("|---|---|---|---|---|");
    for r in truncation {
        println!("{r}");
    }
    println!();
    println!("### BRDF families (6×{resolution}² basis, reflection grids from 6×{REFLECTION_RESOLUTION}² by lobe width, rows to {TABLE_TOLERANCE} relative L2)");
    println!();
    println!("| family | members | MiB | % of dense | coefficients a row | build s |");
    println!("|---|---|---|---|---|---|");
    for kind in FamilyKind::ALL {
        let start = Instant::now();
        let family = FamilyFile::build(FamilyMeta {
            family: FamilySpec::default_for(kind),
            resolution,
            reflection_resolution: REFLECTION_RESOLUTION,
            tolerance: TABLE_TOLERANCE,
        })
        .map_err(anyhow::Error::msg)?;
        let seconds = start.elapsed().as_secs_f64();
        let dense: usize = family.tables.iter().map(|t| t.dense_bytes()).sum();
        let entries: usize = family.tables.iter().map(|t| t.indices.len()).sum();
        let rows: usize = family
            .tables
            .iter()
            .map(|t| t.reflections.texel_count())
            .sum();
        println!(
            "| {} | {} | {:.0} | {:.1} | {:.0} | {seconds:.1} |",
            kind.name(),
            family.tables.len(),
            family.bytes() as f64 / (1 << 20) as f64,
            100.0 * family.bytes() as f64 / dense as f64,
            entries as f64 / rows as f64,
        );
    }
    Ok(())
}

/// Relative L2 of `test` against `reference` over every vertex and channel.
fn relative_l2(test: &[[f32; 3]], reference: &[[f64; 3]]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (t, r) in test.iter().zip(reference) {
        for c in 0..3 {
            num += (t[c] as f64 - r[c]).powi(2);
            den += r[c] * r[c];
        }
    }
    (num / den).sqrt()
}

/// Orders of the SH glossy path `errors` sets beside the triple product: the bakeable ones.
const SH_GLOSSY_ORDERS: [u32; 3] = [3, 5, 8];

/// `relight bench triple-error`: per material, the triple-product mode's radiance at `sample`
/// vertices of the demo grown to `vertices` (those facing a camera at the front preset), against
/// `Σ_t L(t) V_v(t) f̄_t(ω_o)` with `f̄_t` the true BRDF's mean over texel `t` (4×4 samples), the full
/// lighting and the untruncated visibility: the error of the reflection parameterization (exact
/// tables, every coefficient), of truncation (the bake's visibility and the service's tables), and
/// of the lighting approximation at 100, 200 and 500 terms, each against the step before, and the
/// total against the brute force; beside them, the SH mode's glossy path at
/// [`SH_GLOSSY_ORDERS`] on the same exact rows and the whole lighting, its total error.
pub fn errors(vertices: u32, sample: usize) -> Result<()> {
    use protocol::haar::inverse_cubemap;
    use scenes::brdf::lobe::true_brdf_rgb;
    use scenes::brdf::Brdf;
    let layout = CubemapLayout::new(32)?;
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let env = load_environment(&root.join("scenes/assets/envs/studio.exr"))?;
    let scene = crate::bench::demo_scene(Some(vertices))?;
    let settings = BakeSettings {
        resolution: 32,
        samples_per_texel: 1,
        ..BakeSettings::default()
    };
    let full_rows = bake_visibility(&scene, &settings, &ProgressBar::hidden())?;
    let eye = Vec3::new(0.0, 0.6, 2.6);
    let facing: Vec<usize> = (0..scene.mesh.positions.len())
        .filter(|&v| {
            let wo = (eye - scene.mesh.positions[v]).normalize();
            scene.mesh.normals[v].dot(wo) > 0.0
        })
        .collect();
    let stride = (facing.len() / sample.max(1)).max(1);
    let picked: Vec<usize> = facing.iter().step_by(stride).copied().collect();
    let sub = |rows: &scenes::triple::VisibilityRows| {
        let r: Vec<Vec<(u32, f32)>> = picked
            .iter()
            .map(|&v| rows.row(v).entries().collect())
            .collect();
        scenes::triple::VisibilityRows::from_rows(layout, &r)
    };
    let (exact_vis, baked_vis) = (sub(&full_rows), sub(&full_rows.top_k(512)));
    let positions: Vec<[f32; 3]> = picked
        .iter()
        .map(|&v| scene.mesh.positions[v].to_array())
        .collect();
    let normals: Vec<[f32; 3]> = picked
        .iter()
        .map(|&v| scene.mesh.normals[v].to_array())
        .collect();
    let projected = ProjectedEnvironment::new(&env.image, layout, EnvironmentTransform::default());
    let full_light = projected.exact();
    let light_texels: Vec<[f32; 3]> = {
        let mut c = vec![[0.0f32; 3]; layout.texel_count()];
        for t in &full_light.terms {
            c[t.index as usize] = t.rgb;
        }
        inverse_cubemap(layout, &c)
    };
    let vis_texels: Vec<Vec<f32>> = (0..picked.len())
        .map(|k| {
            let mut c = vec![0.0f32; layout.texel_count()];
            for (i, x) in exact_vis.row(k).entries() {
                c[i as usize] = x;
            }
            inverse_cubemap(layout, &c)
        })
        .collect();
    // 4×4 directions a texel with their solid-angle weights (summing to 1): the BRDF's mean over
    // each texel, as the visibility and the lighting are texel means.
    let directions: Vec<Vec<(Vec3, f32)>> = (0..layout.texel_count())
        .map(|t| {
            let (_, i, j) = layout.texel_coords(t);
            let mut d: Vec<(Vec3, f32)> = (0..16)
                .map(|k| {
                    let (u, v) = ((k % 4) as f64 / 4.0 + 0.125, (k / 4) as f64 / 4.0 + 0.125);
                    let (a, b) = layout.face_coords(i, j, u, v);
                    (
                        layout.texel_direction_at(t, u, v),
                        CubemapLayout::solid_angle_density(a, b) as f32,
                    )
                })
                .collect();
            let total: f32 = d.iter().map(|e| e.1).sum();
            d.iter_mut().for_each(|e| e.1 /= total);
            d
        })
        .collect();
    let materials = [
        Material::Phong {
            exponent: 30.0,
            specular_reflectance: [0.5; 3],
            diffuse_reflectance: [0.3; 3],
        },
        Material::Phong {
            exponent: 200.0,
            specular_reflectance: [0.5; 3],
            diffuse_reflectance: [0.3; 3],
        },
        Material::RoughConductor {
            alpha: 0.1,
            specular_reflectance: [0.95, 0.64, 0.54],
            eta: None,
            k: None,
        },
        Material::RoughConductor {
            alpha: 0.2,
            specular_reflectance: [0.95, 0.64, 0.54],
            eta: None,
            k: None,
        },
        Material::RoughConductor {
            alpha: 0.5,
            specular_reflectance: [0.95, 0.64, 0.54],
            eta: None,
            k: None,
        },
        Material::RoughPlastic {
            alpha: 0.2,
            int_ior: 1.49,
            diffuse_reflectance: 0.8,
            specular_reflectance: 1.0,
        },
    ];
    let material_of = vec![0u16; picked.len()];
    // The SH mode's glossy path beside it (Sloan 2002's transfer matrices, a lobe towards the
    // eye) on the same rows: each picked vertex's matrix `Σ_t R(t) Ȳ_i(t) Ȳ_j(t)` from its exact
    // texel row, as `scenes::sh::glossy` bakes them, and the whole environment projected to the
    // same order; its only errors are SH's truncation of the lighting, the visibility and the
    // lobe, and the reflection parameterization it shares with the triple product.
    let sh_glossy: Vec<(u32, scenes::sh::GlossyTransfer, protocol::sh::ShLighting)> =
        SH_GLOSSY_ORDERS
            .iter()
            .map(|&order| {
                let projection = protocol::sh::CubemapSh::new(layout, order);
                let values: Vec<f32> = vis_texels
                    .par_iter()
                    .flat_map_iter(|row| scenes::sh::glossy::packed_matrix(&projection, row))
                    .collect();
                let glossy = scenes::sh::GlossyTransfer {
                    order,
                    vertex_material: material_of.clone(),
                    values,
                };
                (order, glossy, projection.project(&projected.cubemap))
            })
            .collect();
    println!("## triple product: error against the brute-force integral ({} vertices facing the camera of {}, 6×32², studio, front camera)", picked.len(), scene.mesh.positions.len());
    println!();
    println!("The SH columns: the SH mode's glossy path (transfer matrices of the same exact rows, the whole environment at that order), its total error.");
    println!();
    let sh_columns: String = SH_GLOSSY_ORDERS
        .iter()
        .map(|o| format!(" SH glossy order {o} |"))
        .collect();
    println!("| material | reflection grid | parameterization | on a grid twice as fine (at most 64) | truncation | 100 terms | 200 terms | 500 terms | total, 100 / 200 / 500 terms |{sh_columns}");
    println!(
        "|---|---|---|---|---|---|---|---|---|{}",
        "---|".repeat(SH_GLOSSY_ORDERS.len())
    );
    let lights: Vec<_> = [100usize, 200, 500]
        .iter()
        .map(|&n| projected.approximate(n, Weighting::Area, None))
        .collect::<Result<_, _>>()?;
    for material in &materials {
        let brdf = Brdf::new(material);
        let truth: Vec<[f64; 3]> = (0..picked.len())
            .into_par_iter()
            .map(|k| {
                let n = Vec3::from(normals[k]);
                let wo = scenes::brdf::view_above_horizon(
                    n,
                    (eye - Vec3::from(positions[k])).normalize(),
                );
                let mut sum = [0.0f64; 3];
                for t in 0..layout.texel_count() {
                    let v = vis_texels[k][t];
                    if v == 0.0 {
                        continue;
                    }
                    let mut f = [0.0f64; 3];
                    for &(w, weight) in &directions[t] {
                        let x = true_brdf_rgb(material, &brdf, n, w, wo);
                        for c in 0..3 {
                            f[c] += weight as f64 * x[c] as f64;
                        }
                    }
                    for c in 0..3 {
                        sum[c] += light_texels[t][c] as f64 * v as f64 * f[c];
                    }
                }
                sum
            })
            .collect();
        let exact = [TripleMaterial::tabulated(
            material,
            layout,
            REFLECTION_RESOLUTION,
            0.0,
        )];
        let served = [TripleMaterial::tabulated(
            material,
            layout,
            REFLECTION_RESOLUTION,
            TABLE_TOLERANCE,
        )];
        let eval = |m: &[TripleMaterial], vis: &scenes::triple::VisibilityRows, light| {
            let selection = select(&positions, &normals, &material_of, m, eye);
            let mut products = LightingProducts::new(layout, light);
            products.prepare(m, &selection);
            relight(vis, &selection, &products)
        };
        let as_f64 =
            |v: &[[f32; 3]]| -> Vec<[f64; 3]> { v.iter().map(|x| x.map(|c| c as f64)).collect() };
        let parameterized = eval(&exact, &exact_vis, &full_light);
        let fine_grid = (2 * exact[0].table.reflections.resolution()).min(64);
        let fine = [TripleMaterial::tabulated(material, layout, fine_grid, 0.0)];
        let fine = eval(&fine, &exact_vis, &full_light);
        let truncated = eval(&served, &baked_vis, &full_light);
        let approximated: Vec<_> = lights
            .iter()
            .map(|l| eval(&served, &baked_vis, l))
            .collect();
        let name = match material {
            Material::Phong { exponent, .. } => format!("phong {exponent}"),
            Material::RoughConductor { alpha, .. } => format!("ggx {alpha}"),
            Material::RoughPlastic { alpha, .. } => format!("rough_plastic {alpha}"),
            Material::Lambertian { .. } => "lambertian".into(),
        };
        let lighting: Vec<String> = approximated
            .iter()
            .map(|a| format!("{:.4}", relative_l2(a, &as_f64(&truncated))))
            .collect();
        let total: Vec<String> = approximated
            .iter()
            .map(|a| format!("{:.4}", relative_l2(a, &truth)))
            .collect();
        let sh: String = sh_glossy
            .iter()
            .map(|(order, glossy, light)| {
                let m = [Arc::new(relight_server::sh::glossy::GlossyMaterial::new(
                    material, *order,
                ))];
                let radiance = relight_server::sh::glossy::relight_glossy(
                    glossy, &positions, &normals, &m, light, eye,
                );
                format!(" {:.4} |", relative_l2(&radiance, &truth))
            })
            .collect();
        println!(
            "| {name} | {} | {:.4} | {:.4} | {:.4} | {} | {} |{sh}",
            exact[0].table.reflections.resolution(),
            relative_l2(&parameterized, &truth),
            relative_l2(&fine, &truth),
            relative_l2(&truncated, &as_f64(&parameterized)),
            lighting.join(" | "),
            total.join(" / "),
        );
    }
    Ok(())
}

/// [`bake_visibility`] of `scene` with `settings`, read from target/bench-cache when the file
/// there is of the same scene (geometry hash) and settings, else baked and written there.
fn cached_visibility(
    scene: &scenes::Scene,
    settings: &BakeSettings,
) -> Result<scenes::triple::VisibilityRows> {
    use scenes::triple::{bake_triple, TripleTransportFile};
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-cache");
    let path = dir.join(format!(
        "triple-{}-{}.rlt",
        scene.mesh.positions.len(),
        settings.resolution
    ));
    if let Ok(f) = TripleTransportFile::read(&path) {
        if f.check_scene(scene).is_ok() && f.meta.bake == *settings {
            return Ok(f.visibility);
        }
    }
    eprintln!("baking {} (cached in {})", path.display(), dir.display());
    let f = bake_triple(scene, settings, &ProgressBar::hidden())?;
    std::fs::create_dir_all(&dir)?;
    f.write(&path)?;
    Ok(f.visibility)
}

/// The demo scene's default camera.
fn default_camera(scene: &scenes::Scene) -> Result<protocol::Camera> {
    Ok(*scene
        .manifest
        .camera(None)
        .ok_or_else(|| anyhow::anyhow!("the demo scene has no default camera"))?
        .1)
}

/// What [`orbit`] measured at each eye after the first, in milliseconds: the selection, products
/// and gather of every vertex (`every`), its frame rasterized in one pass (`fused`); a session's
/// path: the new view's fragments found (`find`), the selection, products and gather of the
/// vertices they read (`read`), and their frame shaded (`shade`); and how many vertices it read.
#[derive(Default)]
struct OrbitTimes {
    every: Vec<f64>,
    fused: Vec<f64>,
    find: Vec<f64>,
    read: Vec<f64>,
    shade: Vec<f64>,
    counts: Vec<usize>,
}

impl OrbitTimes {
    /// The vertices read (mean) and their share of `vertices`, as a table's cells.
    fn read_cells(&self, vertices: usize) -> String {
        let count = self.counts.iter().sum::<usize>() / self.counts.len();
        format!("{count} ({:.0}%)", 100.0 * count as f64 / vertices as f64)
    }
}

/// The default camera moved along the orbit's `eyes`, every vertex and a session's way in turn at
/// each (see [`OrbitTimes`]), from products made at the first eye for `lights[0]`. With one
/// lighting only the view changes; with more, each eye after the first also takes the next of
/// them (a full change).
fn orbit(
    scene: &scenes::Scene,
    visibility: &scenes::triple::VisibilityRows,
    materials: &[TripleMaterial],
    (positions, normals): (&[[f32; 3]], &[[f32; 3]]),
    lights: &[protocol::SparseLighting],
    eyes: &[Vec3],
) -> Result<OrbitTimes> {
    use relight_server::raster::{rasterize, RasterCache, RasterMesh, Samples};
    use relight_server::triple::{relight_for, select_for};
    let lens = default_camera(scene)?;
    let camera = |eye: Vec3| protocol::Camera {
        origin: eye.to_array(),
        ..lens
    };
    let material_of = vec![0u16; positions.len()];
    let mesh = RasterMesh {
        positions,
        triangles: &scene.mesh.triangles,
    };
    let layout = visibility.layout;
    let (mut every_products, mut read_products) = (
        LightingProducts::new(layout, &lights[0]),
        LightingProducts::new(layout, &lights[0]),
    );
    let selection = select(positions, normals, &material_of, materials, eyes[0]);
    every_products.prepare(materials, &selection);
    read_products.prepare(materials, &selection);
    let mut raster = RasterCache::default();
    let mut times = OrbitTimes::default();
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    for (k, &eye) in eyes.iter().enumerate().skip(1) {
        let light = (lights.len() > 1).then(|| &lights[k % lights.len()]);
        let t = Instant::now();
        let selection = select(positions, normals, &material_of, materials, eye);
        if let Some(light) = light {
            every_products.set_lighting(light);
        }
        every_products.prepare(materials, &selection);
        let radiance = relight(visibility, &selection, &every_products);
        times.every.push(ms(t));
        let t = Instant::now();
        std::hint::black_box(rasterize(mesh, &radiance, &camera(eye), Samples::Four));
        times.fused.push(ms(t));
        let t = Instant::now();
        raster.find_view(None, mesh, &camera(eye), Samples::Four);
        let read = raster
            .read_vertices(mesh, &camera(eye), Samples::Four)
            .expect("the view just found");
        times.find.push(ms(t));
        let t = Instant::now();
        let selection = select_for(
            positions,
            normals,
            &material_of,
            materials,
            eye,
            Some(&read),
        );
        if let Some(light) = light {
            read_products.set_lighting(light);
        }
        read_products.prepare_for(materials, &selection, Some(&read));
        let radiance = relight_for(visibility, &selection, &read_products, Some(&read));
        times.read.push(ms(t));
        let t = Instant::now();
        std::hint::black_box(raster.rasterize(mesh, &radiance, &camera(eye), Samples::Four));
        times.shade.push(ms(t));
        times.counts.push(read.iter().filter(|&&r| r).count());
    }
    Ok(times)
}

/// View changes along the orbit's `eyes` under `light` ([`orbit`]), medians of the changes: every
/// vertex against the vertices the new view reads (found first, every CPU triple frame's path),
/// with the rasterizer's share: finding the view, shading it, and the one pass that does both.
/// One row.
fn moving_camera(
    scene: &scenes::Scene,
    visibility: &scenes::triple::VisibilityRows,
    materials: &[TripleMaterial],
    vertices: (&[[f32; 3]], &[[f32; 3]]),
    light: &protocol::SparseLighting,
    eyes: &[Vec3],
) -> Result<String> {
    let times = orbit(
        scene,
        visibility,
        materials,
        vertices,
        std::slice::from_ref(light),
        eyes,
    )?;
    let (every, read) = (median(times.every.clone()), median(times.read.clone()));
    Ok(format!(
        "| {} | {} | {every:.1} | {read:.1} | {:.2}x | {:.1} | {:.1} | {:.1} |",
        vertices.0.len(),
        times.read_cells(vertices.0.len()),
        every / read,
        median(times.find),
        median(times.shade),
        median(times.fused),
    ))
}

/// Full changes (a new view and a new lighting at each of the orbit's `eyes`, [`orbit`]), medians:
/// every vertex with its frame drawn, against a session's path (the new view's fragments found
/// first, then the vertices they read, then the fragments shaded). One row.
fn full_change_in_session(
    scene: &scenes::Scene,
    visibility: &scenes::triple::VisibilityRows,
    materials: &[TripleMaterial],
    vertices: (&[[f32; 3]], &[[f32; 3]]),
    lights: &[protocol::SparseLighting],
    eyes: &[Vec3],
) -> Result<String> {
    assert!(lights.len() > 1, "a full change takes a new lighting");
    let times = orbit(scene, visibility, materials, vertices, lights, eyes)?;
    let sum = |parts: &[&Vec<f64>]| -> Vec<f64> {
        (0..parts[0].len())
            .map(|k| parts.iter().map(|p| p[k]).sum())
            .collect()
    };
    let every = median(sum(&[&times.every, &times.fused]));
    let read = median(sum(&[&times.find, &times.read, &times.shade]));
    Ok(format!(
        "| {} | {} | {every:.1} | {read:.1} | {:.2}x | {:.1} |",
        vertices.0.len(),
        times.read_cells(vertices.0.len()),
        every / read,
        median(times.find),
    ))
}

/// A lighting change under a still camera, timed both ways in turn (median of the changes): the
/// products and gathers of every vertex, and of those the cached view reads
/// ([`relight_server::raster::RasterCache::read_vertices`], a session's path); one table row.
fn still_camera(
    scene: &scenes::Scene,
    visibility: &scenes::triple::VisibilityRows,
    materials: &[TripleMaterial],
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    lights: &[protocol::SparseLighting],
) -> Result<String> {
    use relight_server::raster::{RasterCache, RasterMesh, Samples};
    use relight_server::triple::relight_for;
    let camera = default_camera(scene)?;
    let eye = Vec3::from(camera.origin);
    let material_of = vec![0u16; positions.len()];
    let selection = select(positions, normals, &material_of, materials, eye);
    let mesh = RasterMesh {
        positions,
        triangles: &scene.mesh.triangles,
    };
    let layout = visibility.layout;
    let mut products = LightingProducts::new(layout, &lights[0]);
    products.prepare(materials, &selection);
    let mut raster = RasterCache::default();
    raster.rasterize(
        mesh,
        &relight(visibility, &selection, &products),
        &camera,
        Samples::Four,
    );
    let read = raster
        .read_vertices(mesh, &camera, Samples::Four)
        .expect("the view just rasterized");
    let (mut every, mut seen, mut made) = (vec![], vec![], (0, 0));
    for light in &lights[1..] {
        let t = Instant::now();
        products.set_lighting(light);
        made.0 = products.prepare(materials, &selection);
        std::hint::black_box(relight(visibility, &selection, &products));
        every.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        products.set_lighting(light);
        made.1 = products.prepare_for(materials, &selection, Some(&read));
        std::hint::black_box(relight_for(visibility, &selection, &products, Some(&read)));
        seen.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let (every, seen) = (median(every), median(seen));
    let count = read.iter().filter(|&&r| r).count();
    Ok(format!(
        "| {} | {count} ({:.0}%) | {} | {} | {every:.1} | {seen:.1} | {:.2}x |",
        positions.len(),
        100.0 * count as f64 / positions.len() as f64,
        made.0,
        made.1,
        every / seen,
    ))
}
