//! `relight`: bake, render, approximate lighting, run the demo and benchmarks.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use protocol::api::{Background, ImageFormat, LightingSpec, OutputSpec, ToneCurve, ViewSpec};
use protocol::environment::EnvironmentTransform;
use protocol::{CubemapLayout, LatLongImage, Weighting};
use relight_server::evaluate::InstructionSet;
use relight_server::gpu::{BackendChoice, GpuContext};
use relight_server::lighting::ProjectedEnvironment;
use relight_server::modes::sibling;
use relight_server::render::{
    render_pixels, resolve_backdrop, resolve_lighting, EnvironmentLibrary, FrameLimits, FrameMode,
    FramePixels, LoadedScene, ModeFiles, NamedEnvironment, Timings,
};
use relight_server::triple::materials::{parse_shorthand, FamilyLibrary};
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::transport::{Quantization, ReceiverGeometry, Truncation};
use scenes::triple::TripleTransportFile;
use scenes::wavelet::{bake_wavelet, WaveletTransportFile};
use scenes::{load_environment, Scene};

mod bench;
mod client;
mod gpu_bench;
mod inout_bench;
mod load_cli;
mod sh_bench;
mod study;
mod triple_bench;

#[derive(Parser)]
#[command(
    name = "relight",
    version,
    about = "All-frequency relighting: bake light transport, relight it under environment maps."
)]
struct Cli {
    /// CPU relighting kernel: auto (the widest this CPU has) | portable | avx2 | avx512.
    #[arg(long, global = true, default_value = "auto")]
    cpu_kernel: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct BakeArgs {
    /// Cubemap face resolution of the lighting basis (8..=128, power of two).
    #[arg(long, default_value_t = 32)]
    resolution: u32,
    /// Jittered rays per receiver and cubemap texel.
    #[arg(long, default_value_t = 2)]
    samples: u32,
    /// Camera rays per pixel (pixel receivers).
    #[arg(long, default_value_t = 4)]
    pixel_samples: u32,
    /// Diffuse interreflection bounces.
    #[arg(long, default_value_t = 0)]
    bounces: u32,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// none | threshold:X | topk:K [default: threshold:1e-6; the triple mode: topk:512; the
    /// in–out mode: topk:256 per factor row]
    #[arg(long)]
    truncation: Option<Truncation>,
    /// Truncation of the RGB bounced-light matrix (coloured interreflection), none | threshold:X |
    /// topk:K per channel; default: --truncation.
    #[arg(long)]
    indirect_truncation: Option<Truncation>,
    /// Store values as f32 or i16.
    #[arg(long, default_value = "i16", value_parser = parse_quantization)]
    quantization: Quantization,
    /// Vertex receivers: refine the mesh where neighbouring vertices' transport differs (shadow
    /// and light boundaries), up to this many vertices in all.
    #[arg(long)]
    adaptive_vertices: Option<u32>,
    /// Receivers per transport block (1..=65,536; also the triple mode's rows per block).
    #[arg(long, default_value_t = BakeSettings::default().block_size)]
    block_size: u32,
}

fn parse_quantization(s: &str) -> Result<Quantization, String> {
    match s {
        "f32" => Ok(Quantization::F32),
        "i16" => Ok(Quantization::I16),
        _ => Err(format!("quantization {s:?}: expected f32 or i16")),
    }
}

impl LightArgs {
    /// The same lighting as an API request would name it.
    fn spec(&self) -> LightingSpec {
        LightingSpec::Environment {
            name: self.env.clone(),
            rotation_deg: self.rotation,
            exposure_ev: self.env_exposure,
            terms: self.terms as u32,
            weighting: self.weighting,
        }
    }
}

/// The triple-product mode's visibility truncation by default: the 512 largest coefficients a
/// vertex (docs/BENCHMARKS.md: 1.8% from the untruncated rows, twice as fast).
const TRIPLE_TRUNCATION: Truncation = Truncation::TopK(512);

/// The in–out mode's clusters by default: one per this many vertices (docs/BENCHMARKS.md: 256
/// clusters × 8 vectors on the demo's 15.5K vertices, 0.8% from the plain rows, 17% of the bytes).
const VERTICES_PER_CLUSTER: usize = 64;

/// The in–out mode's truncation by default: the 256 largest coefficients of each factor row (a
/// vertex has `K` of them; docs/BENCHMARKS.md).
const INOUT_TRUNCATION: Truncation = Truncation::TopK(256);

impl BakeArgs {
    fn settings(&self) -> BakeSettings {
        BakeSettings {
            resolution: self.resolution,
            samples_per_texel: self.samples,
            pixel_samples: self.pixel_samples,
            bounces: self.bounces,
            seed: self.seed,
            truncation: self
                .truncation
                .unwrap_or(BakeSettings::default().truncation),
            indirect_truncation: self.indirect_truncation,
            quantization: self.quantization,
            adaptive_vertices: self.adaptive_vertices,
            block_size: self.block_size,
        }
    }
}

#[derive(clap::Args, Clone)]
struct LightArgs {
    /// Environment: a path to an .exr/.hdr file, or a name from the scene manifest.
    #[arg(long)]
    env: String,
    /// Rotation about +Y, degrees.
    #[arg(long, default_value_t = 0.0)]
    rotation: f32,
    /// Environment exposure, stops.
    #[arg(long, default_value_t = 0.0)]
    env_exposure: f32,
    /// Lighting terms kept (0: all).
    #[arg(long, default_value_t = 200)]
    terms: usize,
    /// magnitude | area | transport
    #[arg(long, default_value = "area")]
    weighting: Weighting,
}

/// How frames are displayed: the output options of the API's `OutputSpec` (server/frame/src/tonemap.rs).
#[derive(clap::Args, Clone)]
pub(crate) struct DisplayArgs {
    /// Display exposure, stops: an offset from the automatic exposure, or the exposure itself
    /// without it.
    #[arg(long, default_value_t = 0.0)]
    exposure: f32,
    /// filmic (AgX) | clamp
    #[arg(long, default_value = "filmic")]
    tonemap: ToneCurve,
    /// true | false: expose from the frame's log-average luminance [default: true with filmic,
    /// false with clamp].
    #[arg(long)]
    auto_exposure: Option<bool>,
    /// environment | approximation | black | transparent
    #[arg(long, default_value = "environment")]
    background: Background,
    /// One sample per pixel instead of four.
    #[arg(long)]
    no_antialias: bool,
}

impl DisplayArgs {
    pub(crate) fn output(&self, format: ImageFormat) -> OutputSpec {
        OutputSpec {
            format,
            quality: 90,
            exposure_ev: self.exposure,
            tonemap: self.tonemap,
            auto_exposure: self.auto_exposure,
            background: self.background,
            antialias: !self.no_antialias,
        }
    }
}

#[derive(clap::Args, Clone)]
struct ServeArgs {
    /// Directory of transport files (.rlt) to load; each file's stem is its scene id.
    #[arg(long)]
    scenes: PathBuf,
    /// Directory of environment maps (.exr, .hdr) requests may name [default: the bundled ones].
    #[arg(long)]
    environments: Option<PathBuf>,
    /// Address to listen on. Without API keys only loopback is allowed.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: std::net::SocketAddr,
    /// auto (a hardware GPU if there is one, else the CPU) | cpu | gpu (any Vulkan adapter,
    /// software ones such as lavapipe included; an error without one).
    #[arg(long, default_value = "auto")]
    backend: BackendChoice,
    /// GPU memory scenes may occupy, MiB; a scene that would exceed it is served from the CPU.
    #[arg(long, default_value_t = 4096)]
    gpu_memory_mib: u64,
    /// Largest request body, bytes.
    #[arg(long, default_value_t = 1 << 20)]
    max_body_bytes: usize,
    /// API key file (TOML, see server/src/auth.rs); the RELIGHT_API_KEYS environment variable may hold
    /// the same text instead. With keys, non-loopback addresses are allowed.
    #[arg(long)]
    keys: Option<PathBuf>,
    /// Largest environment upload, bytes.
    #[arg(long, default_value_t = 64 << 20)]
    max_upload_bytes: usize,
    /// Seconds a request's head, and then its body, may each take to arrive: a slower head (or an
    /// idle keep-alive connection) is closed, a slower body gets 408 `body_timeout`.
    #[arg(long, default_value_t = 30.0)]
    read_timeout_s: f64,
    /// Lighting terms one frame may use.
    #[arg(long, default_value_t = protocol::lighting::MAX_LIGHTING_TERMS)]
    max_terms: usize,
    /// Largest image side, pixels (at most 4096).
    #[arg(long, default_value_t = protocol::api::MAX_IMAGE_SIDE)]
    max_image_side: u32,
    /// Frames a WebSocket session gets ahead of its acks.
    #[arg(long, default_value_t = 2)]
    max_in_flight: u32,
    /// Control messages per second per WebSocket session.
    #[arg(long, default_value_t = relight_server::http::DEFAULT_MAX_MESSAGES_PER_SECOND)]
    max_messages_per_second: u32,
    /// Origin a browser may open WebSocket sessions from (repeatable); default: localhost origins.
    #[arg(long = "allowed-origin")]
    allowed_origins: Vec<String>,
    /// Where the triple mode's BRDF families are cached [default: SCENES/brdf-families].
    #[arg(long)]
    families: Option<PathBuf>,
    /// The browser client's built files, served at / [default: web-client/dist of the source tree,
    /// when it is built].
    #[arg(long)]
    web: Option<PathBuf>,
    /// Serve only shard INDEX/COUNT of the scenes: those the router's consistent hash on the scene
    /// id (nginx `hash ... consistent` over --shard-members) sends to member INDEX. Other scenes'
    /// files are not loaded, and the admin API refuses them (409 not_in_shard).
    #[arg(long, requires = "shard_members")]
    shard: Option<scenes::shard::Shard>,
    /// The router's upstream servers, exactly as its upstream block names them (host:port), one per
    /// shard in shard order: comma-separated, or a template with {i} for 0..COUNT (a StatefulSet's
    /// pods, e.g. relight-{i}.relight.relight.svc.cluster.local:8080).
    #[arg(long, requires = "shard")]
    shard_members: Option<String>,
    /// The fewest members the router runs (an autoscaler's minimum replicas) [default: COUNT]: the
    /// router then routes on the ring of the members running, from this many up to COUNT, and
    /// replica INDEX loads every scene it may be sent, its share of the ring of the first
    /// max(INDEX + 1, MIN) members (docs/DEPLOY.md, "Autoscaling").
    #[arg(long, requires = "shard")]
    min_shards: Option<u32>,
}

#[derive(Subcommand)]
enum Command {
    /// Bake a scene's light transport to a transport file.
    Bake {
        /// Scene manifest (TOML).
        #[arg(long)]
        scene: PathBuf,
        /// vertices | pixels
        #[arg(long, default_value = "vertices")]
        receivers: String,
        /// Camera preset for pixel receivers.
        #[arg(long)]
        camera: Option<String>,
        /// wavelet (materials baked in) | triple (visibility only; materials swap at run time,
        /// vertex receivers) | sh (spherical-harmonic transfer vectors, materials baked in) |
        /// inout (BRDF in–out factors, glossy under any view, vertex receivers)
        #[arg(long, default_value = "wavelet")]
        mode: String,
        /// The SH mode's order L (bands 0..=L, (L+1)² coefficients; 2 is the classic 9 terms,
        /// at most 30).
        #[arg(long, default_value_t = 10)]
        order: u32,
        /// The SH mode without visibility or rays: the analytic cosine transfer of each vertex's
        /// normal (at --order 2, the classic 9-term irradiance environment map).
        #[arg(long)]
        unshadowed: bool,
        /// The SH mode: also bake glossy transfer matrices of this order (at most 8; vertex
        /// receivers, direct light), so that materials swap and highlights follow the camera.
        #[arg(long)]
        glossy_order: Option<u32>,
        /// The in–out mode: the most BRDF factors a material keeps (each material keeps the
        /// fewest within --factor-error; a cos–sin pair is never split).
        #[arg(long, default_value_t = 16)]
        terms_k: usize,
        /// The in–out mode: the largest relative L2 error of a material's factorization (the
        /// BRDF's, under the projected solid angle on both sides); a material that needs more
        /// than --terms-k factors for it is refused, as are overrides beyond it at run time.
        #[arg(long, default_value_t = 0.5)]
        factor_error: f64,
        /// The in–out mode: compress the factor transport by clustered PCA with N clusters
        /// (shared among the materials by vertex count), auto (one per 64 vertices) or none (the
        /// plain per-vertex rows). docs/BENCHMARKS.md has the table the default comes from.
        #[arg(long, default_value = "auto")]
        clusters: String,
        /// The in–out mode with --clusters: principal vectors per cluster.
        #[arg(long, default_value_t = 8)]
        cpca_vectors: usize,
        /// The in–out mode: bake the factors of another material for a scene material,
        /// NAME=KIND:VALUE (as `render --material`); the file records it as the material baked,
        /// and stays paired with the scene's other bakes (same geometry). Repeatable.
        #[arg(long = "material")]
        materials: Vec<String>,
        #[command(flatten)]
        bake: BakeArgs,
        /// Bake only shard INDEX/COUNT of the receivers (a contiguous range, sizes within one) into
        /// a part file; `relight merge` assembles the parts into the single bake's transport file.
        /// The wavelet, triple and SH modes (with --glossy-order too; not the in–out mode, nor SH
        /// with --unshadowed); not with interreflection for vertex receivers, nor adaptive vertices.
        #[arg(long)]
        shard: Option<scenes::shard::Shard>,
        /// Output transport file (.rlt; for the other modes, by convention SCENE.MODE.rlt beside
        /// the wavelet mode's SCENE.rlt, which `serve` pairs it with, or serves alone when the
        /// scene was baked without the wavelet mode), or part file with --shard.
        #[arg(long)]
        out: PathBuf,
    },
    /// Merge the part files of a sharded bake (`relight bake --shard`) into its transport file:
    /// every shard exactly once, all of one bake (same scene version, settings, mode and cut).
    Merge {
        /// Part files, in any order.
        #[arg(required = true)]
        parts: Vec<PathBuf>,
        /// Output transport file (written to a temporary file, then renamed).
        #[arg(long)]
        out: PathBuf,
    },
    /// Relight a baked transport under an environment and write an image.
    Render {
        /// Transport file: the wavelet mode's SCENE.rlt, or a mode's SCENE.MODE.rlt (which stands
        /// for its scene: SCENE.rlt and the mode files beside it, or for a scene baked without
        /// the wavelet mode, the mode's file alone).
        #[arg(long)]
        transport: PathBuf,
        /// Scene manifest: resolves environment names and checks the transport is current.
        #[arg(long)]
        scene: Option<PathBuf>,
        #[command(flatten)]
        light: LightArgs,
        /// Camera preset (vertex receivers).
        #[arg(long)]
        camera: Option<String>,
        /// Override the image size, WIDTHxHEIGHT (vertex receivers).
        #[arg(long)]
        size: Option<String>,
        #[command(flatten)]
        display: DisplayArgs,
        /// Output PNG.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Output linear EXR.
        #[arg(long)]
        exr: Option<PathBuf>,
        /// auto | cpu | gpu, as for `serve`.
        #[arg(long, default_value = "auto")]
        backend: BackendChoice,
        /// wavelet | triple | sh | inout
        #[arg(long, default_value = "wavelet")]
        mode: String,
        /// The triple mode's transport [default: the transport's sibling STEM.triple.rlt].
        #[arg(long)]
        triple: Option<PathBuf>,
        /// The SH mode's transport [default: the transport's sibling STEM.sh.rlt].
        #[arg(long)]
        sh: Option<PathBuf>,
        /// The in–out mode's transport [default: the transport's sibling STEM.inout.rlt].
        #[arg(long)]
        inout: Option<PathBuf>,
        /// The triple mode: swap a scene material, NAME=KIND:VALUE (ggx:0.2, rough_plastic:0.2,
        /// phong:50, lambertian); repeatable.
        #[arg(long = "material")]
        materials: Vec<String>,
        /// Where the triple mode caches BRDF families [default: ./cache/brdf-families].
        #[arg(long, default_value = "cache/brdf-families")]
        families: PathBuf,
    },
    /// Approximate an environment with its largest Haar terms and print the error.
    Light {
        /// Environment file (.exr or .hdr).
        #[arg(long)]
        env: PathBuf,
        /// Cubemap face resolution.
        #[arg(long, default_value_t = 32)]
        resolution: u32,
        /// Comma-separated term counts.
        #[arg(long, default_value = "50,100,200,500,1000,2000")]
        terms: String,
        /// Rotation about +Y, degrees.
        #[arg(long, default_value_t = 0.0)]
        rotation: f32,
    },
    /// Bake the bundled demo scene if needed and render it under its environments.
    Demo {
        /// Where the bake is cached.
        #[arg(long, default_value = "cache")]
        cache: PathBuf,
        /// Where images go.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Lighting terms per image.
        #[arg(long, default_value_t = 200)]
        terms: usize,
        /// Render the images and exit instead of serving the demo afterwards.
        #[arg(long)]
        no_serve: bool,
        /// Address to serve on.
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: std::net::SocketAddr,
    },
    /// Serve baked scenes over HTTP.
    Serve {
        #[command(flatten)]
        serve: ServeArgs,
    },
    /// Drive a running server (studio pipelines).
    Client {
        #[command(subcommand)]
        command: client::ClientCommand,
    },
    /// Load-test a running server: many sessions and HTTP clients, latency, fairness and the
    /// server's CPU and memory (docs/BENCHMARKS.md, "Load").
    Load(load_cli::LoadArgs),
    /// Haar wavelets against spherical harmonics on a scene: errors by terms kept, plots, crops
    /// and bytes and time at equal error, written as a Markdown report (docs/study).
    Study(study::StudyArgs),
    /// Benchmarks; print figures and ratios (see docs/BENCHMARKS.md).
    Bench {
        #[command(subcommand)]
        which: bench::Which,
    },
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    if cli.cpu_kernel != "auto" {
        let isa: InstructionSet = cli.cpu_kernel.parse().map_err(anyhow::Error::msg)?;
        isa.select().context("--cpu-kernel")?;
    }
    match cli.command {
        Command::Bake {
            scene,
            receivers,
            camera,
            mode,
            order,
            unshadowed,
            glossy_order,
            terms_k,
            factor_error,
            clusters,
            cpca_vectors,
            materials,
            bake: args,
            shard,
            out,
        } => {
            let mut scene = Scene::load(&scene)?;
            if !materials.is_empty() && mode != relight_server::render::INOUT {
                bail!("bake --material is the in–out mode's (--mode inout): other modes bake the manifest's materials, or swap them at run time");
            }
            bake_materials(&mut scene, &materials)?;
            let spec = receiver_spec(&scene, &receivers, camera.as_deref())?;
            if (unshadowed || glossy_order.is_some()) && mode != relight_server::render::SH {
                bail!("--unshadowed and --glossy-order are the SH mode's (--mode sh)");
            }
            if let Some(shard) = shard {
                if unshadowed {
                    bail!("--unshadowed traces no rays: bake it whole, there is nothing to cut");
                }
                return bake_shard(
                    &scene,
                    &spec,
                    &mode,
                    (order, glossy_order),
                    &args,
                    shard,
                    &out,
                );
            }
            match mode.as_str() {
                relight_server::render::WAVELET => {}
                relight_server::render::TRIPLE => {
                    if spec != ReceiverSpec::Vertices {
                        bail!("the triple mode bakes vertex receivers only (--receivers vertices)");
                    }
                    let settings = BakeSettings {
                        truncation: args.truncation.unwrap_or(TRIPLE_TRUNCATION),
                        ..args.settings()
                    };
                    let file = run_bake_triple(&scene, &settings)?;
                    file.write(&out)?;
                    println!(
                        "wrote {} ({} vertices, {} entries, {:.1} MB, {:.0}% of dense, {:.1} s)",
                        out.display(),
                        file.meta.receivers,
                        file.visibility.entries(),
                        file.visibility.bytes() as f64 / 1e6,
                        100.0 * file.visibility.bytes() as f64
                            / file.visibility.dense_bytes() as f64,
                        file.meta.bake_seconds
                    );
                    return Ok(());
                }
                relight_server::render::SH => {
                    let file = if unshadowed {
                        if spec != ReceiverSpec::Vertices {
                            bail!(
                                "--unshadowed bakes vertex receivers only (--receivers vertices)"
                            );
                        }
                        scenes::sh::bake::bake_unshadowed(&scene, &args.settings(), order)?
                    } else {
                        run_bake_sh(&scene, &spec, &args.settings(), order)?
                    };
                    let mut file = file;
                    if let Some(glossy) = glossy_order {
                        if spec != ReceiverSpec::Vertices {
                            bail!(
                                "--glossy-order bakes vertex receivers only (--receivers vertices)"
                            );
                        }
                        let settings = BakeSettings {
                            bounces: 0,
                            ..args.settings()
                        };
                        let bar = ProgressBar::new(0);
                        bar.set_style(
                            ProgressStyle::with_template(
                                "baking glossy transfer {bar:40} {pos}/{len} vertices, {per_sec}, eta {eta}",
                            )
                            .unwrap(),
                        );
                        file.glossy = Some(scenes::sh::glossy::bake_glossy(
                            &scene, &settings, glossy, &bar,
                        )?);
                        bar.finish_and_clear();
                    }
                    file.write(&out)?;
                    println!(
                        "wrote {} ({} receivers, order {order}: {} coefficients each{}{}, {:.1} MB, {:.1} s)",
                        out.display(),
                        file.meta.receivers,
                        protocol::sh::terms(order),
                        if file.indirect.is_some() { " + RGB bounced colour" } else { "" },
                        file.glossy.as_ref().map_or(String::new(), |g| format!(" + glossy matrices of order {}", g.order)),
                        file.bytes() as f64 / 1e6,
                        file.meta.bake_seconds
                    );
                    return Ok(());
                }
                relight_server::render::INOUT => {
                    if spec != ReceiverSpec::Vertices {
                        bail!("the in–out mode bakes vertex receivers only (--receivers vertices)");
                    }
                    let inout =
                        inout_settings(&scene, terms_k, factor_error, &clusters, cpca_vectors)?;
                    let settings = BakeSettings {
                        truncation: args.truncation.unwrap_or(INOUT_TRUNCATION),
                        ..args.settings()
                    };
                    let file = run_bake_inout(&scene, &settings, &inout)?;
                    file.write(&out)?;
                    let factors: Vec<String> = file
                        .meta
                        .materials
                        .keys()
                        .zip(&file.materials)
                        .map(|(name, m)| {
                            format!("{name}: K = {} (error {:.3})", m.tables.len(), m.error)
                        })
                        .collect();
                    let cpca = match &file.transport {
                        scenes::inout::InOutTransport::Plain { .. } => String::new(),
                        scenes::inout::InOutTransport::Clustered(c) => format!(
                            ", {} clusters × {} vectors (relative error {:.4})",
                            c.clusters(),
                            c.vectors,
                            c.error
                        ),
                    };
                    println!(
                        "wrote {} ({} vertices; {}{cpca}; {:.1} MB, {:.1} s)",
                        out.display(),
                        file.meta.receivers,
                        factors.join(", "),
                        file.transport.bytes() as f64 / 1e6,
                        file.meta.bake_seconds
                    );
                    return Ok(());
                }
                other => bail!("unknown mode {other:?}: expected wavelet, triple, sh or inout"),
            }
            let file = run_bake(&scene, &spec, &args.settings())?;
            file.write(&out)?;
            let indirect = file.indirect.as_ref().map_or(String::new(), |b| {
                format!(" + {} RGB entries of bounced colour", b.entries())
            });
            println!(
                "wrote {} ({} receivers, {} entries{indirect}, {:.1} MB, {:.1} s)",
                out.display(),
                file.meta.receivers,
                file.transport.entries(),
                file.transport_bytes() as f64 / 1e6,
                file.meta.bake_seconds
            );
        }
        Command::Merge { parts, out } => {
            let merged = scenes::shard::merge_files(&parts)?;
            merged.write(&out)?;
            let meta = merged.meta();
            println!(
                "wrote {} ({} receivers from {} parts, {:.1} s of baking in all)",
                out.display(),
                meta.receivers,
                parts.len(),
                meta.bake_seconds
            );
        }
        Command::Render {
            transport,
            scene,
            light,
            camera,
            size,
            display,
            out,
            exr,
            backend,
            mode,
            triple,
            sh,
            inout,
            materials,
            families,
        } => {
            // A mode's file (ID.MODE.rlt) stands for its scene: its wavelet file ID.rlt, or, for a
            // scene baked without the wavelet mode, its modes' files alone.
            let transport = relight_server::modes::host_of(&transport)
                .map_or(transport, |(wavelet, _)| wavelet);
            let scene = scene.map(|s| Scene::load(&s)).transpose()?;
            let file = match (transport.is_file(), mode == relight_server::render::WAVELET) {
                (false, false) => None,
                _ => {
                    let file = WaveletTransportFile::read(&transport)?;
                    if let Some(s) = &scene {
                        file.check_scene(s)?;
                    }
                    Some(file)
                }
            };
            let triple_file = if mode == relight_server::render::TRIPLE {
                let path =
                    triple.unwrap_or_else(|| sibling(&transport, relight_server::render::TRIPLE));
                let t = TripleTransportFile::read(&path)
                    .with_context(|| format!("the triple mode's transport {}", path.display()))?;
                if let Some(s) = &scene {
                    t.check_scene(s)?;
                }
                Some(t)
            } else {
                if !materials.is_empty()
                    && mode != relight_server::render::SH
                    && mode != relight_server::render::INOUT
                {
                    bail!("--material needs --mode triple, sh or inout (the wavelet mode bakes materials in)");
                }
                None
            };
            let sh_file = if mode == relight_server::render::SH {
                let path = sh.unwrap_or_else(|| sibling(&transport, relight_server::render::SH));
                let t = scenes::sh::ShTransportFile::read(&path)
                    .with_context(|| format!("the SH mode's transport {}", path.display()))?;
                if let Some(s) = &scene {
                    t.check_scene(s)?;
                }
                Some(t)
            } else {
                None
            };
            let inout_file = if mode == relight_server::render::INOUT {
                let path =
                    inout.unwrap_or_else(|| sibling(&transport, relight_server::render::INOUT));
                let t = scenes::inout::InOutTransportFile::read(&path)
                    .with_context(|| format!("the in–out mode's transport {}", path.display()))?;
                if let Some(s) = &scene {
                    t.check_scene(s)?;
                }
                Some(t)
            } else {
                None
            };
            let env_path = resolve_env(&light.env, scene.as_ref())?;
            let size = size.map(|s| parse_size(&s)).transpose()?;
            let env = load_environment(&env_path)?.image;
            let gpu = GpuContext::for_choice(backend, u64::MAX)
                .context("--backend gpu")?
                .map(std::sync::Arc::new);
            let files = ModeFiles {
                triple: triple_file,
                sh: sh_file,
                inout: inout_file,
            };
            let scene = match file {
                Some(file) => {
                    let mut scene = LoadedScene::place(file, gpu.as_ref());
                    scene.attach(files).map_err(anyhow::Error::msg)?;
                    scene
                }
                None => {
                    let (scene, attached) = LoadedScene::place_modes(files, gpu.as_ref())
                        .context("no transport of the mode was read")?;
                    attached.map_err(anyhow::Error::msg)?;
                    scene
                }
            };
            if let Some(note) = scene.backend_note() {
                eprintln!("backend: {} ({note})", scene.backend());
            }
            if out.is_none() && exr.is_none() {
                bail!("nothing to write: give --out FILE.png and/or --exr FILE.exr");
            }
            let overrides: serde_json::Map<String, serde_json::Value> = materials
                .iter()
                .map(|m| {
                    let (name, material) = parse_shorthand(m).map_err(anyhow::Error::msg)?;
                    Ok((name, serde_json::to_value(material)?))
                })
                .collect::<Result<_>>()?;
            let library = FamilyLibrary::new(Some(families));
            let frame_mode = scene.frame_mode(
                Some(&mode),
                (!overrides.is_empty())
                    .then_some(serde_json::Value::Object(overrides))
                    .as_ref(),
                &library,
                None,
            )?;
            let output = display.output(ImageFormat::Png);
            let pixels = render(
                &scene,
                &frame_mode,
                &env,
                &light,
                camera.as_deref(),
                size,
                &output,
            )?;
            if let Some(p) = out {
                std::fs::write(&p, pixels.encode(&output)?)
                    .with_context(|| format!("writing {}", p.display()))?;
                println!("wrote {}", p.display());
            }
            if let Some(p) = exr {
                let exr = OutputSpec {
                    format: ImageFormat::Exr,
                    ..output
                };
                std::fs::write(&p, pixels.encode(&exr)?)
                    .with_context(|| format!("writing {}", p.display()))?;
                println!("wrote {}", p.display());
            }
        }
        Command::Light {
            env,
            resolution,
            terms,
            rotation,
        } => {
            let layout = CubemapLayout::new(resolution)?;
            let loaded = load_environment(&env)?;
            let proj = ProjectedEnvironment::new(
                &loaded.image,
                layout,
                EnvironmentTransform {
                    rotation_deg: rotation,
                    exposure_ev: 0.0,
                },
            );
            let reference = loaded.image.power(4);
            let power = proj.cubemap.power();
            println!(
                "{}: {}x{}, {} texels clamped; cubemap {}² power ratio {:.5} {:.5} {:.5}",
                env.display(),
                loaded.image.width,
                loaded.image.height,
                loaded.clamped_texels,
                resolution,
                power[0] / reference[0],
                power[1] / reference[1],
                power[2] / reference[2]
            );
            println!("{:>6}  {:>10}  {:>10}", "terms", "magnitude", "area");
            for n in terms.split(',') {
                let n: usize = n
                    .trim()
                    .parse()
                    .context("--terms takes comma-separated counts")?;
                let e = |w| {
                    protocol::lighting::relative_error(
                        &proj.coefficients,
                        &proj.approximate(n, w, None).unwrap(),
                    )
                };
                println!(
                    "{n:>6}  {:>10.5}  {:>10.5}",
                    e(Weighting::Magnitude),
                    e(Weighting::Area)
                );
            }
        }
        Command::Demo {
            cache,
            out,
            terms,
            no_serve,
            addr,
        } => {
            let (wavelet, bakes) = demo(&cache, &out, terms)?;
            if no_serve {
                for bake in bakes {
                    (bake.run)()?;
                }
            } else {
                // The other modes bake while the server serves the wavelet mode: the page is up
                // sooner, and each mode joins the scene when its bake is done.
                let background = (!bakes.is_empty()).then(|| {
                    Box::new(
                        move |state: std::sync::Arc<relight_server::http::AppState>| {
                            bake_in_background(&state, &wavelet, bakes)
                        },
                    ) as ServeWork
                });
                let args = ServeArgs {
                    scenes: cache,
                    environments: None,
                    addr,
                    backend: BackendChoice::Auto,
                    gpu_memory_mib: 4096,
                    max_body_bytes: 1 << 20,
                    max_upload_bytes: 64 << 20,
                    read_timeout_s: 30.0,
                    max_terms: protocol::lighting::MAX_LIGHTING_TERMS,
                    max_image_side: protocol::api::MAX_IMAGE_SIDE,
                    max_in_flight: 2,
                    max_messages_per_second: relight_server::http::DEFAULT_MAX_MESSAGES_PER_SECOND,
                    keys: None,
                    allowed_origins: Vec::new(),
                    families: None,
                    web: None,
                    shard: None,
                    shard_members: None,
                    min_shards: None,
                };
                serve(&args, background)?;
            }
        }
        Command::Serve { serve: args } => serve(&args, None)?,
        Command::Client { command } => client::run(command)?,
        Command::Load(args) => load_cli::run(args)?,
        Command::Study(args) => study::run(args)?,
        Command::Bench { which } => bench::run(which)?,
    }
    Ok(())
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s.split_once('x').context("--size takes WIDTHxHEIGHT")?;
    Ok((w.parse()?, h.parse()?))
}

fn receiver_spec(scene: &Scene, kind: &str, camera: Option<&str>) -> Result<ReceiverSpec> {
    Ok(match kind {
        "vertices" => ReceiverSpec::Vertices,
        "pixels" => {
            let (_, c) = scene
                .manifest
                .camera(camera)
                .context("pixel receivers need a camera preset in the manifest")?;
            ReceiverSpec::Pixels(*c)
        }
        other => bail!("unknown receiver kind {other:?}: expected vertices or pixels"),
    })
}

/// Bakes the triple mode's visibility with a progress bar on stderr.
pub fn run_bake_triple(scene: &Scene, settings: &BakeSettings) -> Result<TripleTransportFile> {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "baking visibility {bar:40} {pos}/{len} vertices, {per_sec}, eta {eta}",
        )
        .unwrap(),
    );
    let file = scenes::triple::bake_triple(scene, settings, &bar)?;
    bar.finish_and_clear();
    Ok(file)
}

