//! The `relight` binary end to end: bake, render, light, and its errors on bad input.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn relight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_relight"))
        .args(args)
        .env("RUST_LOG", "error")
        .output()
        .expect("run relight")
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `relight bake` of `scene` at 8² per face, one ray per texel, with `extra` arguments, into
/// `out`; returns its standard output.
fn bake_small(scene: &Path, out: &Path, extra: &[&str]) -> String {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (scene, out) = (s(scene), s(out));
    let mut args = vec![
        "bake",
        "--scene",
        &scene,
        "--resolution",
        "8",
        "--samples",
        "1",
        "--out",
        &out,
    ];
    args.extend_from_slice(extra);
    let o = relight(&args);
    assert!(o.status.success(), "bake failed: {}", stderr(&o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The plane scene written to `dir/scene.toml` and baked small into `transport` (parent
/// directories made); returns the manifest's path.
fn baked_plane(dir: &Path, transport: &Path) -> PathBuf {
    std::fs::create_dir_all(transport.parent().unwrap()).unwrap();
    let scene = dir.join("scene.toml");
    std::fs::write(&scene, SCENE).unwrap();
    bake_small(&scene, transport, &[]);
    scene
}

/// `relight serve` of `scenes` on an ephemeral loopback port with `--backend backend` (and `extra`
/// arguments), without API keys; returns the child and the first line it printed (the address
/// and backend).
fn serve(
    scenes: &Path,
    backend: &str,
    extra: &[&str],
    stderr: std::process::Stdio,
) -> (std::process::Child, String) {
    use std::io::BufRead;
    let mut server = Command::new(env!("CARGO_BIN_EXE_relight"))
        .args(["serve", "--scenes", scenes.to_str().unwrap()])
        .args(["--addr", "127.0.0.1:0", "--backend", backend])
        .args(extra)
        .env("RUST_LOG", "error")
        .env_remove("RELIGHT_API_KEYS")
        .stdout(std::process::Stdio::piped())
        .stderr(stderr)
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(server.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    (server, line)
}

/// `relight render` of `transport` (baked from `scene`) under `env` with `terms` lighting terms,
/// and `extra` arguments (outputs, options).
fn render_with(transport: &Path, scene: &Path, env: &Path, terms: usize, extra: &[&str]) -> Output {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let terms = terms.to_string();
    let mut args = vec![
        "render".to_string(),
        "--transport".into(),
        s(transport),
        "--scene".into(),
        s(scene),
        "--env".into(),
        s(env),
        "--terms".into(),
        terms,
    ];
    args.extend(extra.iter().map(|a| a.to_string()));
    relight(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// `GET {url}/metrics` with a bare HTTP/1.1 request (the server is on loopback, without keys).
fn metrics_text(url: &str) -> String {
    use std::io::{Read, Write};
    let addr = url.trim_start_matches("http://").trim_end_matches('/');
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    write!(
        stream,
        "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    assert!(response.starts_with("HTTP/1.1 200"), "{response}");
    response
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

use common::PLANE_SCENE as SCENE;

#[test]
fn bake_render_and_refuse_bad_input() {
    let dir = std::env::temp_dir().join(format!("relight-cli-{}", std::process::id()));
    let transport = dir.join("plane.rlt");
    let scene = baked_plane(&dir, &transport);
    let env = repo().join("scenes/assets/envs/city.exr");
    let s = |p: &Path| p.to_str().unwrap().to_string();

    let png = dir.join("f.png");
    let exr = dir.join("f.exr");
    let o = render_with(
        &transport,
        &scene,
        &env,
        50,
        &["--out", &s(&png), "--exr", &s(&exr)],
    );
    assert!(o.status.success(), "render failed: {}", stderr(&o));
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (64, 48));
    let frame = relight_server::encode::read_exr(&exr).unwrap();
    // The plane fills the image centre and is lit.
    assert!(frame.rgb[24 * 64 + 32]
        .iter()
        .all(|&v| v > 0.0 && v.is_finite()));

    let o = relight(&[
        "light",
        "--env",
        &s(&env),
        "--resolution",
        "16",
        "--terms",
        "10,100",
    ]);
    assert!(o.status.success(), "light failed: {}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("power ratio") && out.lines().count() >= 4,
        "{out}"
    );

    // A truncated transport file: refused with its own message, non-zero exit.
    let bytes = std::fs::read(&transport).unwrap();
    let cut = dir.join("cut.rlt");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = relight(&[
        "render",
        "--transport",
        &s(&cut),
        "--env",
        &s(&env),
        "--out",
        &s(&png),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("truncated"),
        "{}",
        stderr(&o)
    );
    // An unknown environment name.
    let o = relight(&[
        "render",
        "--transport",
        &s(&transport),
        "--scene",
        &s(&scene),
        "--env",
        "nowhere",
        "--out",
        &s(&png),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("neither a file nor a name"),
        "{}",
        stderr(&o)
    );
    // Lighting terms for another basis are impossible from the CLI; a bad weighting is caught by clap.
    let o = relight(&[
        "render",
        "--transport",
        &s(&transport),
        "--env",
        &s(&env),
        "--weighting",
        "loudest",
        "--out",
        &s(&png),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("unknown weighting"),
        "{}",
        stderr(&o)
    );
    // A manifest whose geometry changed since the bake.
    std::fs::write(&scene, SCENE.replace("0.6, 0.5, 0.4", "0.6, 0.5, 0.3")).unwrap();
    let o = relight(&[
        "render",
        "--transport",
        &s(&transport),
        "--scene",
        &s(&scene),
        "--env",
        &s(&env),
        "--out",
        &s(&png),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("rebake"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `relight serve` and `relight client render` end to end, and the same frame through `relight render`.
#[test]
fn studio_client_renders_through_the_server_like_the_cli() {
    let dir = std::env::temp_dir().join(format!("relight-client-{}", std::process::id()));
    let scenes_dir = dir.join("scenes");
    let transport = scenes_dir.join("plane.rlt");
    baked_plane(&dir, &transport);
    let s = |p: &Path| p.to_str().unwrap().to_string();

    // Byte-identical pixels need the same evaluator on both sides, also on GPU machines.
    let (mut server, line) = serve(&scenes_dir, "cpu", &[], std::process::Stdio::inherit());
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();

    // The binary names the commit it was built from: what a load run tells builds apart by.
    let commit = Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .current_dir(repo())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or("unknown".to_string(), |o| {
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        });
    let metrics = metrics_text(&url);
    let build = format!(
        "relight_build_info{{version=\"{}\",commit=\"{}\"}} 1",
        env!("CARGO_PKG_VERSION"),
        std::env::var("RELIGHT_COMMIT").unwrap_or(commit)
    );
    assert!(
        metrics.lines().any(|l| l == build),
        "{build} not in {metrics}"
    );

    let env = repo().join("scenes/assets/envs/sunset.exr");
    let out = dir.join("out");
    let o = relight(&[
        "client",
        "render",
        "--server",
        &url,
        "--scene",
        "plane",
        "--env",
        &s(&env),
        "--rotations",
        "0,90",
        "--terms",
        "40",
        "--out",
        &s(&out),
    ]);
    let failed = relight(&[
        "client",
        "render",
        "--server",
        &url,
        "--scene",
        "nope",
        "--env",
        "sunset",
        "--attempts",
        "2",
        "--out",
        &s(&out),
    ]);
    server.kill().unwrap();
    let _ = server.wait();
    assert!(o.status.success(), "client failed: {}", stderr(&o));
    let via_server = std::fs::read(out.join("plane_rot0.png")).unwrap();
    assert!(out.join("plane_rot90.png").exists());
    // A permanent error fails at once, with the server's code, and a non-zero exit.
    assert!(
        !failed.status.success() && stderr(&failed).contains("unknown_scene"),
        "{}",
        stderr(&failed)
    );

    let local = dir.join("local.png");
    let o = relight(&[
        "render",
        "--transport",
        &s(&transport),
        "--env",
        &s(&env),
        "--terms",
        "40",
        "--out",
        &s(&local),
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "render failed: {}", stderr(&o));
    assert_eq!(
        via_server,
        std::fs::read(&local).unwrap(),
        "the server and the CLI give the same pixels"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `relight serve --backend`: which evaluator the server reports on its first line, per flag.
#[test]
fn the_backend_flag_picks_the_evaluator() {
    let dir = std::env::temp_dir().join(format!("relight-backend-{}", std::process::id()));
    let scenes_dir = dir.join("scenes");
    baked_plane(&dir, &scenes_dir.join("plane.rlt"));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let any = relight_server::gpu::GpuContext::new(true, 1 << 30).is_ok();
    let hardware = relight_server::gpu::GpuContext::new(false, 1 << 30).is_ok();
    if !any && std::env::var_os("RELIGHT_REQUIRE_GPU").is_some() {
        panic!("no Vulkan adapter: install mesa-vulkan-drivers");
    }
    let first_line = |backend: &str| {
        let (mut server, line) = serve(&scenes_dir, backend, &[], std::process::Stdio::piped());
        let _ = server.kill();
        let out = server.wait_with_output().unwrap();
        (line, String::from_utf8_lossy(&out.stderr).to_string())
    };
    let fastest = relight_server::evaluate::InstructionSet::fastest();
    let (cpu, _) = first_line("cpu");
    assert!(
        cpu.contains(&format!("(CPU backend, {fastest} kernel;")),
        "{cpu}"
    );
    let (auto, _) = first_line("auto");
    assert_eq!(auto.contains("(GPU backend: "), hardware, "{auto}");
    let (gpu, err) = first_line("gpu");
    if any {
        assert!(gpu.contains("(GPU backend: "), "{gpu}");
    } else {
        assert!(err.contains("no GPU adapter"), "{err}");
    }
    let (line, err) = first_line("quantum");
    assert!(line.is_empty() && err.contains("unknown backend"), "{err}");

    // `relight render --backend gpu` renders the same frame as the CPU (GPU rasterizer tolerance:
    // edge pixels may differ; here 99% of pixels within one 8-bit code).
    if any {
        let env = repo().join("scenes/assets/envs/sunset.exr");
        let render = |backend: &str| {
            let png = dir.join(format!("{backend}.png"));
            let o = relight(&[
                "render",
                "--transport",
                &s(&scenes_dir.join("plane.rlt")),
                "--env",
                &s(&env),
                "--terms",
                "60",
                "--size",
                "96x72",
                "--out",
                &s(&png),
                "--backend",
                backend,
            ]);
            assert!(
                o.status.success(),
                "render --backend {backend}: {}",
                stderr(&o)
            );
            (image::open(&png).unwrap().to_rgb8().into_raw(), stderr(&o))
        };
        let (gpu, note) = render("gpu");
        assert!(note.contains("backend: gpu"), "{note}");
        let (cpu, _) = render("cpu");
        let close = common::pixels_within_one_code(&gpu, &cpu);
        assert!(
            close * 100 >= 99 * (cpu.len() / 3),
            "{close} of {} pixels",
            cpu.len() / 3
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_cpu_kernel_flag_picks_the_instruction_set() {
    let dir = std::env::temp_dir().join(format!("relight-kernel-{}", std::process::id()));
    let transport = dir.join("plane.rlt");
    let scene = baked_plane(&dir, &transport);
    let env = repo().join("scenes/assets/envs/sunset.exr");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let render = |kernel: &str| {
        let exr = dir.join(format!("{kernel}.exr"));
        let o = render_with(
            &transport,
            &scene,
            &env,
            80,
            &["--exr", &s(&exr), "--cpu-kernel", kernel],
        );
        (o.status.success(), stderr(&o), exr)
    };
    // Every kernel this CPU has renders the same linear frame, to f32 rounding.
    let (ok, err, auto) = render("auto");
    assert!(ok, "{err}");
    let reference = relight_server::encode::read_exr(&auto).unwrap();
    for isa in relight_server::evaluate::InstructionSet::ALL {
        let (ok, err, exr) = render(&isa.to_string());
        if !isa.is_supported() {
            assert!(!ok && err.contains("cannot run the"), "{isa}: {err}");
            continue;
        }
        assert!(ok, "{isa}: {err}");
        let frame = relight_server::encode::read_exr(&exr).unwrap();
        let err = relight_server::reference::relative_l2(&frame.rgb, &reference.rgb);
        assert!(err < 1e-5, "{isa}: relative L2 {err}");
    }
    let (ok, err, _) = render("sse9");
    assert!(!ok && err.contains("unknown CPU kernel"), "{err}");
    // The server says which kernel it relights with.
    let scenes_dir = dir.join("scenes");
    std::fs::create_dir_all(&scenes_dir).unwrap();
    std::fs::copy(&transport, scenes_dir.join("plane.rlt")).unwrap();
    let (mut server, line) = serve(
        &scenes_dir,
        "cpu",
        &["--cpu-kernel", "portable"],
        std::process::Stdio::null(),
    );
    let _ = server.kill();
    let _ = server.wait();
    assert!(line.contains("(CPU backend, portable kernel;"), "{line}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bake_with_coloured_bounces_takes_its_indirect_truncation() {
    let dir = std::env::temp_dir().join(format!("relight-cli-bounce-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = repo().join("tests/data/corner/scene.toml");
    let out = dir.join("corner.rlt");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let stdout = bake_small(
        &scene,
        &out,
        &["--bounces", "1", "--indirect-truncation", "topk:16"],
    );
    assert!(stdout.contains("RGB entries of bounced colour"), "{stdout}");
    let file = scenes::wavelet::WaveletTransportFile::read(&out).unwrap();
    let indirect = file
        .indirect
        .expect("the red wall bakes an indirect matrix");
    assert!(indirect.entries() <= 3 * 16 * file.meta.receivers as usize);
    assert_eq!(
        file.meta.bake.indirect_truncation,
        Some(scenes::transport::Truncation::TopK(16))
    );
    let bad = relight(&[
        "bake",
        "--scene",
        &s(&scene),
        "--indirect-truncation",
        "topk:0",
        "--out",
        &s(&out),
    ]);
    assert!(!bad.status.success());
    assert!(stderr(&bad).contains("topk:K (K > 0)"), "{}", stderr(&bad));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bake_refines_vertices_adaptively_up_to_the_budget() {
    let dir = std::env::temp_dir().join(format!("relight-cli-adaptive-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = dir.join("scene.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let out = dir.join("adaptive.rlt");
    let stdout = bake_small(&scene, &out, &["--adaptive-vertices", "60"]);
    assert!(stdout.contains("(60 receivers"), "{stdout}");
    let file = scenes::wavelet::WaveletTransportFile::read(&out).unwrap();
    assert_eq!(file.meta.bake.adaptive_vertices, Some(60));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    // Below the scene's own vertex count, or with interreflection: refused, saying why.
    for (extra, message) in [
        (&["--adaptive-vertices", "3"][..], "below the scene's"),
        (
            &["--adaptive-vertices", "60", "--bounces", "1"][..],
            "adaptive vertices bake direct light only",
        ),
    ] {
        let (scene, out) = (s(&scene), s(&out));
        let mut args = vec!["bake", "--scene", &scene, "--resolution", "8"];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", &out]);
        let bad = relight(&args);
        assert!(!bad.status.success());
        assert!(stderr(&bad).contains(message), "{}", stderr(&bad));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `relight bake --mode triple` and `relight render --mode triple --material`: a swapped glossy
/// member renders, its family is cached on disk, bad materials and modes are refused with their
/// reasons, `serve`'s loader pairs `ID.triple.rlt` with `ID.rlt`, and the triple file renders alone.
#[test]
fn triple_mode_bakes_renders_and_swaps_materials_from_the_cli() {
    let dir = std::env::temp_dir().join(format!("relight-cli-triple-{}", std::process::id()));
    let transport = dir.join("scenes/plane.rlt");
    let scene = baked_plane(&dir, &transport);
    let triple = dir.join("scenes/plane.triple.rlt");
    let out = bake_small(&scene, &triple, &["--mode", "triple"]);
    assert!(out.contains("vertices") && triple.exists(), "{out}");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let env = repo().join("scenes/assets/envs/sunset.exr");
    let families = dir.join("families");
    let render = |png: &Path, extra: &[&str]| {
        let mut args = vec![
            "--out".to_string(),
            s(png),
            "--families".into(),
            s(&families),
        ];
        args.extend(extra.iter().map(|a| a.to_string()));
        render_with(
            &transport,
            &scene,
            &env,
            100,
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
        )
    };
    let (lambertian, glossy) = (dir.join("lambertian.png"), dir.join("glossy.png"));
    let o = render(&lambertian, &["--mode", "triple"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = render(&glossy, &["--mode", "triple", "--material", "m=ggx:0.2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_ne!(
        std::fs::read(&lambertian).unwrap(),
        std::fs::read(&glossy).unwrap()
    );
    let cached: Vec<_> = std::fs::read_dir(&families).unwrap().collect();
    assert_eq!(cached.len(), 1, "the ggx family file");

    // Baked without the wavelet mode: the triple file alone renders the same frame, named by
    // itself or by its scene's wavelet file that is not there; the wavelet mode is not baked.
    let alone = dir.join("alone");
    std::fs::create_dir_all(&alone).unwrap();
    std::fs::copy(&triple, alone.join("plane.triple.rlt")).unwrap();
    for named in ["plane.triple.rlt", "plane.rlt"] {
        let png = alone.join(format!("{named}.png"));
        let mut args = vec![
            "--out".to_string(),
            s(&png),
            "--families".into(),
            s(&families),
        ];
        args.extend(["--mode".to_string(), "triple".into()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = render_with(&alone.join(named), &scene, &env, 100, &args);
        assert!(o.status.success(), "{named}: {}", stderr(&o));
        assert_eq!(
            std::fs::read(&png).unwrap(),
            std::fs::read(&lambertian).unwrap(),
            "{named}"
        );
    }
    let o = render_with(
        &alone.join("plane.triple.rlt"),
        &scene,
        &env,
        100,
        &["--out", &s(&alone.join("w.png"))],
    );
    assert!(
        !o.status.success() && stderr(&o).contains("plane.rlt"),
        "{}",
        stderr(&o)
    );

    for (extra, reason) in [
        (
            vec!["--material", "m=ggx:0.2"],
            "--material needs --mode triple",
        ),
        (
            vec!["--mode", "triple", "--material", "m=ggx:0.22"],
            "not on the ggx family's grid",
        ),
        (
            vec!["--mode", "triple", "--material", "m=velvet:1"],
            "is not lambertian, ggx",
        ),
        (
            vec!["--mode", "triple", "--material", "floor=ggx:0.2"],
            "no material \"floor\"",
        ),
        (vec!["--mode", "photons"], "unknown mode"),
    ] {
        let o = render(&dir.join("bad.png"), &extra);
        assert!(
            !o.status.success() && stderr(&o).contains(reason),
            "{extra:?}: {}",
            stderr(&o)
        );
    }
    let o = relight(&[
        "bake",
        "--scene",
        &s(&scene),
        "--mode",
        "triple",
        "--receivers",
        "pixels",
        "--camera",
        "top",
        "--out",
        &s(&dir.join("x.rlt")),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("vertex receivers only"),
        "{}",
        stderr(&o)
    );

    // The server's loader: the pair loads as one scene with both modes; a corrupt sibling is
    // reported and leaves the scene with the wavelet mode.
    let state = relight_server::http::AppState::new(
        relight_server::render::EnvironmentLibrary::default(),
        relight_server::http::Limits::default(),
    );
    assert!(state.load_dir(&dir.join("scenes")).unwrap().is_empty());
    assert_eq!(
        state.scenes.read().unwrap()["plane"].modes(),
        ["wavelet", "triple"]
    );
    let mut bytes = std::fs::read(&triple).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&triple, bytes).unwrap();
    let failed = state.load_dir(&dir.join("scenes")).unwrap();
    assert!(
        failed.len() == 1 && failed[0].1.contains("checksum"),
        "{failed:?}"
    );
    assert_eq!(state.scenes.read().unwrap()["plane"].modes(), ["wavelet"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The SH mode from the command line: shadowed and unshadowed bakes, renders that differ from
/// each other (the roof's shadow) and follow the environment's rotation, the loader pairing the
/// sibling, and each refusal with its reason.
#[test]
fn sh_mode_bakes_and_renders_from_the_cli() {
    let dir = std::env::temp_dir().join(format!("relight-cli-sh-{}", std::process::id()));
    let transport = dir.join("scenes/plane.rlt");
    let scene = baked_plane(&dir, &transport);
    let sh = dir.join("scenes/plane.sh.rlt");
    let out = bake_small(&scene, &sh, &["--mode", "sh", "--order", "6"]);
    assert!(out.contains("order 6: 49 coefficients"), "{out}");
    let glossy = dir.join("glossy.sh.rlt");
    let out = bake_small(
        &scene,
        &glossy,
        &["--mode", "sh", "--order", "4", "--glossy-order", "3"],
    );
    assert!(out.contains("glossy matrices of order 3"), "{out}");
    let flat = dir.join("flat.sh.rlt");
    let out = bake_small(
        &scene,
        &flat,
        &["--mode", "sh", "--order", "2", "--unshadowed"],
    );
    assert!(out.contains("order 2: 9 coefficients"), "{out}");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let env = repo().join("scenes/assets/envs/sunset.exr");
    let render = |png: &Path, extra: &[&str]| {
        let mut args = vec!["--out".to_string(), s(png)];
        args.extend(extra.iter().map(|a| a.to_string()));
        render_with(
            &transport,
            &scene,
            &env,
            0,
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
        )
    };
    let frames: Vec<Vec<u8>> = [
        vec!["--mode", "sh"],
        vec!["--mode", "sh", "--rotation", "90"],
        vec!["--mode", "sh", "--sh", flat.to_str().unwrap()],
    ]
    .iter()
    .enumerate()
    .map(|(k, extra)| {
        let png = dir.join(format!("sh{k}.png"));
        let o = render(&png, extra);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        std::fs::read(&png).unwrap()
    })
    .collect();
    let png = dir.join("phong.png");
    let o = render(
        &png,
        &[
            "--mode",
            "sh",
            "--sh",
            glossy.to_str().unwrap(),
            "--material",
            "m=phong:10",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_ne!(
        std::fs::read(&png).unwrap(),
        frames[0],
        "the swapped material shows"
    );
    let o = render(&png, &["--mode", "sh", "--material", "m=phong:10"]);
    assert!(
        !o.status.success() && stderr(&o).contains("no glossy transfer matrices"),
        "{}",
        stderr(&o)
    );
    assert_ne!(frames[0], frames[1], "the rotation changes the frame");
    assert_ne!(
        frames[0], frames[2],
        "the unshadowed transfer has no roof shadow"
    );

    for (args, reason) in [
        (
            vec!["--mode", "sh", "--order", "31"],
            "order 31 is above the maximum of 30",
        ),
        (
            vec!["--unshadowed"],
            "--unshadowed and --glossy-order are the SH mode's",
        ),
        (
            vec!["--mode", "sh", "--glossy-order", "9"],
            "glossy transfer matrices go to order 8",
        ),
        (
            vec![
                "--mode",
                "sh",
                "--unshadowed",
                "--receivers",
                "pixels",
                "--camera",
                "top",
            ],
            "vertex receivers only",
        ),
    ] {
        let mut all = vec!["bake", "--scene", scene.to_str().unwrap(), "--out"];
        let bad = dir.join("bad.rlt");
        all.push(bad.to_str().unwrap());
        all.extend(args.iter().copied());
        let o = relight(&all);
        assert!(
            !o.status.success() && stderr(&o).contains(reason),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    let o = render(
        &dir.join("bad.png"),
        &["--mode", "sh", "--sh", transport.to_str().unwrap()],
    );
    assert!(
        !o.status.success() && stderr(&o).contains("a wavelet-mode transport file, not an SH-mode"),
        "{}",
        stderr(&o)
    );

    let state = relight_server::http::AppState::new(
        relight_server::render::EnvironmentLibrary::default(),
        relight_server::http::Limits::default(),
    );
    assert!(state.load_dir(&dir.join("scenes")).unwrap().is_empty());
    assert_eq!(
        state.scenes.read().unwrap()["plane"].modes(),
        ["wavelet", "sh"]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The in–out mode from the command line: a bake of the manifest's material and one of a glossy
/// material swapped in (`--material`), plain and clustered; renders that differ; the loader
/// pairing the sibling; each refusal with its reason.
#[test]
fn inout_mode_bakes_and_renders_from_the_cli() {
    let dir = std::env::temp_dir().join(format!("relight-cli-inout-{}", std::process::id()));
    let transport = dir.join("scenes/plane.rlt");
    let scene = baked_plane(&dir, &transport);
    let inout = dir.join("scenes/plane.inout.rlt");
    let out = bake_small(&scene, &inout, &["--mode", "inout"]);
    assert!(out.contains("m: K = 1 (error 0.000)"), "{out}");
    assert!(out.contains("clusters × 8 vectors"), "{out}");
    let glossy = dir.join("glossy.inout.rlt");
    let out = bake_small(
        &scene,
        &glossy,
        &[
            "--mode",
            "inout",
            "--material",
            "m=phong:8",
            "--clusters",
            "none",
        ],
    );
    assert!(
        out.contains("m: K = ") && !out.contains("m: K = 1 "),
        "{out}"
    );
    assert!(!out.contains("clusters"), "{out}");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let env = repo().join("scenes/assets/envs/sunset.exr");
    let render = |png: &Path, extra: &[&str]| {
        let mut args = vec!["--out".to_string(), s(png)];
        args.extend(extra.iter().map(|a| a.to_string()));
        render_with(
            &transport,
            &scene,
            &env,
            200,
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
        )
    };
    let frames: Vec<Vec<u8>> = [
        vec!["--mode", "inout"],
        vec!["--mode", "inout", "--inout", glossy.to_str().unwrap()],
        vec!["--mode", "inout", "--material", "m=lambertian"],
    ]
    .iter()
    .enumerate()
    .map(|(k, extra)| {
        let png = dir.join(format!("inout{k}.png"));
        let o = render(&png, extra);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        std::fs::read(&png).unwrap()
    })
    .collect();
    assert_ne!(frames[0], frames[1], "the glossy bake shows");
    assert_ne!(frames[0], frames[2], "a white Lambertian is another colour");
    let o = render(
        &dir.join("bad.png"),
        &["--mode", "inout", "--material", "m=phong:200"],
    );
    assert!(
        !o.status.success() && stderr(&o).contains("baked in–out factors represent it"),
        "{}",
        stderr(&o)
    );
    for (args, reason) in [
        (
            vec![
                "--mode",
                "inout",
                "--material",
                "m=phong:500",
                "--terms-k",
                "4",
                "--factor-error",
                "0.1",
            ],
            "in–out factors leave a relative error",
        ),
        (
            vec!["--material", "m=phong:8"],
            "bake --material is the in–out mode's",
        ),
        (
            vec!["--mode", "inout", "--material", "wall=phong:8"],
            "the scene has no material \"wall\"",
        ),
        (
            vec!["--mode", "inout", "--clusters", "0"],
            "--clusters \"0\"",
        ),
        (
            vec!["--mode", "inout", "--bounces", "1"],
            "direct light only",
        ),
        (
            vec!["--mode", "inout", "--terms-k", "0"],
            "--terms-k must lie in",
        ),
        (
            vec![
                "--mode",
                "inout",
                "--receivers",
                "pixels",
                "--camera",
                "top",
            ],
            "vertex receivers only",
        ),
    ] {
        let mut all = vec!["bake", "--scene", scene.to_str().unwrap(), "--out"];
        let bad = dir.join("bad.rlt");
        all.push(bad.to_str().unwrap());
        all.extend(args.iter().copied());
        let o = relight(&all);
        assert!(
            !o.status.success() && stderr(&o).contains(reason),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    let state = relight_server::http::AppState::new(
        relight_server::render::EnvironmentLibrary::default(),
        relight_server::http::Limits::default(),
    );
    assert!(state.load_dir(&dir.join("scenes")).unwrap().is_empty());
    assert_eq!(
        state.scenes.read().unwrap()["plane"].modes(),
        ["wavelet", "inout"]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A bake killed midway (SIGKILL, no chance to clean up) leaves the previous transport file as it
/// was, byte for byte and loadable, and no temporary file beside it: the bake writes only once it
/// has everything, to a temporary file that it renames into place.
#[test]
fn a_bake_killed_midway_leaves_the_previous_file_intact() {
    let dir = std::env::temp_dir().join(format!("relight-cli-killed-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let transport = dir.join("scenes/plane.rlt");
    let scene = baked_plane(&dir, &transport);
    let before = std::fs::read(&transport).unwrap();
    // Pixel receivers at 6×32² with 16 rays a texel: seconds of work, killed after one.
    let mut bake = Command::new(env!("CARGO_BIN_EXE_relight"))
        .args([
            "bake",
            "--scene",
            scene.to_str().unwrap(),
            "--receivers",
            "pixels",
        ])
        .args(["--resolution", "32", "--samples", "16"])
        .args(["--out", transport.to_str().unwrap()])
        .env("RUST_LOG", "error")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(1));
    assert!(
        bake.try_wait().unwrap().is_none(),
        "the bake finished within a second: make it slower so the kill lands midway"
    );
    bake.kill().unwrap();
    bake.wait().unwrap();
    assert!(
        std::fs::read(&transport).unwrap() == before,
        "the previous file changed"
    );
    scenes::wavelet::WaveletTransportFile::read(&transport).expect("the previous file still loads");
    let names: Vec<String> = std::fs::read_dir(transport.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["plane.rlt"], "nothing else beside the file");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The seconds the bake took are the only bytes a repeated bake changes: the header's
/// `"bake_seconds":` value, set to 0 here (same length or not, the rest must match).
fn without_bake_seconds(bytes: &[u8]) -> Vec<u8> {
    let key = b"\"bake_seconds\":";
    let at = bytes
        .windows(key.len())
        .position(|w| w == key)
        .expect("a header with bake_seconds")
        + key.len();
    let end = at + bytes[at..].iter().position(|&b| b == b',').unwrap();
    let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut out = bytes[..at].to_vec();
    out.push(b'0');
    out.extend_from_slice(&bytes[end..bytes.len() - 4]); // the checksum covers the old seconds
    let shrink = end - at - 1;
    out[12..16].copy_from_slice(&((header_len - shrink) as u32).to_le_bytes());
    out
}

#[test]
fn sharded_bakes_merge_into_the_single_bake_and_bad_parts_are_refused() {
    let dir = std::env::temp_dir().join(format!("relight-cli-shard-{}", std::process::id()));
    let single = dir.join("single.rlt");
    let scene = baked_plane(&dir, &single);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    for (name, mode, count, order, glossy) in [
        ("wavelet", "wavelet", 3, "10", None),
        ("triple", "triple", 2, "10", None),
        ("sh", "sh", 3, "3", None),
        ("sh-glossy", "sh", 2, "3", Some("2")),
    ] {
        let whole = dir.join(format!("{name}.rlt"));
        let mut args = vec!["--mode", mode, "--order", order, "--block-size", "7"];
        if let Some(g) = glossy {
            args.extend(["--glossy-order", g]);
        }
        let out = bake_small(&scene, &whole, &args);
        assert_eq!(out.contains("glossy matrices"), glossy.is_some(), "{out}");
        let parts: Vec<PathBuf> = (0..count)
            .map(|i| {
                let part = dir.join(format!("{name}-part-{i}.rlt"));
                let shard = format!("{i}/{count}");
                let out = bake_small(&scene, &part, &[&args[..], &["--shard", &shard]].concat());
                assert!(out.contains(&format!("shard {shard}: receivers")), "{out}");
                part
            })
            .collect();
        // Parts in any order.
        let merged = dir.join(format!("{name}-merged.rlt"));
        let mut args = vec!["merge".to_string(), "--out".into(), s(&merged)];
        args.extend(parts.iter().rev().map(|p| s(p)));
        let o = relight(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(
            without_bake_seconds(&std::fs::read(&merged).unwrap()),
            without_bake_seconds(&std::fs::read(&whole).unwrap()),
            "{name}: merged and single bakes differ beyond bake_seconds"
        );
    }
    let part = |mode: &str, i: usize| s(&dir.join(format!("{mode}-part-{i}.rlt")));
    let merge = |parts: &[String]| {
        let out = s(&dir.join("refused.rlt"));
        let mut args = vec!["merge", "--out", &out];
        args.extend(parts.iter().map(String::as_str));
        let o = relight(&args);
        assert!(!o.status.success(), "merged {parts:?}");
        assert!(!dir.join("refused.rlt").exists());
        stderr(&o)
    };
    let missing = merge(&[part("wavelet", 0), part("wavelet", 2)]);
    assert!(missing.contains("1 of 3 shards missing: 1/3"), "{missing}");
    let duplicated = merge(&[part("wavelet", 0), part("wavelet", 1), part("wavelet", 1)]);
    assert!(duplicated.contains("are both shard 1/3"), "{duplicated}");
    let foreign = merge(&[part("wavelet", 0), part("triple", 1), part("wavelet", 2)]);
    assert!(
        foreign.contains("is not a part of the same bake") && foreign.contains("triple mode"),
        "{foreign}"
    );
    let whole = merge(&[part("wavelet", 0), s(&single)]);
    assert!(
        whole.contains("a wavelet-mode transport file, not a part"),
        "{whole}"
    );
    // A shard that cannot be cut: vertex receivers with interreflection.
    let o = relight(&[
        "bake",
        "--scene",
        &s(&scene),
        "--resolution",
        "8",
        "--bounces",
        "1",
        "--shard",
        "0/2",
        "--out",
        &s(&dir.join("bounced-part.rlt")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("direct light only"), "{}", stderr(&o));
    // The unshadowed SH transfer traces no rays: nothing to cut.
    let o = relight(&[
        "bake",
        "--scene",
        &s(&scene),
        "--mode",
        "sh",
        "--unshadowed",
        "--shard",
        "0/2",
        "--out",
        &s(&dir.join("unshadowed-part.rlt")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nothing to cut"), "{}", stderr(&o));
    let foreign = merge(&[part("wavelet", 0), part("sh", 1), part("wavelet", 2)]);
    assert!(
        foreign.contains("SH order 3 mode, not wavelet"),
        "{foreign}"
    );
    let o = relight(&[
        "bake",
        "--scene",
        &s(&scene),
        "--shard",
        "2/2",
        "--out",
        "x.rlt",
    ]);
    assert!(stderr(&o).contains("0 ≤ INDEX < COUNT"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).ok();
}

/// `relight study` on the demo scene at 6×8² and 16² pixels: the report links every plot and crop
/// it wrote, the CSV holds every curve, and Haar with all `6N²` terms is the reference itself.
#[test]
fn the_study_writes_its_report_plots_crops_and_numbers() {
    let out = std::env::temp_dir().join(format!("relight-study-{}", std::process::id()));
    let out_s = out.to_str().unwrap();
    let o = relight(&[
        "study",
        "--resolution",
        "8",
        "--pixels",
        "16",
        "--out",
        out_s,
    ]);
    assert!(o.status.success(), "study failed: {}", stderr(&o));
    let readme = std::fs::read_to_string(out.join("README.md")).unwrap();
    let links: Vec<&str> = readme
        .split("](")
        .skip(1)
        .map(|s| &s[..s.find(')').unwrap()])
        .collect();
    let svgs = links.iter().filter(|l| l.ends_with(".svg")).count();
    let pngs = links.iter().filter(|l| l.ends_with(".png")).count();
    // Two metrics for four receiver sets; four crops for each set's sharpest and broadest
    // environment.
    assert_eq!((svgs, pngs), (8, 32), "{links:?}");
    for link in &links {
        let bytes = std::fs::read(out.join(link)).unwrap_or_else(|e| panic!("{link}: {e}"));
        if link.ends_with(".svg") {
            assert!(bytes.starts_with(b"<svg"), "{link}");
        } else if link.ends_with(".png") {
            assert!(bytes.starts_with(b"\x89PNG"), "{link}");
        }
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let mut curves = std::collections::BTreeMap::<(&str, &str, &str), Vec<(usize, f64)>>::new();
    for r in &rows {
        curves
            .entry((r[0], r[1], r[2]))
            .or_default()
            .push((r[3].parse().unwrap(), r[4].parse().unwrap()));
    }
    // Four sets, six environments (the demo's four and two painted), four curves each.
    assert_eq!(curves.len(), 4 * 6 * 4);
    for ((set, env, basis), points) in &curves {
        if *basis == "sh" {
            let terms: Vec<usize> = points.iter().map(|p| p.0).collect();
            assert_eq!(terms, (1..=31).map(|l| l * l).collect::<Vec<_>>());
        } else {
            let &(n, e) = points.last().unwrap();
            assert_eq!(n, 6 * 64);
            assert!(e < 1e-5, "{set} {env} {basis}: every term gives {e}");
            assert!(
                points[0].1 > 1e-3,
                "{set} {env} {basis}: one term gives {}",
                points[0].1
            );
        }
    }
    let o = relight(&["study", "--alpha", "2", "--out", out_s]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--alpha must be within [0.01, 1]"),
        "{}",
        stderr(&o)
    );
    let o = relight(&["study", "--resolution", "7", "--out", out_s]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("resolution"), "{}", stderr(&o));
    std::fs::remove_dir_all(&out).unwrap();
}
