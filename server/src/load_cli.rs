//! `relight load`: the load-test harness's command line (the harness is the `relight-load` crate,
//! `tests/load`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use load::{Config, Report, Scenario};

/// `relight load`.
#[derive(clap::Args, Clone, Debug)]
pub struct LoadArgs {
    /// Server base URL, e.g. http://127.0.0.1:8080 (loopback only, unless --allow-host names it).
    #[arg(long)]
    server: String,
    /// Scene id [default: the first the server lists; every scene for the mixed scenario].
    #[arg(long)]
    scene: Option<String>,
    /// Sessions measured (burst and slow-reader add their one disruptive client).
    #[arg(long, default_value_t = 8)]
    sessions: usize,
    /// Seconds of load, after ramp-up.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Edits a second per steady session.
    #[arg(long, default_value_t = 30.0)]
    rate: f64,
    /// Every n-th edit of a session orbits the camera (vertex scenes; 0: never). A frame that
    /// reflects an orbit finds its view's fragments again, two to three times a lighting frame's
    /// cost, so the mix sets what a server can deliver.
    #[arg(long, default_value_t = 5)]
    orbit_every: u32,
    /// steady | interactive | burst | slow-reader | churn | mixed
    #[arg(long, value_enum, default_value_t = Scenario::Steady)]
    scenario: Scenario,
    /// Seconds over which sessions connect.
    #[arg(long, default_value_t = 1.0)]
    ramp_up: f64,
    /// Frame side, pixels (vertex scenes; the default camera's aspect is kept).
    #[arg(long, default_value_t = 512)]
    size: u32,
    /// Frame encoding: png | jpeg.
    #[arg(long, default_value = "jpeg")]
    format: String,
    /// The report as JSON on standard output (the table then goes to standard error).
    #[arg(long)]
    json: bool,
    /// Comma-separated session counts to run one after another (e.g. 1,8,32,128) instead of
    /// --sessions; the JSON is then an array of reports.
    #[arg(long)]
    sweep: Option<String>,
    /// With --sweep: write an SVG plot of latency percentiles and frames a second against sessions.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// A non-loopback host this run may load.
    #[arg(long)]
    allow_host: Option<String>,
    /// API key (or set RELIGHT_TOKEN).
    #[arg(long, env = "RELIGHT_TOKEN")]
    token: Option<String>,
}

/// Runs `relight load`.
pub fn run(args: LoadArgs) -> Result<()> {
    let counts: Vec<usize> = match &args.sweep {
        Some(list) => list
            .split(',')
            .map(|n| {
                n.trim()
                    .parse()
                    .context("--sweep takes comma-separated session counts")
            })
            .collect::<Result<_>>()?,
        None => vec![args.sessions],
    };
    if args.plot.is_some() && args.sweep.is_none() {
        bail!("--plot needs --sweep");
    }
    let runtime = tokio::runtime::Runtime::new()?;
    let mut reports: Vec<Report> = Vec::new();
    for &sessions in &counts {
        let config = Config {
            server: args.server.clone(),
            allow_host: args.allow_host.clone(),
            scene: args.scene.clone(),
            sessions,
            duration_s: args.duration,
            rate_hz: args.rate,
            orbit_every: args.orbit_every,
            ramp_up_s: args.ramp_up,
            scenario: args.scenario,
            size: args.size,
            format: args.format.clone(),
            token: args.token.clone(),
        };
        let report = runtime.block_on(load::run(&config, |p| {
            // The progress line, on standard error, rewritten in place.
            let mut err = std::io::stderr().lock();
            let _ = write!(
                err,
                "\r[{:>5.1}/{:.0} s] {sessions} sessions, {} connected, {} frames ({:.0}/s), {} errors   ",
                p.elapsed_s, p.duration_s, p.connected, p.frames, p.frames_per_s, p.errors
            );
            let _ = err.flush();
        }))?;
        eprintln!();
        let table = report.table();
        if args.json {
            eprint!("{table}");
        } else {
            print!("{table}");
        }
        reports.push(report);
    }
    if args.json {
        let json = if args.sweep.is_some() {
            serde_json::to_string_pretty(&reports)?
        } else {
            serde_json::to_string_pretty(&reports[0])?
        };
        println!("{json}");
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "relight load --scenario {}, {} Hz edits, {}, {}² {}",
            args.scenario.name(),
            args.rate,
            load::report::orbit_mix(args.orbit_every),
            args.size,
            args.format
        );
        std::fs::write(path, load::plot::sweep_svg(&reports, &title))
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
