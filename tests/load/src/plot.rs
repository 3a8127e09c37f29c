//! An SVG plot of a sweep: edit → frame latency percentiles and total frames a second against
//! the number of sessions (log scale), one point per run.

use std::fmt::Write;

use crate::Report;

/// The plot of `reports`, one per session count, as a self-contained SVG document.
pub fn sweep_svg(reports: &[Report], title: &str) -> String {
    let (w, h) = (720.0, 436.0);
    let (left, right, top, bottom) = (70.0, 70.0, 40.0, 66.0);
    let (pw, ph) = (w - left - right, h - top - bottom);
    let sessions: Vec<f64> = reports.iter().map(|r| r.sessions.max(1) as f64).collect();
    let (s_min, s_max) = (
        sessions
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .max(1.0),
        sessions.iter().copied().fold(1.0, f64::max),
    );
    let lx = |s: f64| {
        let span = (s_max / s_min).ln().max(1e-9);
        left + pw * (s / s_min).ln() / span
    };
    let l_max = reports.iter().map(|r| r.latency_ms.p99).fold(1.0, f64::max) * 1.1;
    let f_max = reports
        .iter()
        .map(|r| r.frames.per_second)
        .fold(1.0, f64::max)
        * 1.1;
    let ly = |ms: f64| top + ph * (1.0 - ms / l_max);
    let fy = |fps: f64| top + ph * (1.0 - fps / f_max);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="14">{}</text>"#,
        w / 2.0,
        escape(title)
    );
    let _ = writeln!(
        s,
        r#"<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="black"/>"#
    );
    for k in 0..=4 {
        let v = l_max * k as f64 / 4.0;
        let y = ly(v);
        let _ = writeln!(
            s,
            r##"<line x1="{left}" x2="{}" y1="{y:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{}" y="{:.1}" text-anchor="end">{v:.0}</text>"##,
            left + pw,
            left - 6.0,
            y + 4.0
        );
        let fv = f_max * k as f64 / 4.0;
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{:.1}">{fv:.0}</text>"#,
            left + pw + 6.0,
            fy(fv) + 4.0
        );
    }
    for (r, &n) in reports.iter().zip(&sessions) {
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{n}</text>"#,
            lx(n),
            top + ph + 18.0
        );
        // Where sessions orbit, the run's share of frames that found a new view, under its
        // session count: what a frame costs moves with it.
        if r.orbit_every > 0 && r.frames.total > 0 {
            let _ = writeln!(
                s,
                r##"<text x="{:.1}" y="{}" text-anchor="middle" fill="#666">{:.0}% new views</text>"##,
                lx(n),
                top + ph + 34.0,
                r.frames.new_view_percent()
            );
        }
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">sessions</text>"#,
        left + pw / 2.0,
        h - 10.0
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(18 {}) rotate(-90)" text-anchor="middle">edit → frame latency, ms</text>"#,
        top + ph / 2.0
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate({} {}) rotate(90)" text-anchor="middle">frames a second, total</text>"#,
        w - 16.0,
        top + ph / 2.0
    );
    type Value = fn(&Report) -> f64;
    let series: [(&str, &str, Value, bool); 5] = [
        ("p50", "#1b9e77", |r| r.latency_ms.p50, false),
        ("p95", "#d95f02", |r| r.latency_ms.p95, false),
        ("p99", "#7570b3", |r| r.latency_ms.p99, false),
        ("queueing bound", "#e7298a", |r| r.queueing_bound_ms, false),
        (
            "frames/s (right); under the sessions, the frames that found a new view",
            "#666",
            |r| r.frames.per_second,
            true,
        ),
    ];
    for (i, (name, colour, value, fps)) in series.iter().enumerate() {
        let points: Vec<String> = reports
            .iter()
            .zip(&sessions)
            .map(|(r, &n)| {
                let y = if *fps { fy(value(r)) } else { ly(value(r)) };
                format!("{:.1},{:.1}", lx(n), y)
            })
            .collect();
        let dash = if *fps {
            r#" stroke-dasharray="5 4""#
        } else {
            ""
        };
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2"{dash}/>"#,
            points.join(" ")
        );
        for p in &points {
            let (x, y) = p.split_once(',').unwrap();
            let _ = writeln!(s, r#"<circle cx="{x}" cy="{y}" r="3" fill="{colour}"/>"#);
        }
        let ly0 = top + 14.0 + 16.0 * i as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{}" x2="{}" y1="{ly0}" y2="{ly0}" stroke="{colour}" stroke-width="2"{dash}/><text x="{}" y="{}">{name}</text>"#,
            left + 10.0,
            left + 30.0,
            left + 36.0,
            ly0 + 4.0
        );
    }
    s.push_str("</svg>\n");
    s
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::{config, outcome};
    use crate::session::Behaviour;

    #[test]
    fn a_sweep_plots_five_series_with_a_point_per_run() {
        let reports: Vec<Report> = [1usize, 8, 32]
            .iter()
            .map(|&n| {
                let outcomes = (0..n)
                    .map(|i| {
                        (
                            Behaviour::Steady,
                            outcome(100, &[10 * n as u64, 12 * n as u64 + i as u64], &[]),
                        )
                    })
                    .collect();
                Report::new(&config(n), &[], outcomes, None, &[], 1.0)
            })
            .collect();
        let svg = sweep_svg(&reports, "a <title> & more");
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert!(svg.contains("a &lt;title&gt; &amp; more"));
        assert_eq!(svg.matches("<polyline").count(), 5);
        assert_eq!(svg.matches("<circle").count(), 15);
        for polyline in svg.lines().filter(|l| l.starts_with("<polyline")) {
            let points = polyline.split('"').nth(1).unwrap();
            assert_eq!(points.split(' ').count(), 3, "{polyline}");
        }
        // The config orbits every fifth edit; these sessions found no new view.
        assert_eq!(svg.matches(">0% new views</text>").count(), 3);
    }

    #[test]
    fn each_run_of_an_orbiting_sweep_shows_its_share_of_new_views() {
        let reports: Vec<Report> = [(8usize, 30u64), (32, 95)]
            .iter()
            .map(|&(n, new_views)| {
                let outcomes = (0..n)
                    .map(|_| {
                        let mut o = outcome(100, &[10, 12], &[]);
                        o.new_views = new_views;
                        (Behaviour::Steady, o)
                    })
                    .collect();
                Report::new(&config(n), &[], outcomes, None, &[], 1.0)
            })
            .collect();
        let svg = sweep_svg(&reports, "orbits");
        assert!(svg.contains(">30% new views</text>"), "{svg}");
        assert!(svg.contains(">95% new views</text>"), "{svg}");
        let mut lighting = reports;
        for r in &mut lighting {
            r.orbit_every = 0;
        }
        assert!(!sweep_svg(&lighting, "lighting").contains("new views"));
    }
}
