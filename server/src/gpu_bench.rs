//! `relight bench gpu`: the wgpu backend against the CPU evaluator on the same transports, in one
//! run, with the device's copy bandwidth and the host's read bandwidth measured beside them.
//!
//! Scenes: the demo scene grown to 25K vertices and baked once (cached under target/bench-cache),
//! replicated 4× and 12× to 100K and 300K receivers (the copies stand side by side; their rows are
//! real baked rows, so the sparsity is the bake's); and the demo camera's 128×128 pixel bake tiled
//! 4×4 to 512×512 pixel receivers. Timings are the best of `frames` frames.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use protocol::environment::EnvironmentTransform;
use protocol::{SparseLighting, Weighting};
use rayon::prelude::*;
use relight_server::gpu::{layout, BackendChoice, GpuContext, GpuScene};
use relight_server::lighting::ProjectedEnvironment;
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::transport::{Quantization, ReceiverGeometry, SparseTransport};
use scenes::wavelet::WaveletTransportFile;

use crate::bench::{bake_quiet, cached, demo_scene, read_bandwidth};

/// `k` copies of a vertex-receiver file, each translated 3 units along x.
fn replicate(file: &WaveletTransportFile, k: u32) -> WaveletTransportFile {
    let mut out = file.clone();
    let n = file.transport.receivers;
    out.transport.blocks = (0..k)
        .flat_map(|c| {
            file.transport.blocks.iter().map(move |b| {
                let mut b = b.clone();
                b.first_receiver += c * n;
                b
            })
        })
        .collect();
    out.transport.receivers = n * k;
    out.tints = (0..k).flat_map(|_| file.tints.iter().copied()).collect();
    if let (
        ReceiverGeometry::Vertices {
            positions,
            normals,
            triangles,
        },
        ReceiverGeometry::Vertices {
            positions: p0,
            normals: n0,
            triangles: t0,
        },
    ) = (&mut out.geometry, &file.geometry)
    {
        *positions = (0..k)
            .flat_map(|c| p0.iter().map(move |p| [p[0] + 3.0 * c as f32, p[1], p[2]]))
            .collect();
        *normals = (0..k).flat_map(|_| n0.iter().copied()).collect();
        *triangles = (0..k)
            .flat_map(|c| t0.iter().map(move |t| t.map(|i| i + c * n)))
            .collect();
    }
    out.meta.receivers = n * k;
    out
}

/// A `w × h` pixel file tiled from `file`'s pixels `(i mod w0, j mod h0)`.
fn tile_pixels(file: &WaveletTransportFile, w: u32, h: u32) -> WaveletTransportFile {
    let ReceiverGeometry::Pixels { camera, coverage } = &file.geometry else {
        unreachable!("a pixel bake")
    };
    let (w0, h0) = (camera.width, camera.height);
    let t = &file.transport;
    let columns = t.layout.texel_count();
    // The small matrix dense (receivers × columns), values decoded.
    let mut dense = vec![0f32; t.receivers as usize * columns];
    for b in &t.blocks {
        for i in 0..columns {
            for k in b.column_offsets[i] as usize..b.column_offsets[i + 1] as usize {
                let v = match &b.values {
                    scenes::transport::BlockValues::F32(v) => v[k],
                    scenes::transport::BlockValues::I16 { scales, codes } => {
                        codes[k] as f32 * scales[i]
                    }
                };
                dense[(b.first_receiver + b.rows[k] as u32) as usize * columns + i] = v;
            }
        }
    }
    let source = |r: u32| ((r / w) % h0) * w0 + (r % w) % w0;
    let block = 4096u32;
    let total = w * h;
    let blocks: Vec<_> = (0..total.div_ceil(block))
        .into_par_iter()
        .map(|c| {
            let rows: Vec<Vec<(u32, f32)>> = (c * block..((c + 1) * block).min(total))
                .map(|r| {
                    let s = source(r) as usize;
                    dense[s * columns..(s + 1) * columns]
                        .iter()
                        .enumerate()
                        .filter(|(_, v)| **v != 0.0)
                        .map(|(i, v)| (i as u32, *v))
                        .collect()
                })
                .collect();
            let mut part = SparseTransport::from_rows(t.layout, &rows, block, Quantization::I16);
            let mut b = part.blocks.remove(0);
            b.first_receiver = c * block;
            b
        })
        .collect();
    let mut out = file.clone();
    out.transport.blocks = blocks;
    out.transport.receivers = total;
    out.tints = (0..total).map(|r| file.tints[source(r) as usize]).collect();
    let mut cam = *camera;
    cam.width = w;
    cam.height = h;
    out.geometry = ReceiverGeometry::Pixels {
        camera: cam,
        coverage: (0..total).map(|r| coverage[source(r) as usize]).collect(),
    };
    out.meta.receivers = total;
    out
}