/// Bakes the in–out mode's factor transport with a progress bar on stderr.
/// Swaps scene materials for a bake, each `NAME=KIND:VALUE` (`bake --material`): the file's header
/// records the materials baked, and the scene hash stays the manifest's, so that the file pairs
/// with the scene's other bakes.
fn bake_materials(scene: &mut Scene, materials: &[String]) -> Result<()> {
    for m in materials {
        let (name, material) = parse_shorthand(m).map_err(anyhow::Error::msg)?;
        material.validate().map_err(anyhow::Error::msg)?;
        let Some(slot) = scene.materials.iter_mut().find(|(n, _)| *n == name) else {
            bail!(
                "--material {m}: the scene has no material {name:?} (materials: {})",
                scene
                    .materials
                    .iter()
                    .map(|(n, _)| n.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        };
        slot.1 = material.clone();
        scene.manifest.materials.insert(name, material);
    }
    Ok(())
}

/// The in–out bake's settings from the command line: `clusters` is `auto` (one per
/// [`VERTICES_PER_CLUSTER`] vertices), `none` (plain rows) or a count.
fn inout_settings(
    scene: &Scene,
    terms_k: usize,
    factor_error: f64,
    clusters: &str,
    vectors: usize,
) -> Result<scenes::inout::InOutSettings> {
    let clusters = match clusters {
        "none" => None,
        "auto" => Some(scene.mesh.positions.len().div_ceil(VERTICES_PER_CLUSTER)),
        n => Some(
            n.parse::<usize>()
                .ok()
                .filter(|&n| n > 0)
                .with_context(|| {
                    format!("--clusters {n:?}: expected a positive count, auto or none")
                })?,
        ),
    };
    Ok(scenes::inout::InOutSettings {
        max_terms: terms_k,
        bound: factor_error,
        clustering: clusters.map(|clusters| scenes::inout::cpca::ClusterSettings {
            clusters: clusters.min(scenes::inout::cpca::MAX_CLUSTERS),
            vectors,
        }),
    })
}

fn run_bake_inout(
    scene: &Scene,
    settings: &BakeSettings,
    inout: &scenes::inout::InOutSettings,
) -> Result<scenes::inout::InOutTransportFile> {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "baking in–out factors {bar:40} {pos}/{len} vertices, {per_sec}, eta {eta}",
        )
        .unwrap(),
    );
    let file = scenes::inout::bake_inout(scene, settings, inout, &bar)?;
    bar.finish_and_clear();
    Ok(file)
}

