//! `relight client`: drive a Relight server from scripts (the studio pipeline).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use protocol::api::{ErrorBody, ImageFormat, LightingSpec, RenderRequest, ViewSpec};
use protocol::Weighting;

/// Client subcommands.
#[derive(clap::Subcommand, Clone)]
pub enum ClientCommand {
    /// Render a batch of lighting and camera variations to files.
    Render(RenderArgs),
}

/// `relight client render`.
#[derive(clap::Args, Clone)]
pub struct RenderArgs {
    /// Server base URL, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    server: String,
    /// Scene id.
    #[arg(long)]
    scene: String,
    /// An environment file to upload (.exr, .hdr), or the name of one the server holds.
    #[arg(long)]
    env: String,
    /// Comma-separated rotations about +Y, degrees.
    #[arg(long, default_value = "0")]
    rotations: String,
    /// Comma-separated camera presets (default: the scene's default camera).
    #[arg(long)]
    cameras: Option<String>,
    /// Lighting terms.
    #[arg(long, default_value_t = 200)]
    terms: u32,
    /// magnitude | area | transport
    #[arg(long, default_value = "area")]
    weighting: Weighting,
    /// png | jpeg | exr
    #[arg(long, default_value = "png", value_parser = parse_format)]
    format: ImageFormat,
    #[command(flatten)]
    display: crate::DisplayArgs,
    /// API key (or set RELIGHT_TOKEN).
    #[arg(long, env = "RELIGHT_TOKEN")]
    token: Option<String>,
    /// Attempts per image on transient errors (connection failures, 429, 502, 503, 504).
    #[arg(long, default_value_t = 4)]
    attempts: u32,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

fn parse_format(s: &str) -> Result<ImageFormat, String> {
    match s {
        "png" => Ok(ImageFormat::Png),
        "jpeg" | "jpg" => Ok(ImageFormat::Jpeg),
        "exr" => Ok(ImageFormat::Exr),
        _ => Err(format!("format {s:?}: expected png, jpeg or exr")),
    }
}

/// Runs a client command.
pub fn run(cmd: ClientCommand) -> Result<()> {
    let runtime = tokio::runtime::Runtime::new()?;
    match cmd {
        ClientCommand::Render(args) => runtime.block_on(render(args)),
    }
}

/// Whether a failed attempt is worth repeating.
fn transient(status: Option<reqwest::StatusCode>) -> bool {
    match status {
        None => true,
        Some(s) => matches!(s.as_u16(), 429 | 502 | 503 | 504),
    }
}

/// Sends `make()` until it succeeds, fails for good, or `attempts` run out, backing off between.
async fn with_retries(
    attempts: u32,
    what: &str,
    make: impl Fn() -> reqwest::RequestBuilder,
) -> Result<reqwest::Response> {
    let mut last = String::new();
    for attempt in 0..attempts.max(1) {
        if attempt > 0 {
            tokio::time::sleep(Duration::from_millis(200 << attempt.min(6))).await;
        }
        match make().send().await {
            Ok(r) if r.status().is_success() => return Ok(r),
            Ok(r) => {
                let status = r.status();
                let body = r.text().await.unwrap_or_default();
                let msg = serde_json::from_str::<ErrorBody>(&body)
                    .map(|e| format!("{}: {}", e.code, e.message))
                    .unwrap_or(body);
                last = format!("{what}: HTTP {status}: {msg}");
                if !transient(Some(status)) {
                    bail!(last);
                }
            }
            Err(e) => {
                last = format!("{what}: {e}");
                if !transient(e.status()) {
                    bail!(last);
                }
            }
        }
    }
    bail!("{last} (gave up after {attempts} attempts)")
}

async fn render(args: RenderArgs) -> Result<()> {
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(120))
        .build()?;
    let base = args.server.trim_end_matches('/').to_string();
    let auth = |rb: reqwest::RequestBuilder| match &args.token {
        Some(t) => rb.bearer_auth(t),
        None => rb,
    };
    // A local file is uploaded once; anything else names a server-side environment.
    let env_name = if Path::new(&args.env).is_file() {
        let bytes = std::fs::read(&args.env).with_context(|| format!("reading {}", args.env))?;
        let r = with_retries(args.attempts, "upload", || {
            // `scene` sends the upload to the scene's replica behind a sharded deployment's router.
            auth(client.post(format!("{base}/v1/environments")))
                .query(&[("scene", &args.scene)])
                .body(bytes.clone())
        })
        .await?;
        let v: serde_json::Value = r.json().await?;
        v["id"]
            .as_str()
            .context("upload reply without id")?
            .to_string()
    } else {
        args.env.clone()
    };
    let rotations: Vec<f32> = args
        .rotations
        .split(',')
        .map(|r| {
            r.trim()
                .parse::<f32>()
                .with_context(|| format!("rotation {r:?}"))
        })
        .collect::<Result<_>>()?;
    let cameras: Vec<Option<String>> = match &args.cameras {
        Some(c) => c.split(',').map(|s| Some(s.trim().to_string())).collect(),
        None => vec![None],
    };
    std::fs::create_dir_all(&args.out)?;
    let jobs: Vec<(Option<String>, f32)> = cameras
        .iter()
        .flat_map(|c| rotations.iter().map(move |&r| (c.clone(), r)))
        .collect();
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(ProgressStyle::with_template("rendering {bar:40} {pos}/{len} {msg}").unwrap());
    let ext = match args.format {
        ImageFormat::Png => "png",
        ImageFormat::Jpeg => "jpg",
        ImageFormat::Exr => "exr",
    };
    let mut failures = Vec::new();
    for (camera, rotation) in jobs {
        let req = RenderRequest {
            lighting: LightingSpec::Environment {
                name: env_name.clone(),
                rotation_deg: rotation,
                exposure_ev: 0.0,
                terms: args.terms,
                weighting: args.weighting,
            },
            view: camera.clone().map(|name| ViewSpec::Preset {
                name,
                width: None,
                height: None,
            }),
            output: args.display.output(args.format),
            material: None,
            mode: None,
        };
        let stem = format!(
            "{}_{}rot{rotation}",
            args.scene,
            camera
                .as_deref()
                .map(|c| format!("{c}_"))
                .unwrap_or_default()
        );
        bar.set_message(stem.clone());
        let body = serde_json::to_vec(&req)?;
        let url = format!("{base}/v1/scenes/{}/render", args.scene);
        match with_retries(args.attempts, &stem, || {
            auth(client.post(&url))
                .header("content-type", "application/json")
                .body(body.clone())
        })
        .await
        {
            Ok(r) => {
                let bytes = r.bytes().await?;
                let path = args.out.join(format!("{stem}.{ext}"));
                std::fs::write(&path, &bytes)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Err(e) => failures.push(e.to_string()),
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    if !failures.is_empty() {
        for f in &failures {
            eprintln!("failed: {f}");
        }
        bail!(
            "{} of {} renders failed",
            failures.len(),
            bar.length().unwrap_or(0)
        );
    }
    println!(
        "wrote {} images to {}",
        bar.length().unwrap_or(0),
        args.out.display()
    );
    Ok(())
}
