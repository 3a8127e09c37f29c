//! `relight bench`: benchmarks that print ratios measured side by side in one run, since this
//! machine is noisy. Figures and how to reproduce them: docs/BENCHMARKS.md.

use std::time::Instant;

use anyhow::Result;
use glam::Vec3;
use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use protocol::Weighting;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use relight_server::evaluate::bytes_read;
use relight_server::lighting::ProjectedEnvironment;
use relight_server::raster::{rasterize, RasterMesh};
use relight_server::reference::relative_l2;
use scenes::bake::{bake, BakeSettings, ReceiverSpec, Tracer};
use scenes::manifest::SceneManifest;
use scenes::transport::{ReceiverGeometry, TransportFile};
use scenes::{load_environment, Scene};

/// Which benchmark.
#[derive(clap::Subcommand, Clone)]
pub enum Which {
    /// Everything below, in order.
    All,
    /// Bake throughput against obvhs's raw occlusion throughput on the same mesh.
    Bake,
    /// Relighting time per frame and bandwidth use at about 100K vertices.
    Relight {
        /// Target vertex count of the subdivided bunny.
        #[arg(long, default_value_t = 100_000)]
        vertices: u32,
        /// Receivers per transport block.
        #[arg(long, default_value_t = BakeSettings::default().block_size)]
        block_size: u32,
    },
    /// Relit-image error against the number of lighting terms, per weighting, on the demo scene.
    Approximation,
}

/// Runs a benchmark.
pub fn run(which: Which) -> Result<()> {
    match which {
        Which::All => {
            bench_bake()?;
            bench_approximation()?;
            bench_relight(100_000, BakeSettings::default().block_size)?;
        }
        Which::Bake => bench_bake()?,
        Which::Relight {
            vertices,
            block_size,
        } => bench_relight(vertices, block_size)?,
        Which::Approximation => bench_approximation()?,
    }
    Ok(())
}

/// The demo scene, or with `vertices` set, the demo scene grown to about that many vertices: the
/// bunny subdivided (1-to-4 splits) to about 45% of them, the ground grid refined to the rest.
fn demo_scene(vertices: Option<u32>) -> Result<Scene> {
    let path = crate::demo_manifest();
    let mut m = SceneManifest::load(&path)?;
    let Some(n) = vertices else {
        return Ok(Scene::from_manifest(m)?);
    };
    m.objects[0].subdivide_to = Some(n * 45 / 100);
    let bunny = Scene::from_manifest(m.clone())?.mesh.objects[0]
        .vertices
        .len() as u32;
    let ground = n.saturating_sub(bunny).max(4);
    let plane = m.objects[1]
        .plane
        .as_mut()
        .expect("the demo's second object is the ground plane");
    plane.subdivisions = ((ground as f64).sqrt() as u32)
        .saturating_sub(1)
        .clamp(1, 1024);
    Ok(Scene::from_manifest(m)?)
}

/// Bakes vertex transport with default settings and `samples_per_texel` rays per texel.
fn bake_vertices(scene: &Scene, samples_per_texel: u32) -> Result<(TransportFile, BakeSettings)> {
    let settings = BakeSettings {
        samples_per_texel,
        ..BakeSettings::default()
    };
    let file = bake(
        scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )?;
    Ok((file, settings))
}

/// Incoherent occlusion rays from random surface points in random upper-hemisphere directions,
/// rays per second over all cores.
fn raw_occlusion_throughput(scene: &Scene, tracer: &Tracer, rays: usize) -> f64 {
    let m = &scene.mesh;
    let start = Instant::now();
    let hits: usize = (0..rays / 4096)
        .into_par_iter()
        .map(|chunk| {
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(chunk as u64);
            let mut blocked = 0;
            for _ in 0..4096 {
                let v = rng.gen_range(0..m.positions.len());
                let n = m.normals[v];
                let d = loop {
                    let d = Vec3::new(
                        rng.gen_range(-1.0..1.0),
                        rng.gen_range(-1.0..1.0),
                        rng.gen_range(-1.0..1.0),
                    );
                    if d.length_squared() <= 1.0 && d.length_squared() > 1e-6 {
                        break d.normalize();
                    }
                };
                let d = if d.dot(n) < 0.0 { -d } else { d };
                if !tracer.unoccluded(m.positions[v] + n * tracer.epsilon, d) {
                    blocked += 1;
                }
            }
            blocked
        })
        .sum();
    std::hint::black_box(hits);
    (rays / 4096 * 4096) as f64 / start.elapsed().as_secs_f64()
}

fn bench_bake() -> Result<()> {
    println!("## bake (demo scene, vertex receivers)");
    let scene = demo_scene(None)?;
    let tracer = Tracer::new(&scene);
    let raw_before = raw_occlusion_throughput(&scene, &tracer, 8 << 20);
    let start = Instant::now();
    let (file, settings) = bake_vertices(&scene, 2)?;
    let secs = start.elapsed().as_secs_f64();
    let raw_after = raw_occlusion_throughput(&scene, &tracer, 8 << 20);
    let raw = 0.5 * (raw_before + raw_after);
    let rate = file.meta.rays as f64 / secs;
    println!(
        "vertices {}, triangles {}, resolution {}, samples/texel {}",
        scene.mesh.positions.len(),
        tracer.triangle_count(),
        settings.resolution,
        settings.samples_per_texel
    );
    println!(
        "raw obvhs occlusion rays/s: {:.2} M (before {:.2} M, after {:.2} M)",
        raw / 1e6,
        raw_before / 1e6,
        raw_after / 1e6
    );
    println!(
        "bake: {} rays in {:.2} s = {:.2} M rays/s, ratio to raw {:.2}",
        file.meta.rays,
        secs,
        rate / 1e6,
        rate / raw
    );
    let dense = file.meta.receivers as f64 * file.transport.layout.texel_count() as f64 * 4.0;
    println!(
        "transport: {} entries ({:.1}% of dense), {:.0} bytes/receiver vs dense {:.0} ({:.1}%)",
        file.transport.entries(),
        100.0 * file.transport.entries() as f64
            / (file.meta.receivers as f64 * file.transport.layout.texel_count() as f64),
        file.transport.bytes() as f64 / file.meta.receivers as f64,
        dense / file.meta.receivers as f64,
        100.0 * file.transport.bytes() as f64 / dense
    );
    println!();
    Ok(())
}