/// Bakes the SH mode's transfer vectors with a progress bar on stderr.
pub fn run_bake_sh(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    order: u32,
) -> Result<scenes::sh::ShTransportFile> {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "baking SH transfer {bar:40} {pos}/{len} receivers, {per_sec}, eta {eta}",
        )
        .unwrap(),
    );
    let file = scenes::sh::bake_sh(scene, spec, settings, order, &bar)?;
    bar.finish_and_clear();
    Ok(file)
}

/// Bakes with a progress bar on stderr.
pub fn run_bake(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
) -> Result<WaveletTransportFile> {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("baking {bar:40} {pos}/{len} receivers, {per_sec}, eta {eta}")
            .unwrap(),
    );
    let file = bake_wavelet(scene, spec, settings, &bar)?;
    bar.finish_and_clear();
    Ok(file)
}

/// `relight bake --shard`: one part file (beside the mode, the SH mode's order and glossy order).
fn bake_shard(
    scene: &Scene,
    spec: &ReceiverSpec,
    mode: &str,
    (order, glossy_order): (u32, Option<u32>),
    args: &BakeArgs,
    shard: scenes::shard::Shard,
    out: &Path,
) -> Result<()> {
    use scenes::shard::PartMode;
    let (mode, settings) = match mode {
        relight_server::render::WAVELET => (PartMode::Wavelet, args.settings()),
        relight_server::render::TRIPLE => (
            PartMode::Triple,
            BakeSettings {
                truncation: args.truncation.unwrap_or(TRIPLE_TRUNCATION),
                ..args.settings()
            },
        ),
        relight_server::render::SH => (
            PartMode::Sh {
                order,
                glossy_order,
            },
            args.settings(),
        ),
        relight_server::render::INOUT => bail!(
            "the in–out mode's bake is not cut into shards yet: bake it whole (relight bake --mode inout)"
        ),
        other => bail!("unknown mode {other:?}: expected wavelet, triple or sh"),
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "baking shard {shard} {{bar:40}} {{pos}}/{{len}} receivers, {{per_sec}}, eta {{eta}}"
        ))
        .unwrap(),
    );
    let part = scenes::shard::bake_part(scene, spec, &settings, mode, shard, &bar)?;
    bar.finish_and_clear();
    part.write(out)?;
    let range = part.receiver_range();
    println!(
        "wrote {} (shard {shard}: receivers {}..{} of {}, {:.1} s)",
        out.display(),
        range.start,
        range.end,
        part.meta.bake.receivers,
        part.meta.bake.bake_seconds
    );
    Ok(())
}

