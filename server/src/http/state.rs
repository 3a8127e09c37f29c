//! What every handler shares: the limits, the loaded scenes and the environments.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::{Arc, RwLock};
use std::time::Duration;

use axum::http::{header, HeaderMap, StatusCode};
use protocol::api::SceneInfo;
use scenes::transport::ReceiverKind;
use scenes::wavelet::WaveletTransportFile;
use tokio::sync::Semaphore;

use crate::auth::{bearer, Auth, Scope};
use crate::gpu::GpuContext;
use crate::render::{EnvironmentLibrary, LoadedScene, ModeFiles};
use crate::triple::materials::FamilyLibrary;

use super::{ApiError, Metrics};

/// The default of [`Limits::max_messages_per_second`]: above the update rate of a browser that
/// edits once per frame shown on a 240 Hz display, so that no interactive client is held back
/// (at 100, a client that edited once per frame had most of its edits held back once the server
/// delivered over 100 frames a second: 1,059 of 1,697 in 15 s, 2026-12-24).
pub const DEFAULT_MAX_MESSAGES_PER_SECOND: u32 = 250;

/// Configurable limits, each answered with its own error.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Largest request body, bytes.
    pub max_body_bytes: usize,
    /// Concurrent renders (the worker pool).
    pub render_workers: usize,
    /// Frames a WebSocket session sends ahead of the client's acks.
    pub max_in_flight: u32,
    /// Largest environment upload, bytes.
    pub max_upload_bytes: usize,
    /// Uploaded environments kept at once.
    pub max_uploads: usize,
    /// Control messages a WebSocket session may send per second (sustained; bursts of twice that).
    pub max_messages_per_second: u32,
    /// Lighting terms one frame may use.
    pub max_terms: usize,
    /// Largest image side, pixels.
    pub max_image_side: u32,
    /// Time a request's head, and then its body, may each take to arrive. A head that takes longer
    /// (or an idle keep-alive connection) is closed; a body gets 408 `body_timeout`.
    pub read_timeout: Duration,
}

impl Limits {
    /// The per-frame part.
    pub fn frame(&self) -> crate::render::FrameLimits {
        crate::render::FrameLimits {
            max_terms: self.max_terms,
            max_image_side: self.max_image_side,
        }
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: 1 << 20,
            render_workers: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2),
            max_in_flight: 2,
            max_upload_bytes: 64 << 20,
            max_uploads: 64,
            max_messages_per_second: DEFAULT_MAX_MESSAGES_PER_SECOND,
            max_terms: protocol::lighting::MAX_LIGHTING_TERMS,
            max_image_side: protocol::api::MAX_IMAGE_SIDE,
            read_timeout: Duration::from_secs(30),
        }
    }
}

/// Everything the handlers share.
pub struct AppState {
    /// Loaded scenes by id.
    pub scenes: RwLock<BTreeMap<String, Arc<LoadedScene>>>,
    /// The GPU scenes are uploaded to; `None` serves everything from the CPU.
    pub gpu: Option<Arc<GpuContext>>,
    /// Environments requests may name.
    pub environments: EnvironmentLibrary,
    /// The BRDF families the triple-product mode swaps materials from.
    pub families: FamilyLibrary,
    /// Limits.
    pub limits: Limits,
    /// The worker pool: a permit per render or encode running (`Limits::render_workers`).
    pub(crate) workers: Arc<Semaphore>,
    /// A thread pool for each worker permit ([`crate::workers`]): frames and encodes holding a
    /// permit run their parallel loops there.
    pub(crate) frame_pools: Arc<crate::workers::FramePools>,
    /// Sessions line up here for their next render, so that at most one session render waits for
    /// a worker at a time: the frames already rendered (waiting to be encoded) go first, and a
    /// session takes its state when its turn comes, not when it joined the line.
    pub(crate) session_render_turns: Arc<Semaphore>,
    /// The one background permit: a flooding session's render or encode holds it instead of a
    /// worker permit and runs on the background pool ([`crate::workers`]), one at a time.
    pub(crate) background_frames: Arc<Semaphore>,
    pub(crate) metrics: Metrics,
    /// API keys; `None` accepts every request (loopback only).
    pub auth: Option<Auth>,
    /// Origins WebSocket clients may connect from; empty allows only localhost origins.
    pub allowed_origins: Vec<String>,
    /// Directory the admin API loads transport files from.
    pub scenes_dir: Option<std::path::PathBuf>,
    /// This replica's shard of the catalogue: only its scenes are loaded, from the directory or
    /// the admin API; `None` serves every scene.
    pub shard: Option<crate::shard::CatalogueShard>,
    /// With a shard: the other shards' scenes found in the scenes directory at start-up, described
    /// from their files' headers, so that `GET /v1/scenes` lists the whole catalogue whichever
    /// replica the router picks (their requests go to their own replicas).
    pub other_shards: RwLock<BTreeMap<String, SceneInfo>>,
    /// The browser client's built files (`web-client/dist`), served at `/`; `None` serves only the
    /// API.
    pub web_dir: Option<std::path::PathBuf>,
    /// Per scene id, the modes being baked while it is served (see `SceneInfo::pending_modes`).
    pub pending_modes: RwLock<BTreeMap<String, Vec<String>>>,
    /// Becomes `true` when the server starts shutting down.
    pub(crate) shutdown: tokio::sync::watch::Sender<bool>,
    /// Which build is serving (`/metrics`'s `relight_build_info`).
    pub build: BuildInfo,
}

