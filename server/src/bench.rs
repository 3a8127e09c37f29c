//! `relight bench`: benchmarks that print ratios measured side by side in one run, since this
//! machine is noisy. Figures and how to reproduce them: docs/BENCHMARKS.md.

use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use protocol::{SparseLighting, Weighting};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use relight_server::evaluate::{bytes_read, relight_transport_with, InstructionSet};
use relight_server::gpu::{BackendChoice, GpuContext};
use relight_server::lighting::ProjectedEnvironment;
use relight_server::raster::{rasterize, Samples};
use relight_server::reference::relative_l2;
use relight_server::render::LoadedScene;
use scenes::bake::{BakeSettings, ReceiverSpec, Tracer};
use scenes::manifest::SceneManifest;
use scenes::transport::{BlockValues, SparseTransport, Truncation};
use scenes::wavelet::{bake_wavelet, WaveletTransportFile};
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
    /// Interreflection on the demo scene with a grey and with a coloured ground: bake time, matrix
    /// sizes and relighting time against the direct-only bake, side by side.
    Bounces,
    /// Vertex receivers refined uniformly (a finer ground grid) and adaptively (where neighbouring
    /// vertices' transport differs), against the Mitsuba studio reference: vertices, bake time and
    /// error, with the frames written to target/bench-out.
    Refinement,
    /// A new environment rotation (projection, Haar transform, approximation) with the sample
    /// positions computed per call against precomputed ones, side by side, on every bundled map.
    Rotation,
    /// The triple-product mode: a full change, a view-only and a lighting-only change against the
    /// paper's lazy triple product, by vertex count and lighting terms.
    Triple {
        /// Vertex counts of the grown demo scene.
        #[arg(long, value_delimiter = ',', default_values_t = [10_000u32, 100_000])]
        vertices: Vec<u32>,
        /// Cubemap face resolution of the lighting basis.
        #[arg(long, default_value_t = 32)]
        resolution: u32,
        /// Lighting term counts.
        #[arg(long, value_delimiter = ',', default_values_t = [100usize, 500])]
        terms: Vec<usize>,
        /// Where the gather also runs, beside the CPU: auto (a hardware GPU if there is one) |
        /// cpu (the CPU only) | gpu (any Vulkan adapter, lavapipe included).
        #[arg(long, default_value = "auto")]
        backend: BackendChoice,
    },
    /// The triple-product mode's error against a brute-force per-vertex integral of lighting ×
    /// visibility × the true BRDF, split into the parameterization, the truncation and the
    /// lighting approximation, by material and term count.
    TripleError {
        /// Vertex count of the grown demo scene.
        #[arg(long, default_value_t = 10_000)]
        vertices: u32,
        /// Vertices (facing the camera) the brute force integrates.
        #[arg(long, default_value_t = 2_000)]
        sample: usize,
    },
    /// The SH mode against the wavelet mode: relit error and frame time by SH order and Haar term
    /// count on the demo scene, then the SH kernel's time and bytes per vertex by order at
    /// `vertices`, on the CPU and the GPU.
    Sh {
        /// Vertex count of the grown demo scene for the kernel timings.
        #[arg(long, default_value_t = 100_000)]
        vertices: u32,
        /// Where the kernel also runs, beside the CPU: auto (a hardware GPU if there is one) |
        /// cpu (the CPU only) | gpu (any Vulkan adapter, lavapipe included).
        #[arg(long, default_value = "auto")]
        backend: BackendChoice,
    },
    /// The in–out mode: the BRDF factorization's error by K, clustered PCA's error and bytes by
    /// clusters and vectors, and frame times for lighting and view changes by vertex count and K.
    Inout {
        /// Vertex counts of the grown demo scene.
        #[arg(long, value_delimiter = ',', default_values_t = [50_000u32, 100_000, 300_000])]
        vertices: Vec<u32>,
        /// Which parts: factors (the factorization table), cpca (the clustering table), frames
        /// (frame times), mitsuba (the glossy bunny against Mitsuba at 185K vertices).
        #[arg(long, value_delimiter = ',', default_values_t = ["factors".to_string(), "cpca".to_string(), "frames".to_string(), "mitsuba".to_string()])]
        parts: Vec<String>,
        /// Where the frames' evaluation also runs, beside the CPU: auto (a hardware GPU if there
        /// is one) | cpu (the CPU only) | gpu (any Vulkan adapter, lavapipe included).
        #[arg(long, default_value = "auto")]
        backend: BackendChoice,
    },
    /// WebSocket frame latency on loopback, split into evaluate, rasterize, encode and the rest, and a
    /// comparison of image encoders.
    Latency,
    /// GPU against CPU relighting at 100K and 300K vertices and 512×512 pixel receivers, 200 and
    /// 1000 terms, with the device's copy bandwidth measured in the same run.
    Gpu {
        /// gpu (any adapter, lavapipe included) | auto (hardware only)
        #[arg(long, default_value = "gpu")]
        backend: relight_server::gpu::BackendChoice,
        /// Frames timed per figure (the best is reported).
        #[arg(long, default_value_t = 10)]
        frames: usize,
    },
}