fn resolve_env(env: &str, scene: Option<&Scene>) -> Result<PathBuf> {
    if let Some(s) = scene {
        if let Some(p) = s.manifest.environments.get(env) {
            return Ok(s.manifest.resolve(p));
        }
    }
    let p = PathBuf::from(env);
    if p.exists() {
        Ok(p)
    } else {
        bail!("environment {env:?} is neither a file nor a name in the scene manifest")
    }
}

/// Relights `file` under the environment `env` (placed and chosen by `light`) and returns the
/// linear frame composited over `output`'s background with its display exposure, through the same
/// pipeline as the HTTP API's render endpoint.
fn render(
    scene: &LoadedScene,
    mode: &FrameMode,
    env: &LatLongImage,
    light: &LightArgs,
    camera: Option<&str>,
    size: Option<(u32, u32)>,
    output: &OutputSpec,
) -> Result<FramePixels> {
    let file = &scene.file;
    let environments = EnvironmentLibrary::default();
    environments.insert(&light.env, env.clone());
    let spec = light.spec();
    let lighting = resolve_lighting(file, &spec, &environments)?;
    let backdrop = resolve_backdrop(
        output,
        NamedEnvironment::of(&spec).as_ref(),
        &lighting,
        &environments,
    )?;
    let view = match (camera, size, &file.geometry) {
        (None, None, _) | (_, _, ReceiverGeometry::Pixels { .. }) => None,
        (name, size, _) => Some(ViewSpec::Preset {
            name: name
                .or(file.meta.default_camera.as_deref())
                .or(file.meta.cameras.keys().next().map(String::as_str))
                .context("the transport has no camera presets")?
                .to_string(),
            width: size.map(|s| s.0),
            height: size.map(|s| s.1),
        }),
    };
    relight_server::render::validate_output(output)?;
    let mode = match mode {
        FrameMode::Sh { lighting: None, .. } => mode.with_sh_lighting(
            relight_server::render::resolve_sh_lighting(scene, &spec, &environments)?,
        ),
        mode => mode.clone(),
    };
    Ok(render_pixels(
        scene,
        &mode,
        &lighting,
        view.as_ref(),
        output,
        &backdrop,
        &FrameLimits::default(),
        None,
        &mut Timings::default(),
    )?)
}