/// Read-only memory bandwidth, bytes/s, all cores: the best of five parallel sums over 512 MiB.
fn read_bandwidth() -> f64 {
    let data: Vec<u64> = (0..(64u64 << 20)).collect();
    let mut best = 0f64;
    for _ in 0..5 {
        let start = Instant::now();
        let s: u64 = data
            .par_chunks(1 << 16)
            .map(|c| c.iter().fold(0u64, |a, &b| a.wrapping_add(b)))
            .reduce(|| 0, u64::wrapping_add);
        std::hint::black_box(s);
        best = best.max((data.len() * 8) as f64 / start.elapsed().as_secs_f64());
    }
    best
}

fn bench_relight(vertices: u32, block_size: u32) -> Result<()> {
    println!("## relight (demo scene grown to about {vertices} vertices, resolution 32, i16, blocks of {block_size})");
    let scene = demo_scene(Some(vertices))?;
    let settings = BakeSettings {
        samples_per_texel: 1,
        block_size,
        ..BakeSettings::default()
    };
    let file = bake(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )?;
    let env = load_environment(
        &scene
            .manifest
            .resolve(&scene.manifest.environments["sunset"]),
    )?;
    let proj = ProjectedEnvironment::new(
        &env.image,
        file.transport.layout,
        EnvironmentTransform::default(),
    );
    let bandwidth = read_bandwidth();
    println!(
        "receivers {}, transport {:.1} MB ({:.0} B/receiver, dense {:.0} B/receiver)",
        file.meta.receivers,
        file.transport.bytes() as f64 / 1e6,
        file.transport.bytes() as f64 / file.meta.receivers as f64,
        file.transport.layout.texel_count() as f64 * 4.0
    );
    println!("read bandwidth (same run): {:.1} GB/s", bandwidth / 1e9);
    println!(
        "{:>6} {:>10} {:>12} {:>12} {:>14}",
        "terms", "ms/frame", "MB read", "GB/s", "of bandwidth"
    );
    for terms in [50, 100, 200, 500] {
        let lighting = proj.approximate(terms, Weighting::Area, None)?;
        let bytes = bytes_read(&file.transport, &lighting);
        let mut best = f64::MAX;
        for _ in 0..20 {
            let start = Instant::now();
            std::hint::black_box(relight_server::relight(
                &file.transport,
                &file.tints,
                &lighting,
            )?);
            best = best.min(start.elapsed().as_secs_f64());
        }
        let rate = bytes as f64 / best;
        println!(
            "{terms:>6} {:>10.3} {:>12.2} {:>12.2} {:>13.0}%",
            best * 1e3,
            bytes as f64 / 1e6,
            rate / 1e9,
            100.0 * rate / bandwidth
        );
    }
    println!();
    Ok(())
}

fn bench_approximation() -> Result<()> {
    println!(
        "## relit-image error against lighting terms (demo scene, front camera, vs all terms)"
    );
    let scene = demo_scene(None)?;
    let (file, _) = bake_vertices(&scene, 1)?;
    let ReceiverGeometry::Vertices {
        positions,
        triangles,
        ..
    } = &file.geometry
    else {
        unreachable!()
    };
    let camera = file.meta.cameras["front"];
    let mesh = RasterMesh {
        positions,
        triangles,
    };
    for env_name in ["sunset", "studio", "city", "apartment"] {
        let env = load_environment(
            &scene
                .manifest
                .resolve(&scene.manifest.environments[env_name]),
        )?;
        let proj = ProjectedEnvironment::new(
            &env.image,
            file.transport.layout,
            EnvironmentTransform::default(),
        );
        let exact = rasterize(
            mesh,
            &relight_server::relight(&file.transport, &file.tints, &proj.exact())?,
            &camera,
        );
        println!("{env_name}: relative L2 of the image (environment's own error in parentheses)");
        println!(
            "{:>6} {:>20} {:>20} {:>20}",
            "terms", "magnitude", "area", "transport"
        );
        for terms in [50, 100, 200, 500, 1000, 2000] {
            let cells: Vec<String> = Weighting::ALL
                .iter()
                .map(|&w| {
                    let l = proj
                        .approximate(terms, w, Some(&file.transport.column_weights))
                        .unwrap();
                    let img = rasterize(
                        mesh,
                        &relight_server::relight(&file.transport, &file.tints, &l).unwrap(),
                        &camera,
                    );
                    format!(
                        "{:.4} ({:.3})",
                        relative_l2(&img.rgb, &exact.rgb),
                        protocol::lighting::relative_error(&proj.coefficients, &l)
                    )
                })
                .collect();
            println!(
                "{terms:>6} {:>20} {:>20} {:>20}",
                cells[0], cells[1], cells[2]
            );
        }
    }
    println!();
    Ok(())
}