fn best_of<T>(frames: usize, mut f: impl FnMut() -> Result<T>) -> Result<(f64, T)> {
    let mut best = f64::MAX;
    let mut last = f()?; // warm-up
    for _ in 0..frames {
        let start = Instant::now();
        last = f()?;
        best = best.min(start.elapsed().as_secs_f64());
    }
    Ok((best, last))
}

pub fn run(backend: BackendChoice, frames: usize) -> Result<()> {
    let ctx = GpuContext::for_choice(backend, 64 << 30)
        .context("opening the GPU")?
        .context("no hardware GPU (--backend gpu admits software adapters)")?;
    let ctx = Arc::new(ctx);
    let adapter = ctx.adapter();
    println!("## GPU relighting ({}; {})", adapter.name, adapter.driver);
    let host_bw = read_bandwidth();
    let device_bw = ctx.copy_bandwidth(256 << 20)?;
    println!(
        "host read bandwidth {:.1} GB/s; device copy bandwidth (read + write) {:.1} GB/s, same run",
        host_bw / 1e9,
        device_bw / 1e9
    );
    let settings = BakeSettings {
        samples_per_texel: 1,
        pixel_samples: 1,
        ..BakeSettings::default()
    };
    let grown = demo_scene(Some(25_000))?;
    let base = cached("vertices-25k.rlt", &grown, || {
        bake_quiet(&grown, &ReceiverSpec::Vertices, &settings)
    })?;
    let demo = demo_scene(None)?;
    let pixels = cached("pixels-128.rlt", &demo, || {
        let scene = &demo;
        let mut camera = *scene
            .manifest
            .cameras
            .values()
            .next()
            .context("the demo has a camera")?;
        camera.width = 128;
        camera.height = 128;
        bake_quiet(scene, &ReceiverSpec::Pixels(camera), &settings)
    })?;
    let env =
        scenes::load_environment(&demo.manifest.resolve(&demo.manifest.environments["sunset"]))?;
    let proj = ProjectedEnvironment::new(
        &env.image,
        base.transport.layout,
        EnvironmentTransform::default(),
    );
    let cases: Vec<(String, Box<dyn Fn() -> WaveletTransportFile>)> = vec![
        (
            format!("{}K vertices", base.meta.receivers * 4 / 1000),
            Box::new(|| replicate(&base, 4)),
        ),
        (
            format!("{}K vertices", base.meta.receivers * 12 / 1000),
            Box::new(|| replicate(&base, 12)),
        ),
        (
            "512² pixels".to_string(),
            Box::new(|| tile_pixels(&pixels, 512, 512)),
        ),
    ];
    println!(
        "| receivers | terms | CPU ms | GPU evaluate ms (device) | GPU evaluate ms (wall) | GPU 512² PNG frame ms (wall) | MB read | GB/s (device) | of device bandwidth | CPU / GPU wall |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for (name, make) in cases {
        let file = make();
        let start = Instant::now();
        let scene = GpuScene::upload(&ctx, &file)?;
        let upload = start.elapsed().as_secs_f64();
        eprintln!(
            "{name}: transport {:.0} MB, GPU {:.0} MB, uploaded in {:.2} s",
            file.transport.bytes() as f64 / 1e6,
            scene.bytes() as f64 / 1e6,
            upload
        );
        let mut camera = relight_server::render::resolve_camera(&file, None, 4096)?;
        camera.width = 512;
        camera.height = 512;
        for terms in [200, 1000] {
            let lighting: SparseLighting = proj.approximate(terms, Weighting::Area, None)?;
            let (cpu, _) = best_of(frames, || Ok(relight_server::relight(&file, &lighting)?))?;
            let mut device = f64::MAX;
            let (wall, _) = best_of(frames, || {
                let f = scene.evaluate(&lighting)?;
                device = device.min(f.evaluate.as_secs_f64());
                Ok(())
            })?;
            let (frame, _) = best_of(frames, || {
                Ok(scene.render(
                    &lighting,
                    &camera,
                    &protocol::api::OutputSpec::default(),
                    &relight_server::background::Backdrop::approximation(&lighting),
                )?)
            })?;
            let bytes = layout::bytes_read(&file.transport, &lighting) as f64;
            let rate = bytes / device;
            println!(
                "| {name} | {terms} | {:.2} | {:.3} | {:.3} | {:.2} | {:.1} | {:.1} | {:.0}% | {:.2}× |",
                cpu * 1e3,
                device * 1e3,
                wall * 1e3,
                frame * 1e3,
                bytes / 1e6,
                rate / 1e9,
                100.0 * rate / device_bw,
                cpu / wall
            );
        }
    }
    println!();
    Ok(())
}