/// Work a server runs beside serving, once its scenes are loaded (the demo's later bakes).
type ServeWork = Box<dyn FnOnce(std::sync::Arc<relight_server::http::AppState>) + Send>;

fn serve(args: &ServeArgs, background: Option<ServeWork>) -> Result<()> {
    use relight_server::http::{self, AppState, Limits};
    let gpu = GpuContext::for_choice(args.backend, args.gpu_memory_mib << 20)
        .context("--backend gpu")?
        .map(std::sync::Arc::new);
    let keys = match (&args.keys, std::env::var("RELIGHT_API_KEYS")) {
        (Some(path), _) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("reading API keys from {}", path.display()))?,
        ),
        (None, Ok(text)) => Some(text),
        (None, Err(_)) => None,
    };
    let auth = keys
        .map(|text| {
            relight_server::auth::Auth::parse(&text).map_err(|e| anyhow::anyhow!("API keys: {e}"))
        })
        .transpose()?;
    if auth.is_none() && !args.addr.ip().is_loopback() {
        bail!(
            "refusing to listen on {}: without API keys (--keys or RELIGHT_API_KEYS) the server binds only to loopback",
            args.addr
        );
    }
    let env_dir = args
        .environments
        .clone()
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenes/assets/envs"));
    let environments = EnvironmentLibrary::from_dir(&env_dir)
        .with_context(|| format!("reading environments from {}", env_dir.display()))?;
    let mut state = AppState::new(
        environments,
        Limits {
            max_body_bytes: args.max_body_bytes,
            max_upload_bytes: args.max_upload_bytes,
            read_timeout: std::time::Duration::try_from_secs_f64(args.read_timeout_s)
                .ok()
                .filter(|t| !t.is_zero())
                .context("--read-timeout-s must be a positive number of seconds")?,
            max_terms: args.max_terms,
            max_image_side: args.max_image_side,
            max_in_flight: args.max_in_flight,
            max_messages_per_second: args.max_messages_per_second,
            ..Limits::default()
        },
    );
    let keyed = auth.is_some();
    state.build.commit = env!("RELIGHT_COMMIT").to_string();
    state.auth = auth;
    state.allowed_origins = args.allowed_origins.clone();
    state.scenes_dir = Some(args.scenes.clone());
    if let (Some(shard), Some(spec)) = (args.shard, &args.shard_members) {
        let members = relight_server::shard::members(spec, shard.count)
            .map_err(anyhow::Error::msg)
            .context("--shard-members")?;
        state.shard = Some(
            relight_server::shard::CatalogueShard::new(shard, members, args.min_shards)
                .map_err(anyhow::Error::msg)
                .context("--shard-members")?,
        );
    }
    state.web_dir = args.web.clone().or_else(|| {
        let built = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../web-client/dist");
        built.join("index.html").exists().then_some(built)
    });
    state.families = FamilyLibrary::new(Some(
        args.families
            .clone()
            .unwrap_or_else(|| args.scenes.join("brdf-families")),
    ));
    let backend = match &gpu {
        Some(g) => format!("GPU backend: {}", g.adapter().name),
        None => format!("CPU backend, {} kernel", InstructionSet::selected()),
    };
    state.gpu = gpu;
    let state = std::sync::Arc::new(state);
    let failed = state
        .load_dir(&args.scenes)
        .with_context(|| format!("reading scenes from {}", args.scenes.display()))?;
    for (file, error) in &failed {
        eprintln!("skipped {file}: {error}");
    }
    state.warm_families();
    {
        let state = state.clone();
        std::thread::spawn(move || state.warm_environments());
    }
    if let Some(work) = background {
        let state = state.clone();
        std::thread::spawn(move || work(state));
    }
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.addr)
            .await
            .with_context(|| format!("binding {}", args.addr))?;
        let scenes = state
            .scenes
            .read()
            .unwrap()
            .keys()
            .cloned()
            .collect::<Vec<_>>()
            .join(", ");
        let client = match &state.web_dir {
            Some(dir) => format!(
                "the browser client: open http://{}/ (from {})",
                listener.local_addr()?,
                dir.display()
            ),
            None => "no browser client built (scripts/demo.sh builds it, or npm ci && npm run build in web-client)".to_string(),
        };
        // Written without `println!`, whose failure panics: a supervisor (or a test) may read the
        // address line and close the pipe, which must not take the server down.
        let scenes = if scenes.is_empty() {
            "no scenes".to_string()
        } else {
            scenes
        };
        let scenes = match &state.shard {
            Some(c) => format!("shard {} of the scenes ({scenes})", c.shard),
            None => scenes,
        };
        let keys = if keyed {
            "API keys required"
        } else {
            "no API keys: loopback only"
        };
        let addr = listener.local_addr()?;
        {
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            let _ = writeln!(
                out,
                "relight serving {scenes} on http://{addr} ({backend}; {keys})\n{client}"
            );
            let _ = out.flush();
        }
        http::serve(listener, state, http::shutdown_signal()).await?;
        anyhow::Ok(())
    })
}

