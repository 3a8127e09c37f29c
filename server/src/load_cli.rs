//! `relight load`: the load-test harness's command line (the harness is the `relight-load` crate,
//! `tests/load`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use load::capacity::{CapacityReport, CapacitySearch, CapacityTarget};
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
    /// With --sweep or --capacity: write an SVG plot of latency percentiles and frames a second
    /// against sessions.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Find the capacity instead of running --sessions: the most steady sessions that each get
    /// their edit rate (within 3%) at a p99 within --capacity-p99-ms, with no error, by runs at
    /// 1, 2, 4, ... sessions and then by bisection. The JSON is then the capacity and every run.
    #[arg(long, conflicts_with = "sweep")]
    capacity: bool,
    /// With --capacity: the p99 edit → frame latency a run may have, ms.
    #[arg(long, default_value_t = 50.0)]
    capacity_p99_ms: f64,
    /// With --capacity: the most sessions tried.
    #[arg(long, default_value_t = 256)]
    capacity_most: usize,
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
    if args.plot.is_some() && args.sweep.is_none() && !args.capacity {
        bail!("--plot needs --sweep or --capacity");
    }
    if args.capacity && args.scenario != Scenario::Steady {
        bail!("--capacity measures steady sessions: leave --scenario out or make it steady");
    }
    let runtime = tokio::runtime::Runtime::new()?;
    let mut reports: Vec<Report> = Vec::new();
    let target = CapacityTarget::new(args.rate, args.capacity_p99_ms);
    let mut search = CapacitySearch::new(args.capacity_most);
    let mut counts = counts.into_iter();
    loop {
        let next = match args.capacity {
            true => search.next(),
            false => counts.next(),
        };
        let Some(sessions) = next else { break };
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
        let mut table = report.table();
        if args.capacity {
            let met = target.met_by(&report);
            search.record(sessions, met);
            table.push_str(&format!(
                "  capacity      {sessions} sessions {} the target: at least {:.1} frames a second each, p99 at most {:.1} ms, no error\n",
                if met { "meet" } else { "miss" },
                target.frames_per_session,
                target.p99_ms
            ));
        }
        if args.json {
            eprint!("{table}");
        } else {
            print!("{table}");
        }
        reports.push(report);
    }
    if args.capacity {
        let line = format!(
            "capacity: {}{} steady sessions get {} Hz each within p99 {} ms ({}, {}² {})",
            search.capacity(),
            if search.reached_most() {
                " or more"
            } else {
                ""
            },
            args.rate,
            args.capacity_p99_ms,
            load::report::orbit_mix(args.orbit_every),
            args.size,
            args.format
        );
        match args.json {
            true => eprintln!("{line}"),
            false => println!("{line}"),
        }
    }
    if args.json {
        let json = if args.capacity {
            serde_json::to_string_pretty(&CapacityReport {
                capacity: search.capacity(),
                at_most: search.reached_most(),
                target,
                runs: reports.clone(),
            })?
        } else if args.sweep.is_some() {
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
        // A capacity search's runs in order of sessions, as a sweep's.
        let mut runs = reports.clone();
        runs.sort_by_key(|r| r.sessions);
        std::fs::write(path, load::plot::sweep_svg(&runs, &title))
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