/// A build's version and commit, as `/metrics` reports them (`relight_build_info`), so that a
/// load run or a dashboard can tell which build answered.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BuildInfo {
    /// The crate version.
    pub version: String,
    /// The commit it was built from (the `relight` binary's build script finds it), or `unknown`.
    pub commit: String,
}

impl Default for BuildInfo {
    fn default() -> Self {
        Self {
            version: env!("CARGO_PKG_VERSION").to_string(),
            commit: "unknown".to_string(),
        }
    }
}

impl AppState {
    /// State with no scenes.
    pub fn new(environments: EnvironmentLibrary, limits: Limits) -> Self {
        Self {
            scenes: RwLock::default(),
            gpu: None,
            environments,
            families: FamilyLibrary::default(),
            limits,
            workers: Arc::new(Semaphore::new(limits.render_workers.max(1))),
            frame_pools: Arc::new(crate::workers::FramePools::new(limits.render_workers)),
            session_render_turns: Arc::new(Semaphore::new(1)),
            background_frames: Arc::new(Semaphore::new(1)),
            metrics: Metrics::default(),
            auth: None,
            allowed_origins: Vec::new(),
            scenes_dir: None,
            shard: None,
            other_shards: RwLock::default(),
            web_dir: None,
            pending_modes: RwLock::default(),
            shutdown: tokio::sync::watch::Sender::new(false),
            build: BuildInfo::default(),
        }
    }