/// The demo's SH order: 121 coefficients a vertex.
const DEMO_SH_ORDER: u32 = 10;

/// The demo's in–out material, and the factorization's error bound it is baked with.
const DEMO_INOUT_MATERIAL: &str = "clay=ggx:0.6";
const DEMO_INOUT_ERROR: f64 = 0.2;

/// The demo scene's manifest, found beside the executable's source tree.
pub fn demo_manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenes/demo/scene.toml")
}

/// One of the demo's bakes of another mode beside the wavelet transport.
struct ModeBake {
    /// The mode's name.
    mode: &'static str,
    /// Bakes and writes the mode's file.
    run: Box<dyn FnOnce() -> Result<()> + Send>,
}

/// Runs `bakes` while `state` serves the demo, on the idle pool ([`relight_server::idle`]): the
/// scene lists them as pending, and each joins it (the scene reloaded from `wavelet` and its
/// siblings) when done. A failed bake is reported and
/// leaves the scene without that mode.
fn bake_in_background(
    state: &std::sync::Arc<relight_server::http::AppState>,
    wavelet: &Path,
    bakes: Vec<ModeBake>,
) {
    let id = wavelet
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default()
        .to_string();
    let mut pending: Vec<String> = bakes.iter().map(|b| b.mode.to_string()).collect();
    state
        .pending_modes
        .write()
        .unwrap()
        .insert(id.clone(), pending.clone());
    for bake in bakes {
        // At the lowest priority: the frames of the sessions already open come first.
        match relight_server::idle::run(bake.run) {
            Ok(()) => {
                for (file, error) in state.load_scene(&id, wavelet) {
                    eprintln!("reloading {file}: {error}");
                }
                if bake.mode == relight_server::render::TRIPLE {
                    // Its BRDF families, as `serve` warms them for the scenes it starts with.
                    state.warm_families();
                }
            }
            Err(e) => eprintln!("the demo's {} bake failed: {e:#}", bake.mode),
        }
        pending.retain(|m| m != bake.mode);
        let mut all = state.pending_modes.write().unwrap();
        match pending.is_empty() {
            true => all.remove(&id),
            false => all.insert(id.clone(), pending.clone()),
        };
    }
    println!("the demo scene has all its modes now");
}

