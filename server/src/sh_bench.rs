//! `relight bench sh`: the SH mode against the wavelet mode. On the demo scene, per environment,
//! the relit radiance's error and the frame's evaluation time for SH orders and Haar term counts
//! side by side (so that equal error can be read off); at 100K vertices, the SH kernel's time and
//! bytes per vertex by order, on the CPU and (where given) the GPU, in one run.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use protocol::sh::{terms, CubemapSh, ShLighting, ShRotation};
use protocol::Weighting;
use rand::{Rng, SeedableRng};
use relight_server::gpu::{GpuContext, GpuScene};
use relight_server::lighting::ProjectedEnvironment;
use relight_server::reference::relative_l2;
use relight_server::sh::gpu::GpuSh;
use relight_server::sh::{relight, HaarToSh};
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::load_environment;
use scenes::sh::glossy::MAX_GLOSSY_ORDER;
use scenes::sh::{bake_sh, ShTransfer, ShTransportFile};
use scenes::transport::{Quantization, Truncation};
use scenes::wavelet::bake_wavelet;

/// Orders the benchmark measures.
const ORDERS: [u32; 5] = [3, 5, 10, 20, 30];
/// Glossy orders it measures: the bakeable ones, then above [`MAX_GLOSSY_ORDER`] to show its cost.
const GLOSSY_ORDERS: [u32; 6] = [3, 5, 8, 10, 20, 30];
/// The most glossy matrices one row of the benchmark holds, bytes.
const GLOSSY_BUDGET_BYTES: u64 = 3_000_000_000;
/// Haar term counts it measures.
const HAAR_TERMS: [usize; 6] = [50, 100, 200, 500, 1000, 2000];

/// The best of `runs` timings of `f`, milliseconds.
fn best_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

/// `t` cut to its first `terms(order)` coefficients (the projection is per coefficient, so this
/// is the bake at that order).
fn truncated(t: &ShTransfer, order: u32) -> ShTransfer {
    let rows: Vec<Vec<f32>> = (0..t.receivers as usize)
        .map(|r| t.row(r, 0)[..terms(order)].to_vec())
        .collect();
    ShTransfer::from_rows(order, 1, t.block_size, &rows)
}