    /// Checks the request's bearer token for `scope` (and `scene`) when keys are configured.
    pub(crate) fn authorize(
        &self,
        headers: &HeaderMap,
        scope: Scope,
        scene: Option<&str>,
    ) -> Result<(), ApiError> {
        let Some(auth) = &self.auth else {
            return Ok(());
        };
        let token = bearer(
            headers
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok()),
        );
        auth.authorize(token, scope, scene)
            .map(|_| ())
            .map_err(ApiError::from)
    }

    /// Whether a WebSocket `Origin` header is acceptable.
    pub(super) fn origin_allowed(&self, origin: Option<&str>) -> bool {
        let Some(origin) = origin else { return true };
        if !self.allowed_origins.is_empty() {
            return self.allowed_origins.iter().any(|o| o == origin);
        }
        let host = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
            .unwrap_or("");
        let host = host.rsplit_once(':').map_or(host, |(h, port)| {
            if port.chars().all(|c| c.is_ascii_digit()) {
                h
            } else {
                host
            }
        });
        matches!(host, "localhost" | "127.0.0.1" | "[::1]")
    }

    /// Loads every wavelet-mode `.rlt` file in `dir` (id = file stem), each with the files of its
    /// other modes beside it (`ID.MODE.rlt`, [`crate::modes`]); with a [`Self::shard`], only the
    /// shard's scenes. Bad files are reported and skipped (a bad mode file leaves its scene
    /// without that mode); returns the `(file, error)` pairs that failed.
    pub fn load_dir(&self, dir: &Path) -> std::io::Result<Vec<(String, String)>> {
        let mut failed = Vec::new();
        let mut entries: Vec<_> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .collect();
        entries.sort();
        for p in entries {
            if p.extension().and_then(|e| e.to_str()) != Some("rlt") {
                continue;
            }
            let Some(id) = p.file_stem().and_then(|s| s.to_str()).map(str::to_string) else {
                continue;
            };
            // A scene is loaded from its wavelet file, with the other modes' files beside it; one
            // baked without the wavelet mode, from the first of its modes' files.
            let (id, wavelet, header) = match crate::modes::host_of(&p) {
                None => (id, p.clone(), (p.clone(), crate::render::WAVELET)),
                Some((wavelet, mode)) => {
                    let first = crate::modes::siblings_present(&wavelet).first() == Some(&mode);
                    if wavelet.is_file() || !first {
                        continue;
                    }
                    let Some(id) = wavelet.file_stem().and_then(|s| s.to_str()) else {
                        continue;
                    };
                    (id.to_string(), wavelet.clone(), (p.clone(), mode))
                }
            };
            if let Some(shard) = self.shard.as_ref().filter(|s| !s.holds(&id)) {
                tracing::debug!(scene = %id, holder = shard.holder_of(&id), "another shard's scene");
                match crate::modes::read_header(&header.0, header.1) {
                    Ok(meta) => {
                        let info = self.other_shard_info(
                            &id,
                            &meta,
                            wavelet.is_file(),
                            &crate::modes::siblings_present(&wavelet),
                        );
                        self.other_shards.write().unwrap().insert(id, info);
                    }
                    Err(e) => failed.push((header.0.display().to_string(), e.to_string())),
                }
                continue;
            }
            failed.extend(self.load_scene(&id, &wavelet));
        }
        Ok(failed)
    }

    /// Loads (or reloads) scene `id` from its wavelet-mode file `path` and the sibling files of its
    /// other modes, as [`Self::load_dir`] does for each (without `path`, from the siblings alone:
    /// a scene baked without the wavelet mode); returns the `(file, error)` pairs that failed.
    /// Sessions open on the scene keep what they opened; new ones see the reloaded scene.
    pub fn load_scene(&self, id: &str, path: &Path) -> Vec<(String, String)> {
        let mut failed = Vec::new();
        if !path.exists() {
            let (modes, unreadable) = ModeFiles::read_beside(path);
            let read = !modes.is_empty();
            failed.extend(unreadable);
            match self.insert_modes(id, modes) {
                Ok(_) => tracing::info!(scene = %id, "loaded scene without the wavelet mode"),
                // Every mode's file unreadable: `failed` says why.
                Err(_) if !read && !failed.is_empty() => {}
                Err(e) => {
                    tracing::error!(scene = %id, error = %e, "a mode's transport refused");
                    failed.push((path.display().to_string(), e));
                }
            }
            return failed;
        }
        match WaveletTransportFile::read(path) {
            Ok(f) => {
                tracing::info!(scene = %id, receivers = f.meta.receivers, mb = f.transport_bytes() as f64 / 1e6, "loaded scene");
                let (modes, unreadable) = ModeFiles::read_beside(path);
                failed.extend(unreadable);
                if let Err(e) = self.insert_scene(id, f, modes) {
                    tracing::error!(scene = %id, error = %e, "a mode's transport refused");
                    failed.push((path.display().to_string(), e));
                }
            }
            Err(e) => {
                tracing::error!(file = %path.display(), error = %e, "skipping unreadable transport file");
                failed.push((path.display().to_string(), e.to_string()));
            }
        }
        failed
    }

    /// Adds (or replaces) scene `id`, on the GPU when the server has one and the scene fits, with
    /// the other modes in `modes`. Blocking: the upload copies the whole transport. A mode's
    /// transport that does not match `file` is refused (the scene is added without that mode).
    pub fn insert_scene(
        &self,
        id: &str,
        file: WaveletTransportFile,
        modes: ModeFiles,
    ) -> Result<Arc<LoadedScene>, String> {
        let mut scene = LoadedScene::place(file, self.gpu.as_ref());
        let attached = scene.attach(modes);
        self.insert(id, scene, attached)
    }

    /// Adds `scene` as `id`; `attached` is whether all its modes were accepted.
    fn insert(
        &self,
        id: &str,
        scene: LoadedScene,
        attached: Result<(), String>,
    ) -> Result<Arc<LoadedScene>, String> {
        tracing::info!(scene = %id, modes = ?scene.modes(), "scene modes");
        let scene = Arc::new(scene);
        self.scenes
            .write()
            .unwrap()
            .insert(id.to_string(), scene.clone());
        attached.map(|()| scene)
    }

    /// [`Self::insert_scene`] of a scene baked without the wavelet mode, from its other modes'
    /// files alone ([`LoadedScene::place_modes`]); an error when `modes` holds none (nothing is
    /// added) or one is refused (the scene is added without it).
    pub fn insert_modes(&self, id: &str, modes: ModeFiles) -> Result<Arc<LoadedScene>, String> {
        let (scene, attached) = LoadedScene::place_modes(modes, self.gpu.as_ref())
            .ok_or("no transport file of any mode: bake the scene (relight bake)")?;
        self.insert(id, scene, attached)
    }

    /// Projects each served scene's default environment (or its first) onto the scene's basis at
    /// rotation 0, into the environment library's caches, and for a scene with the SH mode onto
    /// its SH basis too (a session resolves both when its lighting is set): the first session of a
    /// scene no longer waits for its environment's sample positions and projections. On
    /// 2026-12-20 the Haar projection of the demo's took about 130 ms, which edits queued behind
    /// (a cold server's first 15 s of one steady session had p99 77-83 ms, a warm one's 29-44); on
    /// 2026-12-24 the first `set_lighting` still spent 43-47 ms on the SH projection. `serve`
    /// runs it on a background thread at start.
    pub fn warm_environments(&self) {
        let wanted: Vec<(String, Arc<LoadedScene>)> = self
            .scenes
            .read()
            .unwrap()
            .values()
            .filter_map(|s| {
                let meta = &s.file.meta;
                let name = meta
                    .default_environment
                    .clone()
                    .or_else(|| meta.environments.first().cloned())?;
                Some((name, s.clone()))
            })
            .collect();
        for (name, scene) in wanted {
            if !self.environments.contains(&name) {
                continue;
            }
            let Ok(layout) = protocol::CubemapLayout::new(scene.file.meta.resolution) else {
                continue;
            };
            let start = std::time::Instant::now();
            let projected = self
                .environments
                .projected(&name, layout, 0.0)
                .map(|_| ())
                .and_then(|()| match &scene.sh {
                    Some(sh) => sh
                        .environment(&name, 0.0, 0.0, &self.environments)
                        .map(|_| ()),
                    None => Ok(()),
                });
            match projected {
                Ok(()) => {
                    tracing::info!(environment = %name, resolution = layout.resolution(), sh = scene.sh.is_some(), ms = start.elapsed().as_secs_f64() * 1e3, "environment projected")
                }
                Err(e) => {
                    tracing::warn!(environment = %name, error = %e, "environment not projected")
                }
            }
        }
    }

    /// Reads or builds, on a background thread, every BRDF family the loaded triple-mode scenes
    /// can ask for, so that the first glossy request does not wait for its tables (seconds to a
    /// minute, once per basis and machine; the cache directory keeps them); then, where a triple
    /// scene or an SH scene with glossy matrices is loaded, integrates each family member's
    /// reflection parameterization at its default parameters (`FamilyLibrary::warm_members`), so
    /// that a session's first swap to a member does not wait half a second or more for it.
    /// `relight_brdf_families_warming` counts the families not yet through both.
    pub fn warm_families(self: &Arc<Self>) {
        let (layouts, members) = {
            let scenes = self.scenes.read().unwrap();
            let layouts: std::collections::BTreeSet<u32> = scenes
                .values()
                .filter_map(|s| s.lobe_table_resolution())
                .collect();
            // A mode may read the members' parameterizations without tables (the SH mode's
            // glossy path).
            let members = scenes.values().any(|s| s.reads_family_members());
            (layouts, members)
        };
        if layouts.is_empty() && !members {
            return;
        }
        let state = self.clone();
        use scenes::brdf::family::FamilyKind;
        // Phong last: its sharpest members take longest.
        let kinds = [FamilyKind::Ggx, FamilyKind::RoughPlastic, FamilyKind::Phong];
        let warming = &self.metrics.families_warming;
        // A family counts once per basis, its members with the last (or alone, without tables).
        warming.fetch_add(
            (layouts.len().max(1) * kinds.len()) as i64,
            Ordering::Relaxed,
        );
        // On the idle pool: the frames of open sessions come first. A request that needs a
        // family still being built waits for it (the build has every core the frames leave).
        // Every family's tables first (a triple request needs its family's), then the members'
        // parameterizations, which do not depend on the basis.
        std::thread::spawn(move || {
            crate::idle::run(|| {
                let last = layouts.len().saturating_sub(1);
                for (i, resolution) in layouts.into_iter().enumerate() {
                    let layout = protocol::CubemapLayout::new(resolution).expect("a loaded basis");
                    for kind in kinds {
                        if let Err(e) = state.families.family(kind, layout) {
                            tracing::error!(family = kind.name(), error = %e, "BRDF family unavailable");
                        }
                        if i < last {
                            state
                                .metrics
                                .families_warming
                                .fetch_sub(1, Ordering::Relaxed);
                        }
                    }
                }
                for kind in kinds {
                    let start = std::time::Instant::now();
                    let integrated = state.families.warm_members(kind);
                    tracing::info!(
                        family = kind.name(),
                        integrated,
                        seconds = start.elapsed().as_secs_f64(),
                        "BRDF family members' parameterizations ready"
                    );
                    state
                        .metrics
                        .families_warming
                        .fetch_sub(1, Ordering::Relaxed);
                }
            })
        });
    }

    pub(crate) fn sessions_changed(&self, by: i64) {
        self.metrics.sessions.fetch_add(by, Ordering::Relaxed);
    }

    pub(super) fn scene(&self, id: &str) -> Result<Arc<LoadedScene>, ApiError> {
        self.scenes.read().unwrap().get(id).cloned().ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                "unknown_scene",
                format!("no scene {id:?}"),
            )
        })
    }

    /// What `GET /v1/scenes` says of another shard's scene, from its file's header: backend
    /// `remote`, the note naming the member that serves it.
    fn other_shard_info(
        &self,
        id: &str,
        meta: &scenes::transport::TransportMeta,
        wavelet: bool,
        siblings: &[&str],
    ) -> SceneInfo {
        // The material families the modes that swap materials choose from.
        let swaps = siblings
            .iter()
            .any(|m| crate::modes::MATERIAL_MODES.contains(m));
        let modes = (wavelet.then_some(crate::render::WAVELET).into_iter())
            .chain(siblings.iter().copied())
            .map(String::from)
            .collect();
        SceneInfo {
            id: id.to_string(),
            name: meta.scene.clone(),
            receiver_kind: match meta.receiver_kind {
                ReceiverKind::Vertices => "vertices",
                ReceiverKind::Pixels => "pixels",
            }
            .to_string(),
            receivers: meta.receivers,
            basis_resolution: meta.resolution,
            modes,
            sh_order: None,
            pending_modes: Vec::new(),
            material_families: if swaps {
                Self::family_infos()
            } else {
                Default::default()
            },
            materials: meta
                .materials
                .iter()
                .map(|(k, m)| (k.clone(), serde_json::to_value(m).unwrap_or_default()))
                .collect(),
            cameras: meta.cameras.clone(),
            default_camera: meta.default_camera.clone(),
            bounds: None,
            environments: self.environments.names(),
            default_environment: meta.default_environment.clone(),
            transport_bytes: 0,
            backend: "remote".to_string(),
            gpu_bytes: 0,
            backend_note: self
                .shard
                .as_ref()
                .map(|c| format!("served by the router's member {}", c.holder_of(id))),
        }
    }

    /// The material families of the modes that swap materials (the triple mode's library; the
    /// in–out mode takes the members its factors represent), as scene infos list them.
    fn family_infos() -> BTreeMap<String, protocol::api::MaterialFamilyInfo> {
        FamilyLibrary::specs()
            .into_iter()
            .map(|f| {
                (
                    f.kind.name().to_string(),
                    protocol::api::MaterialFamilyInfo {
                        parameter: f.kind.parameter().to_string(),
                        grid: f.grid,
                    },
                )
            })
            .collect()
    }

    pub(crate) fn info(&self, id: &str, scene: &LoadedScene) -> SceneInfo {
        let f = &scene.file;
        SceneInfo {
            id: id.to_string(),
            name: f.meta.scene.clone(),
            receiver_kind: match f.meta.receiver_kind {
                ReceiverKind::Vertices => "vertices",
                ReceiverKind::Pixels => "pixels",
            }
            .to_string(),
            receivers: f.meta.receivers,
            basis_resolution: f.meta.resolution,
            modes: scene.modes(),
            sh_order: scene.sh.as_ref().map(|sh| sh.order()),
            pending_modes: self
                .pending_modes
                .read()
                .unwrap()
                .get(id)
                .cloned()
                .unwrap_or_default(),
            material_families: match scene.swaps_materials() {
                false => Default::default(),
                true => Self::family_infos(),
            },
            materials: f
                .meta
                .materials
                .iter()
                .map(|(k, m)| (k.clone(), serde_json::to_value(m).unwrap_or_default()))
                .collect(),
            cameras: f.meta.cameras.clone(),
            default_camera: f.meta.default_camera.clone(),
            bounds: scene.bounds,
            environments: self.environments.names(),
            default_environment: f.meta.default_environment.clone(),
            transport_bytes: f.transport_bytes() as u64,
            backend: scene.backend().to_string(),
            gpu_bytes: scene.gpu.as_ref().map_or(0, |g| g.reserved_bytes()),
            backend_note: scene.backend_note(),
        }
    }
}
