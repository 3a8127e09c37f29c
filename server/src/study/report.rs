//! The study's report: README.md with its tables, the plots' links and the crops (PNG), and every
//! measured number in results.csv.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use protocol::api::{ImageFormat, ToneCurve};
use protocol::sh::{terms, MAX_ORDER};
use relight_server::raster::Frame;
use relight_server::tonemap::{exposure_scale, Display};

use super::environments::SHARP;
use super::plot::{self, Metric};
use super::{Basis, CropCase, Curve, SetResult, Study, EQUAL_TERMS};

/// Haar term counts the tables compare SH against.
const TABLE_TERMS: [usize; 3] = [4, 16, 100];
/// Multiples of Haar's terms SH is shown at.
const MULTIPLES: [usize; 4] = [1, 2, 10, 100];

/// Writes the report into `dir`.
pub fn write(dir: &Path, study: &Study) -> Result<()> {
    let crops = dir.join("crops");
    std::fs::create_dir_all(&crops).with_context(|| format!("creating {}", crops.display()))?;
    let mut md = String::new();
    header(&mut md, study);
    environments(&mut md, study);
    summary(&mut md, study);
    for set in &study.sets {
        set_section(&mut md, study, set, &crops)?;
    }
    equal_error(&mut md, study);
    std::fs::write(dir.join("README.md"), md)
        .with_context(|| format!("writing {}", dir.join("README.md").display()))?;
    std::fs::write(dir.join("results.csv"), csv(study))
        .with_context(|| format!("writing {}", dir.join("results.csv").display()))?;
    Ok(())
}

/// `git` output in the current directory, trimmed, if it runs.
fn git(args: &[&str]) -> Option<String> {
    let out = std::process::Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Today's date (UTC) as YYYY-MM-DD.
fn today() -> String {
    let days = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() / 86_400)
        .unwrap_or(0) as i64;
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!("{y:04}-{m:02}-{d:02}")
}

fn header(md: &mut String, study: &Study) {
    let commit = git(&["rev-parse", "--short", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty = git(&[
        "status",
        "--porcelain",
        "--untracked-files=no",
        "--",
        ":!docs/study",
    ])
    .is_some_and(|s| !s.is_empty());
    let n = study.layout.resolution();
    let _ = writeln!(
        md,
        "# Haar wavelets against spherical harmonics on `{}`\n",
        study.scene_name
    );
    let _ = writeln!(
        md,
        "Written by `relight study` on {} at commit {commit}{}. Regenerate with \
         `cargo run --release -p relight-server -- study{}` (about two minutes on two cores); \
         every number below is also in [results.csv](results.csv).\n",
        today(),
        if dirty {
            " with uncommitted changes"
        } else {
            ""
        },
        study
            .scene_arg
            .as_ref()
            .map_or(String::new(), |p| format!(" {}", p.display()))
    );
    let _ = writeln!(md, "## What is measured\n");
    let _ = writeln!(
        md,
        "- **Transport.** Each receiver's row `T_t = ∫_texel f V cos dω` on the 6×{n}² cubemap \
         ({} texels), shadowed, direct light only, {} jittered direction(s) per receiver and \
         texel, untruncated f32. Both bases see the same rows, so the bake's noise is common to \
         every curve and the errors below are the lighting's approximation alone.",
        study.layout.texel_count(),
        study.samples
    );
    let _ = writeln!(
        md,
        "- **Reference.** The texel sum `Σ_t T_t L_t` in f64 with the environment's texel radiance \
         (area-correct projection, as served)."
    );
    let _ = writeln!(
        md,
        "- **Haar.** The orthonormal cubemap Haar transform of the lighting, cut to its `n` \
         largest coefficients under plain (magnitude), area or transport weighting (Ng 2003; \
         transport weights: the mean absolute transport coefficient of each index over the \
         set's receivers), relit against the receivers' full Haar rows."
    );
    let _ = writeln!(
        md,
        "- **SH.** Real SH to order 30 of the same texels (texel means of each function) for \
         the lighting and the rows; order `L` keeps `(L+1)²` terms (1 to 961)."
    );
    let _ = writeln!(
        md,
        "- **Errors.** Relative L2 of the receivers' RGB radiance, and relative gradient (H1) \
         error `‖∇(a−b)‖/‖∇b‖`, the differences taken across mesh edges (vertices) or between \
         fully covered pixels side by side: the H1 error weighs shadow edges and highlights, \
         where a low-pass basis blurs and rings.\n"
    );
    let _ = writeln!(
        md,
        "| receiver set | receivers | bake (s) | Haar and SH rows (s) |"
    );
    let _ = writeln!(md, "|---|---|---|---|");
    for set in &study.sets {
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} | {:.1} |",
            set.title, set.receivers, set.seconds.0, set.seconds.1
        );
    }
    let _ = writeln!(md);
}

