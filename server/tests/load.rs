//! The load-test harness's smoke run (`relight load` at small scale), against the real server on
//! an ephemeral loopback port: eight steady sessions for a few seconds get every edit into a frame,
//! with no errors, fair shares and bounded latency; the disruptive clients (a flooder, a reader
//! that stops reading) and churn leave the server serving and the others errorless.

mod common;

use std::sync::Arc;

use load::{Config, Scenario};
use relight_server::http::Limits;

fn config(addr: &str, scenario: Scenario, sessions: usize, duration_s: f64) -> Config {
    Config {
        server: format!("http://{addr}"),
        allow_host: None,
        scene: None,
        sessions,
        duration_s,
        rate_hz: 20.0,
        orbit_every: 5,
        ramp_up_s: 0.5,
        scenario,
        size: 128,
        format: "jpeg".into(),
        token: None,
    }
}

/// `relight load --server http://{addr}` with `args`, small frames from the start (no ramp-up, 64²)
/// and the JSON report on standard output, run to its end.
async fn relight_load(addr: &str, args: &[&str]) -> std::process::Output {
    let server = format!("http://{addr}");
    let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_relight"))
            .args(["load", "--server", &server])
            .args(&args)
            .args(["--ramp-up", "0", "--size", "64", "--json"])
            .output()
            .unwrap()
    })
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_smoke_scenarios_run_errorless_fair_and_bounded() {
    let state = common::plane_state(Limits {
        render_workers: 2,
        ..Limits::default()
    });
    let addr = common::spawn(Arc::new(state)).await;

    let steady = load::run(&config(&addr, Scenario::Steady, 8, 3.0), |_| {})
        .await
        .unwrap();
    eprint!("{}", steady.table());
    assert_eq!(steady.errors.total, 0, "{:?}", steady.errors.by_code);
    assert_eq!(steady.edits.unreflected, 0, "every edit reaches a frame");
    assert!(steady.edits.sent > 8 * 40, "{} edits", steady.edits.sent);
    assert!(
        steady.frames.fairness >= 0.9,
        "fairness {}",
        steady.frames.fairness
    );
    // Every session gets frames all along: at 20 edits a second, at least 10 frames a second.
    assert!(steady.frames.per_session_min >= 10.0, "{:?}", steady.frames);
    // Latency stays within a small multiple of what the server's throughput allows.
    let bound = (1.5 * steady.queueing_bound_ms).max(250.0);
    assert!(
        steady.latency_ms.p99 <= bound,
        "p99 {} ms over {bound} ms",
        steady.latency_ms.p99
    );
    assert!(steady.server_usage.samples >= 2 && steady.server_usage.resident_bytes_max > 0.0);
    // Every fifth edit orbits: the frames that found a new view are at most the orbits sent (one
    // each at most, fewer where frames merged them), and some.
    let orbits = steady.edits.sent / 5 + 8;
    assert!(
        steady.frames.new_views > 0 && steady.frames.new_views <= orbits,
        "{} new views of {} frames, at most {orbits} orbits",
        steady.frames.new_views,
        steady.frames.total
    );

    for scenario in [Scenario::Burst, Scenario::SlowReader, Scenario::Churn] {
        let r = load::run(&config(&addr, scenario, 4, 2.0), |_| {})
            .await
            .unwrap();
        eprint!("{}", r.table());
        assert_eq!(r.errors.total, 0, "{scenario:?}: {:?}", r.errors.by_code);
        assert!(
            r.frames.per_session_min > 0.0,
            "{scenario:?}: {:?}",
            r.frames
        );
    }
    // The command line: the JSON report on standard output, the table on standard error.
    let out = relight_load(&addr, &["--sessions", "2", "--duration", "1"]).await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (json["scenario"].as_str(), json["sessions"].as_u64()),
        (Some("steady"), Some(2))
    );
    for key in ["p50", "p95", "p99", "max"] {
        assert!(
            json["latency_ms"][key].as_f64().is_some_and(|v| v > 0.0),
            "{key}: {json}"
        );
    }
    assert_eq!(json["errors"]["total"], 0, "{json}");
    assert!(json["frames"]["new_views"].is_u64(), "{json}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("edit → frame"));

    // The capacity search, up to two sessions: one run, then two if one met the target.
    let out = relight_load(
        &addr,
        &[
            "--capacity",
            "--capacity-most",
            "2",
            "--capacity-p99-ms",
            "1000",
            "--rate",
            "20",
            "--duration",
            "3",
        ],
    )
    .await;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let runs: Vec<u64> = (json["runs"].as_array().unwrap().iter())
        .map(|r| r["sessions"].as_u64().unwrap())
        .collect();
    let capacity = json["capacity"].as_u64().unwrap();
    assert_eq!(
        (runs.as_slice(), json["at_most"].as_bool()),
        match capacity {
            0 => (&[1][..], Some(false)),
            1 => (&[1, 2][..], Some(false)),
            _ => (&[1, 2][..], Some(true)),
        },
        "{json}"
    );
    // Two light sessions at 64² get their 20 frames a second (less 3%) on any machine the tests
    // run on: a small part of what the eight sessions at 128² above take.
    assert_eq!(capacity, 2, "{stderr}");
    assert!(
        stderr.contains("capacity: 2 or more steady sessions"),
        "{stderr}"
    );
    // Only steady sessions are searched.
    let out = relight_load(&addr, &["--capacity", "--scenario", "burst"]).await;
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--capacity measures steady sessions"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Every session has gone, the slow reader's included.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    while common::metric(&addr, "relight_sessions").await != 0 {
        assert!(
            std::time::Instant::now() < deadline,
            "sessions still open 5 s later"
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}

#[test]
fn a_target_outside_loopback_is_refused_unless_named() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_relight"))
        .args([
            "load",
            "--server",
            "http://10.20.30.40:8080",
            "--duration",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("10.20.30.40 is not a loopback address")
            && stderr.contains("--allow-host 10.20.30.40"),
        "{stderr}"
    );
}

/// The server restarted under load: every session notices, reconnects with backoff, sends its
/// state again and gets frames from the new server.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_reconnect_and_resume_when_the_server_restarts() {
    let limits = Limits {
        render_workers: 2,
        ..Limits::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let first = tokio::spawn(relight_server::http::serve(
        listener,
        Arc::new(common::plane_state(limits)),
        async {
            let _ = stopped.await;
        },
    ));
    let cfg = config(&addr.to_string(), Scenario::Steady, 4, 4.0);
    let harness = tokio::spawn(async move { load::run(&cfg, |_| {}).await });
    tokio::time::sleep(std::time::Duration::from_millis(1800)).await;
    stop.send(()).unwrap();
    first.await.unwrap().unwrap();
    // Down for a moment, then a new server on the same address.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let listener = tokio::net::TcpListener::bind(addr).await.unwrap();
    tokio::spawn(relight_server::http::serve(
        listener,
        Arc::new(common::plane_state(limits)),
        std::future::pending(),
    ));
    let report = harness.await.unwrap().unwrap();
    eprint!("{}", report.table());
    let steady = &report.groups["steady"];
    // Each session connected again once (after a refused try or two while the server was down).
    assert_eq!(steady.connections, 8, "{steady:?}");
    assert!(steady.reconnects >= 4, "{steady:?}");
    // Only the restart's own errors: sessions closed by the shutdown, an edit written to a
    // connection the shutdown had just closed (on a loaded machine the write can come first),
    // connects refused while down.
    for code in report.errors.by_code.keys() {
        assert!(
            matches!(
                code.as_str(),
                "connection_closed" | "send_failed" | "connect_failed"
            ),
            "{:?}",
            report.errors.by_code
        );
    }
    // Frames came at the full rate on both sides of the restart: 20 edits a second for about 3.7 s
    // of the 4.5 s run.
    assert!(report.frames.per_session_min >= 14.0, "{:?}", report.frames);
}