/// Runs a benchmark.
pub fn run(which: Which) -> Result<()> {
    match which {
        Which::All => {
            bench_bake()?;
            bench_approximation()?;
            bench_bounces()?;
            bench_relight(100_000, BakeSettings::default().block_size)?;
            bench_rotation()?;
            bench_refinement()?;
            bench_latency()?;
        }
        Which::Bake => bench_bake()?,
        Which::Relight {
            vertices,
            block_size,
        } => bench_relight(vertices, block_size)?,
        Which::Approximation => bench_approximation()?,
        Which::Bounces => bench_bounces()?,
        Which::Rotation => bench_rotation()?,
        Which::Refinement => bench_refinement()?,
        Which::Latency => bench_latency()?,
        Which::Triple {
            vertices,
            resolution,
            terms,
            backend,
        } => {
            let gpu = GpuContext::for_choice(backend, u64::MAX)
                .context("--backend gpu")?
                .map(std::sync::Arc::new);
            crate::triple_bench::run(&vertices, resolution, &terms, gpu)?
        }
        Which::TripleError { vertices, sample } => crate::triple_bench::errors(vertices, sample)?,
        Which::Sh { vertices, backend } => {
            let gpu = GpuContext::for_choice(backend, u64::MAX)
                .context("--backend gpu")?
                .map(std::sync::Arc::new);
            crate::sh_bench::run(vertices, gpu)?
        }
        Which::Inout {
            vertices,
            parts,
            backend,
        } => {
            let gpu = GpuContext::for_choice(backend, u64::MAX)
                .context("--backend gpu")?
                .map(std::sync::Arc::new);
            crate::inout_bench::run(&vertices, &parts, gpu)?
        }
        Which::Gpu { backend, frames } => crate::gpu_bench::run(backend, frames)?,
    }
    Ok(())
}

