//! Shared set-up of the server integration tests: a small baked scene and a server on an ephemeral
//! loopback port. Each test binary uses a different part of it.
#![allow(dead_code)]

pub mod contract;

use std::path::PathBuf;
use std::sync::Arc;

use indicatif::ProgressBar;
use relight_server::http::{serve, AppState, Limits};
use relight_server::render::EnvironmentLibrary;
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::manifest::SceneManifest;
use scenes::wavelet::{bake_wavelet, WaveletTransportFile};
use scenes::Scene;

/// A floor with a roof above it, a 64×48 preset camera, baked at 8² per face.
pub const PLANE_SCENE: &str = r#"
name = "test-plane"
default_camera = "top"
[[objects]]
name = "floor"
plane = { size = 2.0, subdivisions = 4 }
material = "m"
[[objects]]
name = "roof"
plane = { size = 0.5 }
translation = [0.0, 0.6, 0.0]
material = "m"
[materials.m]
type = "lambertian"
albedo = [0.6, 0.5, 0.4]
[cameras.top]
origin = [0.0, 2.0, 2.0]
target = [0.0, 0.0, 0.0]
up = [0.0, 1.0, 0.0]
fov_x_deg = 60.0
width = 64
height = 48
"#;

pub fn plane_scene() -> Scene {
    Scene::from_manifest(SceneManifest::parse(PLANE_SCENE, PathBuf::from("."), "inline").unwrap())
        .unwrap()
}

/// The baked plane scene.
pub fn plane_transport() -> WaveletTransportFile {
    bake_small(&plane_scene(), 0)
}

/// The plane scene's triple-product transport at 8² per face, one ray per texel, every
/// coefficient kept.
pub fn plane_triple_transport() -> scenes::triple::TripleTransportFile {
    scenes::triple::bake_triple(
        &plane_scene(),
        &BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            truncation: scenes::transport::Truncation::None,
            ..BakeSettings::default()
        },
        &ProgressBar::hidden(),
    )
    .unwrap()
}

/// The plane scene's SH transport at order 6, integrated on the wavelet bake's 8² cubemap with
/// its rays, with glossy transfer matrices of order 3.
pub fn plane_sh_transport() -> scenes::sh::ShTransportFile {
    let settings = BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        ..BakeSettings::default()
    };
    let mut file = plane_sh_diffuse();
    file.glossy = Some(
        scenes::sh::glossy::bake_glossy(&plane_scene(), &settings, 3, &ProgressBar::hidden())
            .unwrap(),
    );
    file
}

/// [`plane_sh_transport`] without the glossy matrices.
pub fn plane_sh_diffuse() -> scenes::sh::ShTransportFile {
    scenes::sh::bake_sh(
        &plane_scene(),
        &ReceiverSpec::Vertices,
        &BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            ..BakeSettings::default()
        },
        6,
        &ProgressBar::hidden(),
    )
    .unwrap()
}

/// The plane scene's in–out transport at 8² per face, one ray per texel, every coefficient kept
/// (its Lambertian material keeps one factor).
pub fn plane_inout_transport() -> scenes::inout::InOutTransportFile {
    scenes::inout::bake_inout(
        &plane_scene(),
        &BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            truncation: scenes::transport::Truncation::None,
            ..BakeSettings::default()
        },
        &scenes::inout::InOutSettings::default(),
        &ProgressBar::hidden(),
    )
    .unwrap()
}

/// A state with the plane scene loaded as `plane` with the triple, SH and in–out modes, and again
/// as `flat` without them.
pub fn triple_state(limits: Limits) -> AppState {
    let state = AppState::new(bundled_environments(), limits);
    state
        .insert_scene(
            "plane",
            plane_transport(),
            relight_server::render::ModeFiles {
                triple: Some(plane_triple_transport()),
                sh: Some(plane_sh_transport()),
                inout: Some(plane_inout_transport()),
            },
        )
        .unwrap();
    state
        .insert_scene("flat", plane_transport(), Default::default())
        .unwrap();
    state
}

/// The plane scene's wavelet transport with its vertices refined where shadows fall, to twice
/// their number: a mesh other than the triple-product transport's.
pub fn refined_plane_transport() -> WaveletTransportFile {
    let scene = plane_scene();
    bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            adaptive_vertices: Some(2 * scene.mesh.positions.len() as u32),
            ..BakeSettings::default()
        },
        &ProgressBar::hidden(),
    )
    .unwrap()
}

/// Vertex transport at 8² per face, one ray per texel.
fn bake_small(scene: &Scene, bounces: u32) -> WaveletTransportFile {
    bake_wavelet(
        scene,
        &ReceiverSpec::Vertices,
        &BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            bounces,
            ..BakeSettings::default()
        },
        &ProgressBar::hidden(),
    )
    .unwrap()
}

/// The colour-bleeding corner scene of tests/data/corner (a white floor meeting a red wall) baked
/// with two bounces of interreflection: a scalar matrix and an RGB indirect one.
pub fn bounced_corner_transport() -> WaveletTransportFile {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/data/corner/scene.toml");
    bake_small(&Scene::load(&path).unwrap(), 2)
}

/// How many RGB8 pixels of `a` are within one code of `b`'s in every channel.
pub fn pixels_within_one_code(a: &[u8], b: &[u8]) -> usize {
    assert_eq!(a.len(), b.len());
    a.chunks(3)
        .zip(b.chunks(3))
        .filter(|(p, q)| p.iter().zip(*q).all(|(x, y)| x.abs_diff(*y) <= 1))
        .count()
}

/// The bundled environments.
pub fn bundled_environments() -> EnvironmentLibrary {
    EnvironmentLibrary::from_dir(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenes/assets/envs"),
    )
    .unwrap()
}

/// A state with the plane scene loaded as `plane`.
pub fn plane_state(limits: Limits) -> AppState {
    let state = AppState::new(bundled_environments(), limits);
    state
        .insert_scene("plane", plane_transport(), Default::default())
        .unwrap();
    state
}

/// Serves `state` on an ephemeral loopback port until the test ends; returns `host:port`.
pub async fn spawn(state: Arc<AppState>) -> String {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    tokio::spawn(serve(listener, state, std::future::pending()));
    addr
}

/// Like [`spawn`], with a trigger for graceful shutdown and the server task to await.
pub async fn spawn_stoppable(
    state: Arc<AppState>,
) -> (
    String,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<std::io::Result<()>>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(serve(listener, state, async {
        let _ = rx.await;
    }));
    (addr, tx, task)
}

/// A metric's value from the `/metrics` of the server at `addr` (`host:port`).
pub async fn metric(addr: &str, name: &str) -> u64 {
    let text = reqwest::get(format!("http://{addr}/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or_else(|| panic!("no {name} in /metrics"))
}