fn environments(md: &mut String, study: &Study) {
    let _ = writeln!(md, "## Environments\n");
    let _ = writeln!(
        md,
        "An environment is *sharp* when half its power comes from less than {}% of the sphere \
         (texels brightest first).\n",
        SHARP * 100.0
    );
    let _ = writeln!(md, "| environment | source | half its power on | class |");
    let _ = writeln!(md, "|---|---|---|---|");
    for e in &study.environments {
        let _ = writeln!(
            md,
            "| {} | {} | {:.3}% of the sphere | {} |",
            e.name,
            e.source,
            e.half_power * 100.0,
            if e.half_power < SHARP {
                "sharp"
            } else {
                "broad"
            }
        );
    }
    let _ = writeln!(md);
}

/// The SH order whose term count is nearest `n`, if within 25% of order 30's.
fn sh_order_near(n: usize) -> Option<u32> {
    (n as f64 <= terms(MAX_ORDER) as f64 * 1.25).then(|| {
        (0..=MAX_ORDER)
            .min_by_key(|&l| (terms(l) as i64 - n as i64).unsigned_abs())
            .expect("orders")
    })
}

/// The geometric mean of `v`, if any.
fn geomean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| (v.iter().map(|x| x.ln()).sum::<f64>() / v.len() as f64).exp())
}

fn summary(md: &mut String, study: &Study) {
    let _ = writeln!(md, "## Summary\n");
    let _ = writeln!(
        md,
        "SH's error over Haar's (transport weighting), geometric means over the sharp and the \
         broad environments: above 1, Haar is the more accurate. \"Equal terms\" compares both \
         at 16 and at 100 terms (SH orders 3 and 9); \"SH at ~10×\" gives SH 169 and 961 terms \
         (orders 12 and 30) against Haar's 16 and 100.\n"
    );
    let _ = writeln!(
        md,
        "| receiver set | lighting | L2, 16 terms | L2, 100 | H1, 16 | H1, 100 | L2, SH at ~10× (16, 100) | H1, SH at ~10× (16, 100) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    for set in &study.sets {
        for sharp in [true, false] {
            let envs: Vec<usize> = (0..study.environments.len())
                .filter(|&e| (study.environments[e].half_power < SHARP) == sharp)
                .collect();
            if envs.is_empty() {
                continue;
            }
            let ratio = |n: usize, sh_terms: usize, h1: bool| -> String {
                let v: Vec<f64> = envs
                    .iter()
                    .filter_map(|&e| {
                        let haar = set.curves[e][2].at(n)?;
                        let sh = set.curves[e][3].at(sh_terms)?;
                        Some(if h1 { sh.1 / haar.1 } else { sh.0 / haar.0 })
                    })
                    .collect();
                geomean(&v).map_or("—".into(), |g| format!("{g:.2}"))
            };
            let _ = writeln!(
                md,
                "| {} | {} ({}) | {} | {} | {} | {} | {} · {} | {} · {} |",
                set.title,
                if sharp { "sharp" } else { "broad" },
                envs.len(),
                ratio(16, 16, false),
                ratio(100, 100, false),
                ratio(16, 16, true),
                ratio(100, 100, true),
                ratio(16, 169, false),
                ratio(100, 961, false),
                ratio(16, 169, true),
                ratio(100, 961, true),
            );
        }
    }
    let _ = writeln!(md);
}

fn cell(curve: &Curve, n: usize) -> String {
    curve
        .at(n)
        .map_or("—".into(), |(l2, h1)| format!("{l2:.4} / {h1:.4}"))
}