/// Prints how long a bake took and where it went.
fn baked(start: Instant, path: &Path) {
    println!(
        "baked in {:.1} s -> {}",
        start.elapsed().as_secs_f64(),
        path.display()
    );
}

/// The demo's bakes of the triple, SH and in–out modes beside the wavelet transport at `path`:
/// those whose cached files are missing or stale.
fn demo_mode_bakes(scene: &Scene, path: &Path) -> Result<Vec<ModeBake>> {
    let mut bakes = Vec::new();
    let scene = std::sync::Arc::new(scene.clone());
    // The triple-product mode's visibility (about 10 s here): `serve` pairs it with the wavelet
    // transport, so the demo scene also renders glossy materials that follow the camera.
    let triple_settings = BakeSettings {
        samples_per_texel: 1,
        truncation: TRIPLE_TRUNCATION,
        ..BakeSettings::default()
    };
    let triple_path = sibling(path, relight_server::render::TRIPLE);
    let triple_fresh = TripleTransportFile::read(&triple_path)
        .is_ok_and(|f| f.check_scene(&scene).is_ok() && f.meta.bake == triple_settings);
    if !triple_fresh {
        let scene = scene.clone();
        bakes.push(ModeBake {
            mode: relight_server::render::TRIPLE,
            run: Box::new(move || {
                let start = Instant::now();
                println!(
                    "baking the triple-product mode's visibility of {} vertices...",
                    scene.mesh.positions.len()
                );
                run_bake_triple(&scene, &triple_settings)?.write(&triple_path)?;
                baked(start, &triple_path);
                Ok(())
            }),
        });
    }
    // The SH mode's transfer vectors at order 10 (about 10 s here), so that the browser compares
    // the two bases on the same scene.
    let sh_settings = BakeSettings {
        samples_per_texel: 1,
        ..BakeSettings::default()
    };
    let sh_path = sibling(path, relight_server::render::SH);
    let sh_fresh = scenes::sh::ShTransportFile::read(&sh_path).is_ok_and(|f| {
        f.check_scene(&scene).is_ok() && f.meta.bake == sh_settings && f.order == DEMO_SH_ORDER
    });
    if !sh_fresh {
        let scene = scene.clone();
        bakes.push(ModeBake {
            mode: relight_server::render::SH,
            run: Box::new(move || {
                let start = Instant::now();
                println!(
                    "baking the SH mode's transfer of {} vertices at order {DEMO_SH_ORDER}...",
                    scene.mesh.positions.len()
                );
                run_bake_sh(&scene, &ReceiverSpec::Vertices, &sh_settings, DEMO_SH_ORDER)?
                    .write(&sh_path)?;
                baked(start, &sh_path);
                Ok(())
            }),
        });
    }
    // The in–out mode's factor transport (about 13 s here): the bunny as the GGX conductor of
    // α 0.6, within 20% in 5 factors, so that the demo also shows glossy relighting whose view
    // changes cost a few multiply-adds a vertex. Materials near it swap in at run time.
    let mut inout_scene = Scene::load(&demo_manifest())?;
    bake_materials(&mut inout_scene, &[DEMO_INOUT_MATERIAL.to_string()])?;
    let inout = inout_settings(&inout_scene, 16, DEMO_INOUT_ERROR, "auto", 8)?;
    let inout_bake = BakeSettings {
        samples_per_texel: 1,
        truncation: INOUT_TRUNCATION,
        ..BakeSettings::default()
    };
    let inout_path = sibling(path, relight_server::render::INOUT);
    let inout_fresh = scenes::inout::InOutTransportFile::read(&inout_path).is_ok_and(|f| {
        f.check_scene(&inout_scene).is_ok()
            && f.meta.bake == inout_bake
            && f.bound == DEMO_INOUT_ERROR
            && f.meta.materials == inout_scene.manifest.materials
    });
    if !inout_fresh {
        bakes.push(ModeBake {
            mode: relight_server::render::INOUT,
            run: Box::new(move || {
                let start = Instant::now();
                println!(
                    "baking the in–out mode's factors of {} vertices ({DEMO_INOUT_MATERIAL})...",
                    inout_scene.mesh.positions.len()
                );
                run_bake_inout(&inout_scene, &inout_bake, &inout)?.write(&inout_path)?;
                baked(start, &inout_path);
                Ok(())
            }),
        });
    }
    Ok(bakes)
}