/// The demo scene, or with `vertices` set, the demo scene grown to about that many vertices: the
/// bunny subdivided (1-to-4 splits) to about 45% of them, the ground grid refined to the rest.
pub(crate) fn demo_scene(vertices: Option<u32>) -> Result<Scene> {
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
fn bake_vertices(
    scene: &Scene,
    samples_per_texel: u32,
) -> Result<(WaveletTransportFile, BakeSettings)> {
    let settings = BakeSettings {
        samples_per_texel,
        ..BakeSettings::default()
    };
    let file = bake_wavelet(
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

/// The cost of colour bleeding: the demo scene baked direct-only, with one bounce off a grey ground
/// (folded into the scalar matrix) and with one bounce off a terracotta ground (a second, RGB
/// matrix), at resolution 16; bake time, bytes, and the time per frame of each at 200 terms.
fn bench_bounces() -> Result<()> {
    let resolution = 16;
    println!("## bounces (demo scene, vertex receivers, resolution {resolution}, 1 sample/texel)");
    let grey = demo_scene(None)?;
    let mut m = grey.manifest.clone();
    m.materials.insert(
        "floor".into(),
        scenes::brdf::Material::Lambertian {
            albedo: [0.8, 0.35, 0.2],
        },
    );
    let coloured = Scene::from_manifest(m)?;
    let settings = |bounces| BakeSettings {
        resolution,
        samples_per_texel: 1,
        bounces,
        ..BakeSettings::default()
    };
    let coarse = |t: &str| -> Option<Truncation> { Some(t.parse().expect("a truncation")) };
    let runs = [
        ("direct only", &grey, 0, None),
        ("1 bounce, grey ground", &grey, 1, None),
        ("1 bounce, terracotta ground", &coloured, 1, None),
        (
            "  indirect threshold:1e-5",
            &coloured,
            1,
            coarse("threshold:1e-5"),
        ),
        (
            "  indirect threshold:1e-4",
            &coloured,
            1,
            coarse("threshold:1e-4"),
        ),
        ("  indirect topk:64", &coloured, 1, coarse("topk:64")),
    ];
    let mut files = Vec::new();
    for (name, scene, bounces, indirect_truncation) in runs {
        let start = Instant::now();
        let settings = BakeSettings {
            indirect_truncation,
            ..settings(bounces)
        };
        let file = bake_quiet(scene, &ReceiverSpec::Vertices, &settings)?;
        let secs = start.elapsed().as_secs_f64();
        println!(
            "{name}: bake {secs:.1} s, scalar {:.1} MB, indirect {:.1} MB ({} entries)",
            file.transport.bytes() as f64 / 1e6,
            file.indirect
                .as_ref()
                .map_or(0.0, |t| t.bytes() as f64 / 1e6),
            file.indirect.as_ref().map_or(0, |t| t.entries()),
        );
        files.push((name, file));
    }
    let env = load_environment(&grey.manifest.resolve(&grey.manifest.environments["sunset"]))?;
    let layout = files[0].1.transport.layout;
    let proj = ProjectedEnvironment::new(&env.image, layout, EnvironmentTransform::default());
    let lighting = proj.approximate(200, Weighting::Area, None)?;
    // Alternate the files, best of 15 rounds each: side by side under the same noise.
    let mut best = vec![f64::MAX; files.len()];
    let mut images = vec![Vec::new(); files.len()];
    for _ in 0..15 {
        for (k, (_, file)) in files.iter().enumerate() {
            let start = Instant::now();
            images[k] = relight_server::relight(file, &lighting)?;
            best[k] = best[k].min(start.elapsed().as_secs_f64());
        }
    }
    // Coarser indirect truncations against the full terracotta bake (same lighting).
    let full = &images[2];
    for (k, (name, _)) in files.iter().enumerate() {
        let error = if k > 2 {
            format!(
                ", relative L2 to the full indirect {:.2e}",
                relative_l2(&images[k], full)
            )
        } else {
            String::new()
        };
        println!(
            "{name}: relight 200 terms {:.3} ms, {:.2}x direct only{error}",
            best[k] * 1e3,
            best[k] / best[0]
        );
    }
    // What the bounce itself weighs: the terracotta bake without its indirect matrix.
    let (_, t) = &files[2];
    let direct =
        relight_server::evaluate::relight_transport(&t.transport, &t.tints, None, &lighting)?;
    println!(
        "terracotta without its indirect matrix: relative L2 {:.3}",
        relative_l2(&direct, full)
    );
    println!();
    Ok(())
}

/// Baked once per machine under target/bench-cache: bakes are deterministic, so a cached file of
/// the same scene (geometry hash) is the same bake; a file of another scene is baked again (delete
/// the directory after changing the baker itself).
pub(crate) fn cached(
    name: &str,
    scene: &Scene,
    make: impl FnOnce() -> Result<WaveletTransportFile>,
) -> Result<WaveletTransportFile> {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-cache");
    let path = dir.join(name);
    if let Ok(f) = WaveletTransportFile::read(&path) {
        if f.check_scene(scene).is_ok() {
            return Ok(f);
        }
    }
    eprintln!("baking {name} (cached in {})", dir.display());
    let f = make()?;
    std::fs::create_dir_all(&dir)?;
    f.write(&path)?;
    Ok(f)
}

/// Bakes without a progress bar.
pub(crate) fn bake_quiet(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
) -> Result<WaveletTransportFile> {
    Ok(bake_wavelet(scene, spec, settings, &ProgressBar::hidden())?)
}

/// Read-only memory bandwidth, bytes/s, all cores: the best of five parallel sums over 512 MiB.
pub(crate) fn read_bandwidth() -> f64 {
    let data: Vec<u64> = (0..(64u64 << 20)).collect();
    let mut best = 0f64;
    for _ in 0..5 {
        let start = Instant::now();
        std::hint::black_box(parallel_sum(&data));
        best = best.max((data.len() * 8) as f64 / start.elapsed().as_secs_f64());
    }
    best
}

/// Reads all of `data` once, on every core (wrapping sum).
fn parallel_sum(data: &[u64]) -> u64 {
    data.par_chunks(1 << 16)
        .map(|c| c.iter().fold(0u64, |a, &b| a.wrapping_add(b)))
        .reduce(|| 0, u64::wrapping_add)
}

/// Reads what a frame with `lighting` reads (each lit column's values and groups), summing it,
/// and nothing else: blocks in parallel, columns in index order.
fn read_lit_columns(transport: &SparseTransport, lighting: &SparseLighting) -> u64 {
    let mut indices: Vec<usize> = lighting.terms.iter().map(|t| t.index as usize).collect();
    indices.sort_unstable();
    transport
        .blocks
        .par_iter()
        .map(|b| {
            let channels = b.channels as usize;
            let planes = |v: usize| (0..channels).map(move |c| c * v);
            let mut sum = 0u64;
            for &i in &indices {
                let column = b.column(i);
                // A scattered column's row indices, or any other's groups (as the kernel reads).
                sum = if b.column_is_scattered(i) {
                    let rows = b.rows[column.clone()].iter();
                    sum.wrapping_add(rows.fold(0u16, |s, &r| s.wrapping_add(r)) as u64)
                } else {
                    let groups = b.groups.groups[b.groups.offsets[i] as usize..].iter();
                    let groups = groups.take(b.groups.count(i));
                    sum.wrapping_add(groups.fold(0u32, |s, &g| s.wrapping_add(g)) as u64)
                };
                sum = match &b.values {
                    BlockValues::I16 { codes, .. } => planes(b.entries()).fold(sum, |s, p| {
                        let codes = codes[p + column.start..p + column.end].iter();
                        s.wrapping_add(codes.fold(0i16, |s, &x| s.wrapping_add(x)) as u64)
                    }),
                    BlockValues::F32(values) => planes(b.entries()).fold(sum, |s, p| {
                        let values = values[p + column.start..p + column.end].iter();
                        s.wrapping_add(
                                values.fold(0u32, |s, &x| s.wrapping_add(x.to_bits())) as u64
                            )
                    }),
                };
            }
            sum
        })
        .reduce(|| 0, u64::wrapping_add)
}

fn bench_relight(vertices: u32, block_size: u32) -> Result<()> {
    println!("## relight (demo scene grown to about {vertices} vertices, resolution 32, i16, blocks of {block_size})");
    let scene = demo_scene(Some(vertices))?;
    let settings = BakeSettings {
        samples_per_texel: 1,
        block_size,
        ..BakeSettings::default()
    };
    let file = cached(
        &format!("relight-{vertices}-{block_size}.rlt"),
        &scene,
        || bake_quiet(&scene, &ReceiverSpec::Vertices, &settings),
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
    println!(
        "receivers {}, transport {:.1} MB ({:.0} B/receiver, dense {:.0} B/receiver)",
        file.meta.receivers,
        file.transport.bytes() as f64 / 1e6,
        file.transport.bytes() as f64 / file.meta.receivers as f64,
        file.transport.layout.texel_count() as f64 * 4.0
    );
    // The yardstick is measured right before and right after each row's frames, and the larger
    // of the two is the bound: a dip in the yardstick alone cannot flatter the ratio. "Warm" frames
    // follow each other, so the lit columns may still be in the last-level cache (this machine's
    // is large); "cold" frames each follow a read of 1 GiB that evicts them, so that they come
    // from memory. "Read-only" passes read the same bytes in the same order (each lit column's
    // values and groups, blocks in parallel) and do nothing else, cold: the bound the access
    // pattern itself sets. "Contiguous" reads as many bytes from one array, cold and then again
    // right after itself: whether this machine's caches give a repeated read more bandwidth, or
    // only lower latency.
    println!(
        "{:>6} {:>9} {:>9} {:>9} {:>13} {:>17} {:>10} {:>10} {:>10} {:>10}",
        "terms",
        "MB read",
        "warm ms",
        "cold ms",
        "read-only ms",
        "contiguous ms",
        "yardstick",
        "cold GB/s",
        "cold/bw",
        "warm/bw"
    );
    let evict: Vec<u64> = (0..(128u64 << 20)).collect();
    let evict_caches = || {
        std::hint::black_box(parallel_sum(&evict));
    };
    for terms in [50, 100, 200, 500, 1000] {
        let lighting = proj.approximate(terms, Weighting::Area, None)?;
        let bytes = bytes_read(&file.transport, &lighting) as f64;
        let before = read_bandwidth();
        // Best of 50 warm frames: this machine's quiet moments come and go within a second.
        let mut warm = f64::MAX;
        for _ in 0..50 {
            let start = Instant::now();
            std::hint::black_box(relight_server::relight(&file, &lighting)?);
            warm = warm.min(start.elapsed().as_secs_f64());
        }
        let (mut cold, mut read_only) = (f64::MAX, f64::MAX);
        for _ in 0..10 {
            evict_caches();
            let start = Instant::now();
            std::hint::black_box(relight_server::relight(&file, &lighting)?);
            cold = cold.min(start.elapsed().as_secs_f64());
            evict_caches();
            let start = Instant::now();
            std::hint::black_box(read_lit_columns(&file.transport, &lighting));
            read_only = read_only.min(start.elapsed().as_secs_f64());
        }
        let contiguous: Vec<u64> = (0..bytes as u64 / 8).collect();
        let (mut contiguous_cold, mut contiguous_again) = (f64::MAX, f64::MAX);
        for _ in 0..10 {
            evict_caches();
            let start = Instant::now();
            std::hint::black_box(parallel_sum(&contiguous));
            contiguous_cold = contiguous_cold.min(start.elapsed().as_secs_f64());
            let start = Instant::now();
            std::hint::black_box(parallel_sum(&contiguous));
            contiguous_again = contiguous_again.min(start.elapsed().as_secs_f64());
        }
        drop(contiguous);
        let bandwidth = before.max(read_bandwidth());
        println!(
            "{terms:>6} {:>9.2} {:>9.3} {:>9.3} {:>13.3} {:>17} {:>10.1} {:>10.1} {:>9.0}% {:>9.0}%",
            bytes / 1e6,
            warm * 1e3,
            cold * 1e3,
            read_only * 1e3,
            format!("{:.3} / {:.3}", contiguous_cold * 1e3, contiguous_again * 1e3),
            bandwidth / 1e9,
            bytes / cold / 1e9,
            100.0 * bytes / cold / bandwidth,
            100.0 * bytes / warm / bandwidth,
        );
    }
    // The same frames with the kernel compiled for each instruction set this CPU supports, the
    // sets alternating frame by frame so that they share the machine's state.
    let sets: Vec<InstructionSet> = InstructionSet::ALL
        .into_iter()
        .filter(|s| s.is_supported())
        .collect();
    println!();
    println!("kernel by instruction set (best of 20 frames each, alternating), ms/frame:");
    print!("{:>6}", "terms");
    for s in &sets {
        print!(" {:>10}", format!("{s:?}"));
    }
    println!(" {:>14}", "fastest/next");
    for terms in [50, 100, 200, 500, 1000] {
        let lighting = proj.approximate(terms, Weighting::Area, None)?;
        let mut best = vec![f64::MAX; sets.len()];
        for _ in 0..20 {
            for (k, &isa) in sets.iter().enumerate() {
                let start = Instant::now();
                std::hint::black_box(relight_transport_with(
                    isa,
                    &file.transport,
                    &file.tints,
                    file.indirect.as_ref(),
                    &lighting,
                )?);
                best[k] = best[k].min(start.elapsed().as_secs_f64());
            }
        }
        print!("{terms:>6}");
        for b in &best {
            print!(" {:>10.3}", b * 1e3);
        }
        let n = best.len();
        let ratio = if n > 1 {
            best[n - 1] / best[n - 2]
        } else {
            1.0
        };
        println!(" {ratio:>14.2}");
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
    let mesh = relight_server::render::raster_mesh(&file.geometry)
        .expect("the demo bakes vertex receivers");
    let camera = file.meta.cameras["front"];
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
            &relight_server::relight(&file, &proj.exact())?,
            &camera,
            Samples::Four,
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
                        .approximate(terms, w, Some(&file.column_weights()))
                        .unwrap();
                    let img = rasterize(
                        mesh,
                        &relight_server::relight(&file, &l).unwrap(),
                        &camera,
                        Samples::Four,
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

/// Median of a sample.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The demo scene's vertex bakes, uniform (ground grid `g`) or adaptive (to `n` vertices), from the
/// Mitsuba references' camera (the demo's front camera) at 256² under studio with every term, four
/// samples a pixel: relative L2 against `tests/data/mitsuba` on the bunny and the ground.
fn bench_refinement() -> Result<()> {
    use protocol::api::{Background, ImageFormat, LightingSpec, OutputSpec, ViewSpec};
    use relight_server::render::{render_encoded, EnvironmentLibrary, FrameLimits};
    println!("## vertex receivers: uniform against adaptive refinement (studio, 256², Mitsuba reference)");
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let data = root.join("tests/data/mitsuba");
    let mask = |name: &str| -> Result<Vec<f32>> {
        let img = exr::prelude::read_first_flat_layer_from_file(data.join("renders").join(name))?;
        Ok(img.layer_data.channel_data.list[0]
            .sample_data
            .values_as_f32()
            .collect())
    };
    let (bunny, ground) = (mask("mask_bunny.exr")?, mask("mask_ground.exr")?);
    let reference =
        relight_server::encode::read_exr(&data.join("renders/bunny_diffuse_studio_rot0.exr"))?;
    let error = |ours: &[[f32; 3]], m: &[f32]| {
        let (mut num, mut den) = (0f64, 0f64);
        for ((t, r), &m) in ours.iter().zip(&reference.rgb).zip(m) {
            if m >= 0.999 {
                for c in 0..3 {
                    num += (t[c] as f64 - r[c] as f64).powi(2);
                    den += (r[c] as f64).powi(2);
                }
            }
        }
        (num / den).sqrt()
    };
    let envs = EnvironmentLibrary::from_dir(&root.join("scenes/assets/envs"))?;
    let out_dir = root.join("target/bench-out");
    std::fs::create_dir_all(&out_dir)?;
    let text = std::fs::read_to_string(crate::demo_manifest())?;
    println!("| receivers | vertices | bake s | bunny | ground |");
    println!("|---|---|---|---|---|");
    let cases: Vec<(u32, Option<u32>)> = [64, 96, 128, 192, 256]
        .map(|g| (g, None))
        .into_iter()
        .chain([20_000, 25_000, 31_000, 46_000, 62_000].map(|n| (64, Some(n))))
        .collect();
    for (grid, adaptive) in cases {
        let manifest = scenes::manifest::SceneManifest::parse(
            &text.replace("subdivisions = 64", &format!("subdivisions = {grid}")),
            crate::demo_manifest().parent().unwrap().to_path_buf(),
            "bunny-demo",
        )?;
        let scene = Scene::from_manifest(manifest)?;
        let settings = BakeSettings {
            samples_per_texel: 2,
            adaptive_vertices: adaptive,
            ..BakeSettings::default()
        };
        let start = Instant::now();
        let file = bake_quiet(&scene, &ReceiverSpec::Vertices, &settings)?;
        let secs = start.elapsed().as_secs_f64();
        let vertices = file.meta.receivers;
        let scene = LoadedScene::cpu(file);
        let spec = LightingSpec::Environment {
            name: "studio".into(),
            rotation_deg: 0.0,
            exposure_ev: 0.0,
            terms: 0,
            weighting: Weighting::Area,
        };
        let view = ViewSpec::Preset {
            name: "front".into(),
            width: Some(256),
            height: Some(256),
        };
        let render = |output: &OutputSpec| {
            render_encoded(
                &scene,
                &relight_server::render::FrameMode::Wavelet,
                &spec,
                Some(&view),
                output,
                &envs,
                &FrameLimits::default(),
            )
            .map(|f| f.bytes)
        };
        let exr = out_dir.join("refinement.exr");
        std::fs::write(
            &exr,
            render(&OutputSpec {
                format: ImageFormat::Exr,
                background: Background::Black,
                ..OutputSpec::default()
            })?,
        )?;
        let frame = relight_server::encode::read_exr(&exr)?;
        let label = match adaptive {
            None => format!("uniform, ground {}²", grid + 1),
            Some(_) => "adaptive".to_string(),
        };
        std::fs::write(
            out_dir.join(format!("refinement_{vertices}.png")),
            render(&OutputSpec::default())?,
        )?;
        println!(
            "| {label} | {vertices} | {secs:.1} | {:.4} | {:.4} |",
            error(&frame.rgb, &bunny),
            error(&frame.rgb, &ground)
        );
    }
    println!();
    Ok(())
}

/// Milliseconds per new rotation: direct sampling (each sample's direction mapped to the image with
/// trigonometry, as every projection did before 2026-12-16) against the library's precomputed
/// sampling, alternating, 200 area-weighted terms kept; and the largest difference between the two
/// projections.
fn bench_rotation() -> Result<()> {
    use relight_server::render::EnvironmentLibrary;
    println!("## environment rotation: a new angle every frame (projection + Haar + 200 terms)");
    let envs =
        EnvironmentLibrary::from_dir(&crate::demo_manifest().with_file_name("../assets/envs"))?;
    println!("| map | basis | direct sampling ms | precomputed ms | ratio | largest difference (relative) |");
    println!("|---|---|---|---|---|---|");
    for name in envs.names() {
        let env = envs.get(&name)?;
        for n in [32u32, 64] {
            let layout = protocol::CubemapLayout::new(n)?;
            // The first call builds the sample positions (once per layout and image size).
            envs.projected(&name, layout, -1.0)?;
            let (mut direct, mut fast, mut worst) = (vec![], vec![], 0f64);
            // Whole loops of each method in turn (a frame after frame drag), twice: alternating
            // single frames would hand the threaded path an idle second core to wake every time.
            for round in 0..2 {
                for i in 0..12 {
                    let rotation_deg = 7.3 * (i + 12 * round) as f32 + 0.1;
                    let start = Instant::now();
                    let cube = env.to_cubemap_supersampled(
                        layout,
                        EnvironmentTransform {
                            rotation_deg,
                            exposure_ev: 0.0,
                        },
                        0,
                    );
                    let coefficients = protocol::haar::forward_cubemap(layout, &cube.texels);
                    let a = protocol::lighting::approximate(
                        layout,
                        &coefficients,
                        200,
                        Weighting::Area,
                        None,
                    )?;
                    direct.push(start.elapsed().as_secs_f64() * 1e3);
                    anyhow::ensure!(a.terms.len() == 200);
                }
                for i in 0..12 {
                    let rotation_deg = 7.3 * (i + 12 * round) as f32 + 0.1;
                    let start = Instant::now();
                    let p = envs.projected(&name, layout, rotation_deg)?;
                    let b = p.approximate(200, Weighting::Area, None)?;
                    fast.push(start.elapsed().as_secs_f64() * 1e3);
                    anyhow::ensure!(b.terms.len() == 200);
                    if i % 4 == 0 {
                        let cube = env.to_cubemap_supersampled(
                            layout,
                            EnvironmentTransform {
                                rotation_deg,
                                exposure_ev: 0.0,
                            },
                            0,
                        );
                        for (x, y) in cube.texels.iter().zip(&p.cubemap.texels) {
                            for c in 0..3 {
                                worst =
                                    worst.max(((x[c] - y[c]).abs() / x[c].abs().max(1e-3)) as f64);
                            }
                        }
                    }
                }
            }
            let (d, f) = (median(direct), median(fast));
            println!(
                "| {name} {}×{} | 6×{n}² | {d:.2} | {f:.2} | {:.3} | {worst:.1e} |",
                env.width,
                env.height,
                f / d
            );
        }
    }
    println!();
    Ok(())
}

fn bench_latency() -> Result<()> {
    use futures_util::{SinkExt, StreamExt};
    use protocol::api::ImageFormat;
    use protocol::stream::FrameHeader;
    use relight_server::encode::{encode, encode_srgb8};
    use relight_server::http::{serve, AppState, Limits};
    use relight_server::render::EnvironmentLibrary;
    use relight_server::tonemap::Display;
    use std::sync::Arc;
    use tokio_tungstenite::tungstenite::Message;

    println!("## frame latency over a loopback WebSocket (demo scene, 200 terms, update_lighting -> frame)");
    let scene = demo_scene(None)?;
    let (file, _) = bake_vertices(&scene, 1)?;
    let envs = EnvironmentLibrary::from_dir(
        &scene
            .manifest
            .resolve(std::path::Path::new("../assets/envs")),
    )?;
    let env = envs.get("sunset")?;
    let proj =
        ProjectedEnvironment::new(&env, file.transport.layout, EnvironmentTransform::default());
    let lighting = proj.approximate(200, Weighting::Area, None)?;
    let state = AppState::new(envs, Limits::default());
    state
        .scenes
        .write()
        .unwrap()
        .insert("demo".into(), Arc::new(LoadedScene::cpu(file)));
    let state = Arc::new(state);
    let runtime = tokio::runtime::Runtime::new()?;
    let session_lighting = lighting.clone();
    let rows = runtime.block_on(async move {
        let lighting = session_lighting;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        tokio::spawn(serve(listener, state, std::future::pending()));
        // A browser sends small control messages without Nagle delays; so does this client.
        let (mut ws, _) = tokio_tungstenite::connect_async_with_config(format!("ws://{addr}/v1/scenes/demo/stream"), None, true).await?;
        let text = |v: serde_json::Value| Message::Text(v.to_string().into());
        ws.send(text(serde_json::json!({"type": "hello", "protocol_version": 1}))).await?;
        ws.next().await;
        ws.send(text(serde_json::json!({"type": "set_lighting", "seq": 0, "lighting": {"kind": "coefficients", "lighting": lighting}}))).await?;
        // Wait for the first frame.
        let mut last_frame = loop {
            if let Some(Ok(Message::Binary(b))) = ws.next().await {
                break FrameHeader::decode(&b)?.0.frame;
            }
        };
        let mut rows = Vec::new();
        let mut seq = 1u32;
        // (side, output, its label, the edit): antialiasing and the filmic curve are the defaults;
        // a rotation drag sets a new rotation of the named environment every frame, an orbit drag
        // a new camera (the front preset's lens and height, turned about the bunny), whose
        // visibility and background lookups are found anew.
        #[derive(Clone, Copy, PartialEq)]
        enum Edit {
            Delta,
            Rotation,
            Orbit,
        }
        let mut cases = Vec::new();
        for side in [512u32, 1024] {
            for (format, name) in [("png", "png"), ("jpeg", "jpeg q90")] {
                cases.push((side, serde_json::json!({"format": format, "quality": 90}), name, Edit::Delta));
            }
            cases.push((side, serde_json::json!({"format": "png", "antialias": false}), "png, 1 sample", Edit::Delta));
            cases.push((side, serde_json::json!({"format": "png", "tonemap": "clamp", "background": "black"}), "png, clamp, black", Edit::Delta));
            cases.push((side, serde_json::json!({"format": "jpeg", "quality": 90}), "jpeg q90", Edit::Rotation));
            cases.push((side, serde_json::json!({"format": "jpeg", "quality": 90}), "jpeg q90", Edit::Orbit));
        }
        for (side, output, name, edit) in cases {
            ws.send(text(serde_json::json!({"type": "set_view", "seq": seq, "view": {"kind": "preset", "name": "front", "width": side, "height": side}}))).await?;
            seq += 1;
            ws.send(text(serde_json::json!({"type": "set_output", "seq": seq, "output": output}))).await?;
            seq += 1;
            let (mut total, mut light, mut eval, mut raster, mut enc, mut rest, mut bytes) = (vec![], vec![], vec![], vec![], vec![], vec![], 0usize);
            for i in 0..12 {
                ws.send(text(serde_json::json!({"type": "ack", "frame": last_frame}))).await?;
                let start = Instant::now();
                match edit {
                    Edit::Rotation => {
                        ws.send(text(serde_json::json!({"type": "set_lighting", "seq": seq, "lighting": {"kind": "environment", "name": "sunset", "rotation_deg": 3.7 * (i + 1) as f32 + side as f32 * 1e-3, "terms": 200}}))).await?;
                    }
                    Edit::Orbit => {
                        let a = 0.05 * (i + 1) as f32 + side as f32 * 1e-5;
                        ws.send(text(serde_json::json!({"type": "set_view", "seq": seq, "view": {"kind": "camera", "camera": {"origin": [2.6 * a.sin(), 0.6, 2.6 * a.cos()], "target": [0, 0, 0], "up": [0, 1, 0], "fov_x_deg": 35, "width": side, "height": side}}}))).await?;
                    }
                    Edit::Delta => {
                        let v = if i % 2 == 0 { 0.5 } else { 0.7 };
                        ws.send(text(serde_json::json!({"type": "update_lighting", "seq": seq, "resolution": 32, "changes": [{"index": 5, "rgb": [v, v, v]}]}))).await?;
                    }
                }
                // Frames for the view/output changes may arrive first; wait for this edit's.
                loop {
                    if let Some(Ok(Message::Binary(b))) = ws.next().await {
                        let (h, img) = FrameHeader::decode(&b)?;
                        last_frame = h.frame;
                        if h.control_seq == seq {
                            let t = start.elapsed().as_secs_f64() * 1e3;
                            let (l, e, r, c) = (h.lighting_us as f64 / 1e3, h.evaluate_us as f64 / 1e3, h.rasterize_us as f64 / 1e3, h.encode_us as f64 / 1e3);
                            total.push(t);
                            light.push(l);
                            eval.push(e);
                            raster.push(r);
                            enc.push(c);
                            // Per round trip: medians of the parts need not add up to the median total.
                            rest.push(t - l - e - r - c);
                            bytes = img.len();
                            break;
                        }
                        ws.send(text(serde_json::json!({"type": "ack", "frame": last_frame}))).await?;
                    }
                }
                seq += 1;
            }
            let (t, l, e, r, c, x) = (median(total), median(light), median(eval), median(raster), median(enc), median(rest));
            let edit = match edit {
                Edit::Delta => "coefficient delta",
                Edit::Rotation => "rotation drag",
                Edit::Orbit => "orbit drag",
            };
            rows.push(format!("| {side}² | {name} | {edit} | {t:.1} | {l:.2} | {e:.2} | {r:.2} | {c:.2} | {x:.2} | {:.0} |", bytes as f64 / 1024.0));
        }
        // Back to coefficient lighting for the streaming figure.
        ws.send(text(serde_json::json!({"type": "set_lighting", "seq": seq, "lighting": {"kind": "coefficients", "lighting": lighting}}))).await?;
        seq += 1;
        // Streaming: a client that acks each frame at once and answers it with a new update keeps
        // both pipeline stages (render, encode) busy; two updates start it.
        ws.send(text(serde_json::json!({"type": "set_view", "seq": seq, "view": {"kind": "preset", "name": "front", "width": 1024, "height": 1024}}))).await?;
        seq += 1;
        ws.send(text(serde_json::json!({"type": "set_output", "seq": seq, "output": {"format": "png"}}))).await?;
        seq += 1;
        let start = Instant::now();
        let (mut frames, mut stages) = (0usize, (vec![], vec![]));
        let mut outstanding = 0;
        for _ in 0..2 {
            ws.send(text(serde_json::json!({"type": "update_lighting", "seq": seq, "resolution": 32, "changes": [{"index": 5, "rgb": [seq as f32 * 1e-3, 0.5, 0.5]}]}))).await?;
            seq += 1;
            outstanding += 1;
        }
        while start.elapsed().as_secs_f64() < 3.0 || outstanding > 0 {
            if let Some(Ok(Message::Binary(b))) = ws.next().await {
                let (h, _) = FrameHeader::decode(&b)?;
                ws.send(text(serde_json::json!({"type": "ack", "frame": h.frame}))).await?;
                frames += 1;
                stages.0.push((h.evaluate_us + h.rasterize_us) as f64 / 1e3);
                stages.1.push(h.encode_us as f64 / 1e3);
                outstanding = 0;
                if start.elapsed().as_secs_f64() < 3.0 {
                    ws.send(text(serde_json::json!({"type": "update_lighting", "seq": seq, "resolution": 32, "changes": [{"index": 5, "rgb": [seq as f32 * 1e-3, 0.5, 0.5]}]}))).await?;
                    seq += 1;
                    outstanding = 1;
                }
            }
        }
        let fps = frames as f64 / start.elapsed().as_secs_f64();
        let (render, encode) = (median(stages.0), median(stages.1));
        rows.push(format!(
            "\nstreaming 1024² PNG: {fps:.1} frames/s; render stage {render:.2} ms, encode stage {encode:.2} ms \
             (one after the other: {:.1} frames/s; fully overlapped: {:.1} frames/s)",
            1e3 / (render + encode),
            1e3 / render.max(encode)
        ));
        anyhow::Ok(rows)
    })?;
    println!("| image | output | edit | total ms | lighting | evaluate | rasterize (+ background, exposure) | encode (+ tone mapping) | rest (transfer, queueing) | KiB |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }

    println!("\n## encoders on one 1024² frame of the demo (best of 5)");
    let (file, _) = bake_vertices(&scene, 1)?;
    let mesh = relight_server::render::raster_mesh(&file.geometry)
        .expect("the demo bakes vertex receivers");
    let mut camera = file.meta.cameras["front"];
    camera.width = 1024;
    camera.height = 1024;
    let radiance = relight_server::relight(&file, &lighting)?;
    let mut frame = rasterize(mesh, &radiance, &camera, Samples::Four);
    let display = Display {
        curve: protocol::api::ToneCurve::Filmic,
        scale: relight_server::tonemap::exposure_scale(&frame, true, 0.0),
    };
    relight_server::background::Backdrop::Black.composite(&mut frame, &camera);
    let rgb = display.to_srgb8(&frame, false);
    use image::ImageEncoder;
    type Enc<'a> = Box<dyn Fn() -> Vec<u8> + 'a>;
    let png = |c: image::codecs::png::CompressionType, f: image::codecs::png::FilterType| -> Enc {
        let rgb = &rgb;
        Box::new(move || {
            let mut out = Vec::new();
            image::codecs::png::PngEncoder::new_with_quality(&mut out, c, f)
                .write_image(rgb, 1024, 1024, image::ExtendedColorType::Rgb8)
                .unwrap();
            out
        })
    };
    let jpeg = |q: u8| -> Enc {
        let rgb = &rgb;
        Box::new(move || {
            let mut out = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q)
                .write_image(rgb, 1024, 1024, image::ExtendedColorType::Rgb8)
                .unwrap();
            out
        })
    };
    use image::codecs::png::{CompressionType as C, FilterType as F};
    let encoders: Vec<(&str, Enc)> = vec![
        ("png fast, sub filter (served)", png(C::Fast, F::Sub)),
        ("png fast, adaptive filter", png(C::Fast, F::Adaptive)),
        ("png default", png(C::Default, F::Adaptive)),
        ("png best", png(C::Best, F::Adaptive)),
        ("jpeg q90, image crate (served before 2026-12-16)", jpeg(90)),
        (
            "jpeg q90, libjpeg-turbo 4:2:0 (served)",
            Box::new(|| encode_srgb8(&rgb, 1024, 1024, 3, ImageFormat::Jpeg, 90).unwrap()),
        ),
        (
            "jpeg q75, libjpeg-turbo 4:2:0",
            Box::new(|| encode_srgb8(&rgb, 1024, 1024, 3, ImageFormat::Jpeg, 75).unwrap()),
        ),
        (
            "exr (served, linear f32)",
            Box::new(|| encode(&frame, ImageFormat::Exr, 90, display, false).unwrap()),
        ),
        (
            "tone mapping only: filmic (AgX), auto exposure",
            Box::new(|| {
                let scale = relight_server::tonemap::exposure_scale(&frame, true, 0.0);
                Display { scale, ..display }.to_srgb8(&frame, false)
            }),
        ),
        (
            "tone mapping only: clamp",
            Box::new(|| {
                Display {
                    curve: protocol::api::ToneCurve::Clamp,
                    scale: 1.0,
                }
                .to_srgb8(&frame, false)
            }),
        ),
    ];
    println!("| encoder | ms | KiB |");
    println!("|---|---|---|");
    for (name, enc) in encoders {
        let mut best = f64::MAX;
        let mut size = 0;
        for _ in 0..5 {
            let start = Instant::now();
            size = enc().len();
            best = best.min(start.elapsed().as_secs_f64() * 1e3);
        }
        println!("| {name} | {best:.1} | {:.0} |", size as f64 / 1024.0);
    }

    println!("\n## rasterization of the demo, fresh against a session's cached visibility");
    println!("(front camera, new radiance each frame; median of 15, the two interleaved)");
    println!("| image | samples | fresh ms | cached ms | ratio | visibility MiB |");
    println!("|---|---|---|---|---|---|");
    let relit: Vec<[f32; 3]> = radiance.iter().map(|&[r, g, b]| [g, b, r]).collect();
    for side in [512, 1024] {
        camera.width = side;
        camera.height = side;
        for samples in [Samples::One, Samples::Four] {
            let mut cache = relight_server::raster::RasterCache::default();
            cache.rasterize(mesh, &radiance, &camera, samples);
            let (mut fresh, mut cached) = (Vec::new(), Vec::new());
            for k in 0..15 {
                let lit = if k % 2 == 0 { &relit } else { &radiance };
                let start = Instant::now();
                std::hint::black_box(rasterize(mesh, lit, &camera, samples));
                fresh.push(start.elapsed().as_secs_f64() * 1e3);
                let start = Instant::now();
                std::hint::black_box(cache.rasterize(mesh, lit, &camera, samples));
                cached.push(start.elapsed().as_secs_f64() * 1e3);
            }
            assert_eq!(cache.misses, 1, "the camera did not move");
            let (fresh, cached) = (median(fresh), median(cached));
            println!(
                "| {side}² | {} | {fresh:.2} | {cached:.2} | {:.3} | {:.1} |",
                samples.count(),
                cached / fresh,
                cache.bytes() as f64 / (1 << 20) as f64
            );
        }
    }

    println!("\n## fresh views of the demo along an orbit (a session's cache, the front camera turned 0.05 rad about the vertical a frame)");
    println!("(60 frames; the process's CPU time over them, a hundredth of a second's resolution)");
    println!("| image | samples | ms, median | CPU ms a frame |");
    println!("|---|---|---|---|");
    let cpu = || relight_server::http::ProcessUsage::read().map_or(f64::NAN, |u| u.cpu_seconds);
    for side in [512, 1024] {
        camera.width = side;
        camera.height = side;
        for samples in [Samples::One, Samples::Four] {
            let mut cache = relight_server::raster::RasterCache::default();
            let mut wall = Vec::new();
            const FRAMES: usize = 60;
            let before = cpu();
            for k in 0..FRAMES {
                let mut turned = camera;
                let turn = glam::Quat::from_rotation_y(k as f32 * 0.05);
                turned.origin = (turn * glam::Vec3::from(camera.origin)).into();
                let start = Instant::now();
                std::hint::black_box(cache.rasterize(mesh, &radiance, &turned, samples));
                wall.push(start.elapsed().as_secs_f64() * 1e3);
            }
            let per_frame = (cpu() - before) * 1e3 / FRAMES as f64;
            assert_eq!(cache.misses, FRAMES as u64, "every view is new");
            println!(
                "| {side}² | {} | {:.2} | {per_frame:.1} |",
                samples.count(),
                median(wall)
            );
        }
    }

    println!("\n## the background's map lookups for a new camera or rotation (every pixel of the front camera's frame, sunset, one thread, best of 7)");
    println!("| image | one at a time ms | four lanes ms | ratio |");
    println!("|---|---|---|---|");
    let sunset = load_environment(
        &scene
            .manifest
            .resolve(&scene.manifest.environments["sunset"]),
    )?;
    let backdrop = relight_server::background::Backdrop::Environment {
        image: std::sync::Arc::new(sunset.image),
        rotation_deg: 30.0,
        scale: 1.0,
    };
    for side in [512, 1024] {
        camera.width = side;
        camera.height = side;
        let (one, four) = backdrop
            .time_map_lookups(&camera, 7)
            .expect("an environment backdrop");
        println!("| {side}² | {one:.2} | {four:.2} | {:.2} |", four / one);
    }
    println!();
    Ok(())
}

/// A wavelet transport of `scene`'s vertices with no entries: the frame slots, rasterizer and
/// display stages the other modes' GPU kernels write into, for their benchmarks.
pub(crate) fn empty_wavelet(
    scene: &scenes::Scene,
    layout: protocol::CubemapLayout,
) -> scenes::WaveletTransportFile {
    let n = scene.mesh.positions.len();
    let rows = vec![Vec::<(u32, f32)>::new(); n];
    let transport = scenes::transport::SparseTransport::from_rows(
        layout,
        &rows,
        4096,
        scenes::transport::Quantization::I16,
    );
    scenes::WaveletTransportFile {
        meta: scenes::transport::TransportMeta {
            scene: "bench".into(),
            scene_hash: String::new(),
            resolution: layout.resolution(),
            receiver_kind: scenes::transport::ReceiverKind::Vertices,
            receivers: n as u32,
            bake: BakeSettings::default(),
            cameras: Default::default(),
            default_camera: None,
            environments: vec![],
            default_environment: None,
            bake_seconds: 0.0,
            rays: 0,
            materials: Default::default(),
        },
        geometry: scenes::transport::ReceiverGeometry::Vertices {
            positions: scene.mesh.positions.iter().map(|p| p.to_array()).collect(),
            normals: scene.mesh.normals.iter().map(|p| p.to_array()).collect(),
            triangles: scene.mesh.triangles.clone(),
        },
        tints: vec![[1.0; 3]; n],
        transport,
        indirect: None,
    }
}