fn set_section(md: &mut String, study: &Study, set: &SetResult, crops: &Path) -> Result<()> {
    let _ = writeln!(md, "## {}\n", capitalized(&set.title));
    for metric in Metric::ALL {
        let _ = writeln!(
            md,
            "![{}: {}]({})\n",
            set.title,
            metric.label(),
            plot::file_name(set, metric)
        );
    }
    let _ = writeln!(
        md,
        "Relative L2 / H1 error. SH at `k·n` terms is the order whose term count is nearest \
         (its terms in parentheses); \"SH to match\" is the fewest SH terms with an L2 error at \
         most Haar's (transport weighting) at `n`.\n"
    );
    let _ = writeln!(
        md,
        "| environment | n | Haar, magnitude | Haar, area | Haar, transport | SH, n | SH, 2n | SH, 10n | SH, 100n | SH to match |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for (e, env) in study.environments.iter().enumerate() {
        let curves = &set.curves[e];
        for n in TABLE_TERMS {
            let mut row = format!("| {} | {n} ", env.name);
            for c in &curves[..3] {
                let _ = write!(row, "| {} ", cell(c, n));
            }
            for k in MULTIPLES {
                match sh_order_near(k * n) {
                    Some(l) => {
                        let _ = write!(row, "| {} ({}) ", cell(&curves[3], terms(l)), terms(l));
                    }
                    None => row.push_str("| — "),
                }
            }
            let haar = curves[2].at(n).map(|v| v.0);
            let matched = haar
                .and_then(|h| curves[3].l2.iter().position(|&v| v <= h))
                .map_or(format!("> {}", terms(MAX_ORDER)), |l| {
                    terms(l as u32).to_string()
                });
            let _ = writeln!(md, "{row}| {matched} |");
        }
    }
    let _ = writeln!(md);
    if !set.crops.is_empty() {
        let _ = writeln!(
            md,
            "Crops at equal terms (tone-mapped alike per row; zoomed, nearest pixel):\n"
        );
        let _ = writeln!(
            md,
            "| environment | reference | Haar, {EQUAL_TERMS} terms (transport) | SH, {EQUAL_TERMS} terms (order 9) | SH, 961 terms (order 30) |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|");
        for case in &set.crops {
            let files = write_crops(crops, study, set, case)?;
            let _ = write!(
                md,
                "| {} ({}) ",
                study.environments[case.env].name,
                if case.highlight {
                    "highlight"
                } else {
                    "shadow edge"
                }
            );
            for f in files {
                let _ = write!(md, "| ![](crops/{f}) ");
            }
            let _ = writeln!(md, "|");
        }
        let _ = writeln!(md);
    }
    Ok(())
}