/// The demo's wavelet bake (cached in `cache`) and stills (into `out`); returns the wavelet file's
/// path and the other modes' bakes still to run.
fn demo(cache: &Path, out: &Path, terms: usize) -> Result<(PathBuf, Vec<ModeBake>)> {
    let scene = Scene::load(&demo_manifest())?;
    // Vertex receivers refined where shadows fall, to twice the scene's vertices, one ray per
    // texel: the frame from the reference camera is within 1.5 times the pixel mode's error of
    // the Mitsuba reference (tests/tests/mitsuba.rs bakes the same), and the bake takes about as
    // long as the unrefined one at two rays did, so that the first run stays under five minutes.
    let settings = BakeSettings {
        samples_per_texel: 1,
        adaptive_vertices: Some(2 * scene.mesh.positions.len() as u32),
        ..BakeSettings::default()
    };
    let path = cache.join("bunny-demo.vertices.rlt");
    let fresh = match WaveletTransportFile::read(&path) {
        Ok(f) if f.check_scene(&scene).is_ok() && f.meta.bake == settings => Some(f),
        Ok(_) => {
            println!("cached bake {} is stale; rebaking", path.display());
            None
        }
        Err(e) => {
            if path.exists() {
                println!("cached bake unusable ({e}); rebaking");
            }
            None
        }
    };
    let file = match fresh {
        Some(f) => f,
        None => {
            let start = Instant::now();
            println!(
                "baking {} vertices, refined where shadows fall to {}, at {}² per face...",
                scene.mesh.positions.len(),
                settings.adaptive_vertices.unwrap_or(0),
                settings.resolution
            );
            let f = run_bake(&scene, &ReceiverSpec::Vertices, &settings)?;
            f.write(&path)?;
            println!(
                "baked in {:.1} s -> {}",
                start.elapsed().as_secs_f64(),
                path.display()
            );
            f
        }
    };
    let bakes = demo_mode_bakes(&scene, &path)?;
    std::fs::create_dir_all(out)?;
    // The demo's stills come from the CPU path; the server it starts next picks its own backend.
    let file = LoadedScene::cpu(file);
    for (name, env_path) in &scene.manifest.environments {
        let env = load_environment(&scene.manifest.resolve(env_path))?.image;
        for rotation in [0.0f32, 90.0] {
            let light = LightArgs {
                env: name.clone(),
                rotation,
                env_exposure: 0.0,
                terms,
                weighting: Weighting::Area,
            };
            let start = Instant::now();
            let output = OutputSpec::default();
            let pixels = render(
                &file,
                &FrameMode::Wavelet,
                &env,
                &light,
                None,
                None,
                &output,
            )?;
            let stem = format!("{name}_rot{rotation}");
            std::fs::write(out.join(format!("{stem}.png")), pixels.encode(&output)?)?;
            let exr = OutputSpec {
                format: ImageFormat::Exr,
                ..output
            };
            std::fs::write(out.join(format!("{stem}.exr")), pixels.encode(&exr)?)?;
            println!(
                "{stem}: {terms} terms, {:.0} ms -> {}",
                start.elapsed().as_secs_f64() * 1e3,
                out.join(format!("{stem}.png")).display()
            );
        }
    }
    Ok((path, bakes))
}