/// Runs the benchmark: accuracy and time on the demo scene, then speed at `vertices`.
pub fn run(vertices: u32, gpu: Option<Arc<GpuContext>>) -> Result<()> {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let scene = crate::bench::demo_scene(None)?;
    let n = scene.mesh.positions.len();
    // The reference: every Haar term of the same rays' untruncated f32 rows (the exact texel sum).
    let settings = BakeSettings {
        samples_per_texel: 1,
        truncation: Truncation::None,
        quantization: Quantization::F32,
        ..BakeSettings::default()
    };
    let start = Instant::now();
    let exact = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )?;
    let exact_s = start.elapsed().as_secs_f64();
    let served_settings = BakeSettings {
        samples_per_texel: 1,
        ..BakeSettings::default()
    };
    let start = Instant::now();
    let served = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &served_settings,
        &ProgressBar::hidden(),
    )?;
    let served_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let sh: ShTransportFile = bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &served_settings,
        30,
        &ProgressBar::hidden(),
    )?;
    let sh_s = start.elapsed().as_secs_f64();
    let layout = exact.transport.layout;
    println!(
        "## SH against wavelet on the demo scene ({n} vertices, 6×{}², 1 ray per texel)",
        layout.resolution()
    );
    println!(
        "bakes: wavelet {served_s:.1} s ({:.0} B/vertex, i16, threshold 1e-6); SH order 30 {sh_s:.1} s ({} B/vertex, f32); the untruncated f32 reference {exact_s:.1} s",
        served.transport_bytes() as f64 / n as f64,
        terms(30) * 4
    );
    let start = Instant::now();
    let projection = CubemapSh::new(layout, 30);
    let to_sh = HaarToSh::new(&projection);
    println!(
        "projections of order 30 on 6×{}²: {:.1} s once per basis",
        layout.resolution(),
        start.elapsed().as_secs_f64()
    );
    let transfers: Vec<(u32, ShTransfer)> = ORDERS
        .iter()
        .map(|&o| (o, truncated(&sh.transfer, o)))
        .collect();
    println!();
    println!("Relative L2 of per-vertex radiance against every Haar term of the untruncated rows; ms per frame on the CPU (best of 5, evaluation only).");
    println!();
    println!("| environment | basis | terms | relative L2 | ms/frame |");
    println!("|---|---|---|---|---|");
    for name in ["sunset", "studio"] {
        let env = load_environment(&root.join(format!("scenes/assets/envs/{name}.exr")))?.image;
        let projected = ProjectedEnvironment::new(&env, layout, EnvironmentTransform::default());
        let truth = relight_server::relight(&exact, &projected.exact())?;
        let weights = served.column_weights();
        for terms_kept in HAAR_TERMS {
            let lighting =
                projected.approximate(terms_kept, Weighting::Transport, Some(&weights))?;
            let mut radiance = Vec::new();
            let ms = best_ms(5, || {
                radiance = relight_server::relight(&served, &lighting).unwrap()
            });
            println!(
                "| {name} | Haar (transport weighting) | {terms_kept} | {:.4} | {ms:.2} |",
                relative_l2(&radiance, &truth)
            );
        }
        let full = projection.project(&projected.cubemap);
        for (order, transfer) in &transfers {
            let lighting = full.to_order(*order);
            let mut radiance = Vec::new();
            let ms = best_ms(5, || {
                radiance = relight(transfer, &sh.tints, None, &lighting);
            });
            println!(
                "| {name} | SH order {order} | {} | {:.4} | {ms:.2} |",
                terms(*order),
                relative_l2(&radiance, &truth)
            );
        }
    }
    let sparse = ProjectedEnvironment::new(
        &load_environment(&root.join("scenes/assets/envs/sunset.exr"))?.image,
        layout,
        EnvironmentTransform::default(),
    )
    .approximate(200, Weighting::Area, None)?;
    let convert_ms = best_ms(5, || {
        std::hint::black_box(to_sh.convert(&sparse));
    });
    let full = ShLighting::zero(30);
    let rotate_ms = best_ms(5, || {
        std::hint::black_box(ShRotation::about_y(30, 37.0).apply(&full));
    });
    println!();
    println!(
        "lighting into SH at order 30: 200 Haar terms {convert_ms:.3} ms; an environment rotation (matrices and product) {rotate_ms:.3} ms"
    );

    // Speed at scale: synthetic transfer values (the time does not depend on them) over the grown
    // demo mesh.
    let big = crate::bench::demo_scene(Some(vertices))?;
    let count = big.mesh.positions.len();
    println!();
    println!("## SH kernel at {count} vertices (best of 5)");
    println!();
    let gpu_column = gpu
        .as_ref()
        .map_or(String::new(), |g| format!(" {} ms |", g.adapter().name));
    println!(
        "Haar form: SH lighting's reconstruction on the {0}×{1}² cubemap, every Haar coefficient \
         (`render::sh_on_cubemap`), which a session makes only when a frame needs it (another mode, a \
         delta, the `approximation` background), where every SH `set_lighting` made it before 2026-12-20.",
        6,
        layout.resolution()
    );
    println!();
    println!("| order | terms | bytes/vertex | CPU ms | Haar form ms |{gpu_column}");
    println!(
        "|---|---|---|---|---|{}",
        if gpu.is_some() { "---|" } else { "" }
    );
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    let tints = vec![[1.0f32; 3]; count];
    for order in ORDERS {
        let t = terms(order);
        let rows: Vec<Vec<f32>> = (0..count)
            .map(|_| (0..t).map(|_| rng.gen_range(-0.1..0.1)).collect())
            .collect();
        let transfer = ShTransfer::from_rows(order, 1, BakeSettings::default().block_size, &rows);
        drop(rows);
        let mut lighting = ShLighting::zero(order);
        lighting
            .coefficients
            .iter_mut()
            .for_each(|c| *c = [0.5, 0.4, 0.3]);
        let cpu_ms = best_ms(5, || {
            std::hint::black_box(relight(&transfer, &tints, None, &lighting));
        });
        let haar_ms = best_ms(5, || {
            std::hint::black_box(relight_server::render::sh_on_cubemap(&lighting, layout));
        });
        let gpu_ms = match &gpu {
            None => String::new(),
            Some(ctx) => {
                let file = synthetic_file(&big, transfer.clone(), &tints);
                let wavelet = crate::bench::empty_wavelet(&big, layout);
                let scene = GpuScene::upload(ctx, &wavelet)?;
                let gpu_sh = GpuSh::upload(ctx, &file)?;
                scene.evaluate_sh(&gpu_sh, &lighting)?;
                let ms = (0..5)
                    .map(|_| scene.evaluate_sh(&gpu_sh, &lighting).map(|f| f.evaluate))
                    .collect::<Result<Vec<_>, _>>()?
                    .into_iter()
                    .map(|d| d.as_secs_f64() * 1e3)
                    .fold(f64::INFINITY, f64::min);
                format!(" {ms:.2} |")
            }
        };
        println!(
            "| {order} | {t} | {} | {cpu_ms:.1} | {haar_ms:.1} |{gpu_ms}",
            t * 4
        );
    }

    // The glossy path at the same scale: the matrices (synthetic, symmetric positive values),
    // every vertex a Phong lobe, a full frame (F = M L, then the lobe towards the eye).
    println!();
    println!(
        "## SH glossy path at {count} vertices, Phong exponent 10 (best of 3): on the CPU a lighting change (F = M L and the lobe) and a view change (the lobe, F kept); on the GPU any change (M L and the lobe in one pass, device time)"
    );
    println!();
    println!(
        "Orders above {MAX_GLOSSY_ORDER} (the most a bake writes) are measured to show why: their matrices at {count} vertices would not fit in memory, so they run on the first vertices that fit in {} GB and their times are scaled to {count} (the products are per vertex and the matrices far larger than any cache, so time is linear in vertices); the GPU path stops at order {MAX_GLOSSY_ORDER} too.",
        GLOSSY_BUDGET_BYTES / 1_000_000_000
    );
    println!();
    println!(
        "| glossy order | terms | bytes/vertex | GB at {count} | measured on | lighting change ms | view change ms |{gpu_column}"
    );
    println!(
        "|---|---|---|---|---|---|---|{}",
        if gpu.is_some() { "---|" } else { "" }
    );
    let gpu_scene = match &gpu {
        Some(ctx) => Some(GpuScene::upload(
            ctx,
            &crate::bench::empty_wavelet(&big, layout),
        )?),
        None => None,
    };
    let positions: Vec<[f32; 3]> = big.mesh.positions.iter().map(|p| p.to_array()).collect();
    let normals: Vec<[f32; 3]> = big.mesh.normals.iter().map(|p| p.to_array()).collect();
    let phong = scenes::brdf::Material::Phong {
        exponent: 10.0,
        specular_reflectance: [0.5; 3],
        diffuse_reflectance: [0.3; 3],
    };
    for order in GLOSSY_ORDERS {
        let packed = scenes::sh::glossy::packed_len(order);
        let bytes = (count * packed * 4) as u64;
        let measured = count.min((GLOSSY_BUDGET_BYTES / (packed as u64 * 4)) as usize);
        let scale = count as f64 / measured as f64;
        let (positions, normals) = (&positions[..measured], &normals[..measured]);
        let glossy = scenes::sh::GlossyTransfer {
            order,
            vertex_material: vec![0; measured],
            values: (0..measured * packed)
                .map(|_| rng.gen_range(0.0..0.01))
                .collect(),
        };
        let materials = vec![Arc::new(relight_server::sh::glossy::GlossyMaterial::new(
            &phong, order,
        ))];
        let mut lighting = ShLighting::zero(order);
        lighting
            .coefficients
            .iter_mut()
            .for_each(|c| *c = [0.5, 0.4, 0.3]);
        let eye = glam::Vec3::new(0.0, 0.6, 2.6);
        let ms = scale
            * best_ms(3, || {
                std::hint::black_box(relight_server::sh::glossy::relight_glossy(
                    &glossy, positions, normals, &materials, &lighting, eye,
                ));
            });
        let transferred = relight_server::sh::glossy::transferred(&glossy, &lighting);
        let view_ms = scale
            * best_ms(3, || {
                std::hint::black_box(relight_server::sh::glossy::exit(
                    &glossy,
                    &transferred,
                    positions,
                    normals,
                    &materials,
                    eye,
                ));
            });
        let gpu_ms = match (&gpu, &gpu_scene) {
            (Some(_), Some(_)) if order > MAX_GLOSSY_ORDER => " — |".to_string(),
            (Some(ctx), Some(scene)) => {
                let on_gpu = relight_server::sh::glossy_gpu::GpuShGlossy::upload(
                    ctx,
                    &glossy,
                    positions,
                    normals,
                    &big.mesh.triangles,
                )?;
                let inputs = relight_server::sh::glossy_gpu::GlossyInputs {
                    lighting: &lighting,
                    materials: &materials,
                    eye,
                };
                scene.evaluate_sh_glossy(&on_gpu, &inputs)?;
                let ms = (0..3)
                    .map(|_| {
                        scene
                            .evaluate_sh_glossy(&on_gpu, &inputs)
                            .map(|f| f.evaluate)
                    })
                    .collect::<Result<Vec<_>, _>>()?
                    .into_iter()
                    .map(|d| d.as_secs_f64() * 1e3)
                    .fold(f64::INFINITY, f64::min);
                format!(" {ms:.2} |")
            }
            _ => String::new(),
        };
        let on = if measured == count {
            "all".to_string()
        } else {
            format!("{measured}, ×{scale:.1}")
        };
        println!(
            "| {order} | {} | {} | {:.2} | {on} | {ms:.1} | {view_ms:.1} |{gpu_ms}",
            terms(order),
            packed * 4,
            bytes as f64 / 1e9
        );
    }
    Ok(())
}

/// An SH file over `scene`'s vertices with `transfer`.
fn synthetic_file(
    scene: &scenes::Scene,
    transfer: ShTransfer,
    tints: &[[f32; 3]],
) -> ShTransportFile {
    let wavelet = crate::bench::empty_wavelet(scene, protocol::CubemapLayout::new(32).unwrap());
    ShTransportFile {
        meta: wavelet.meta.clone(),
        order: transfer.order,
        shadowed: true,
        tints: tints.to_vec(),
        geometry: wavelet.geometry,
        transfer,
        indirect: None,
        glossy: None,
    }
}