fn capitalized(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// The crop's square window `(x, y, size)` in `frame`: around the brightest fully covered pixel
/// (a highlight), or where the luminance gradient over fully covered pixels is largest (a shadow
/// edge), on a quarter-window grid.
pub fn window(frame: &Frame, highlight: bool) -> (u32, u32, u32) {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let size = (w.min(h) / 4).max(4);
    let full = |i: usize| frame.alpha[i] >= 0.999;
    let lum: Vec<f32> = frame.rgb.iter().map(|&c| luminance(c)).collect();
    let clamp = |c: usize, extent: usize| c.saturating_sub(size / 2).min(extent - size);
    if highlight {
        let best = (0..w * h)
            .filter(|&i| full(i))
            .max_by(|&a, &b| lum[a].total_cmp(&lum[b]))
            .unwrap_or(0);
        return (
            clamp(best % w, w) as u32,
            clamp(best / w, h) as u32,
            size as u32,
        );
    }
    let mut gradient = vec![0f32; w * h];
    for y in 0..h - 1 {
        for x in 0..w - 1 {
            let i = y * w + x;
            if full(i) && full(i + 1) && full(i + w) {
                gradient[i] = (lum[i + 1] - lum[i]).abs() + (lum[i + w] - lum[i]).abs();
            }
        }
    }
    let step = (size / 4).max(1);
    let mut best = (0, 0, -1f32);
    for y in (0..=h - size).step_by(step) {
        for x in (0..=w - size).step_by(step) {
            let s: f32 = (y..y + size)
                .map(|r| gradient[r * w + x..r * w + x + size].iter().sum::<f32>())
                .sum();
            if s > best.2 {
                best = (x, y, s);
            }
        }
    }
    (best.0 as u32, best.1 as u32, size as u32)
}

/// The window of `frame`, `zoom` times larger, nearest pixel.
fn cropped(frame: &Frame, (x0, y0, size): (u32, u32, u32), zoom: u32) -> Frame {
    let out = size * zoom;
    let mut rgb = Vec::with_capacity((out * out) as usize);
    let mut alpha = Vec::with_capacity((out * out) as usize);
    for y in 0..out {
        for x in 0..out {
            let i = ((y0 + y / zoom) * frame.width + x0 + x / zoom) as usize;
            rgb.push(frame.rgb[i]);
            alpha.push(frame.alpha[i]);
        }
    }
    Frame {
        width: out,
        height: out,
        rgb,
        alpha,
    }
}

/// Writes a crop case's four PNGs; returns their file names.
fn write_crops(dir: &Path, study: &Study, set: &SetResult, case: &CropCase) -> Result<Vec<String>> {
    let reference = &case.frames[0];
    let window = window(reference, case.highlight);
    let zoom = (192 / window.2).max(1);
    let display = Display {
        curve: ToneCurve::Filmic,
        scale: exposure_scale(reference, true, 0.0),
    };
    let names = ["reference", "haar-100", "sh-100", "sh-961"];
    let env = &study.environments[case.env].name;
    let mut files = Vec::new();
    for (frame, name) in case.frames.iter().zip(names) {
        let file = format!("{}-{env}-{name}.png", set.slug);
        let bytes = relight_server::encode::encode(
            &cropped(frame, window, zoom),
            ImageFormat::Png,
            100,
            display,
            false,
        )?;
        std::fs::write(dir.join(&file), bytes)
            .with_context(|| format!("writing {}", dir.join(&file).display()))?;
        files.push(file);
    }
    Ok(files)
}

fn equal_error(md: &mut String, study: &Study) {
    let Some(set) = study.sets.iter().find(|s| !s.equal_error.is_empty()) else {
        return;
    };
    let _ = writeln!(md, "## Bytes and time at equal error ({})\n", set.title);
    let _ = writeln!(
        md,
        "Haar: a served file (its rows truncated as the first column says, 16-bit values) at \
         {EQUAL_TERMS} transport-weighted terms; its L2 error on the untruncated rows, then on the \
         served file. SH: the lowest order whose L2 error is at most the served file's, f32. CPU \
         frame time of the served kernels (evaluation only, best of 7, every core of the machine \
         that wrote this report).\n"
    );
    let _ = writeln!(
        md,
        "| Haar rows | environment | Haar L2 (rows / served) | Haar B/receiver | Haar ms | SH order (terms) | SH L2 | SH B/receiver | SH ms |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    for q in &set.equal_error {
        let env = &study.environments[q.env].name;
        let sh = match q.sh {
            Some((order, l2, bytes, ms)) => format!(
                "{order} ({}) | {l2:.4} | {bytes:.0} | {ms:.2}",
                terms(order)
            ),
            None => "not reached at 961 terms | — | — | —".into(),
        };
        let _ = writeln!(
            md,
            "| {} | {env} | {:.4} / {:.4} | {:.0} | {:.2} | {sh} |",
            truncation_name(q.truncation),
            q.haar_l2.0,
            q.haar_l2.1,
            q.haar_cost.0,
            q.haar_cost.1
        );
    }
    let _ = writeln!(md);
}

fn truncation_name(t: scenes::transport::Truncation) -> String {
    use scenes::transport::Truncation;
    match t {
        Truncation::None => "all".into(),
        Truncation::Threshold(x) => format!("\\|T\\| > {x:e}"),
        Truncation::TopK(k) => format!("largest {k}"),
    }
}

fn csv(study: &Study) -> String {
    let mut out = String::from("set,environment,basis,terms,relative_l2,relative_h1\n");
    for set in &study.sets {
        for (e, curves) in set.curves.iter().enumerate() {
            for c in curves {
                let basis = match c.basis {
                    Basis::Haar(w) => format!("haar-{}", w.name()),
                    Basis::Sh => "sh".into(),
                };
                for k in 0..c.terms.len() {
                    let _ = writeln!(
                        out,
                        "{},{},{basis},{},{:.6e},{:.6e}",
                        set.slug, study.environments[e].name, c.terms[k], c.l2[k], c.h1[k]
                    );
                }
            }
        }
    }
    out
}
