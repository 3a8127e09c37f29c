//! One frame, from a request to pixels: the pipeline the CLI and the HTTP API share, so that the same
//! request gives the same pixels through either.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::api::{Background, ImageFormat, LightingSpec, OutputSpec, ViewSpec, MAX_IMAGE_SIDE};
use protocol::environment::{CubemapSampling, EnvironmentTransform, PaddedImage};
use protocol::{Camera, CubemapLayout, LatLongImage, SparseLighting};
use scenes::transport::ReceiverGeometry;
use scenes::wavelet::WaveletTransportFile;

use crate::background::{Backdrop, BackdropCache};
use crate::encode::{encode, encode_srgb8, EncodeError};
use crate::evaluate::RelightError;
use crate::gpu::{GpuContext, GpuFrame, GpuPixels, GpuScene};
use crate::lighting::ProjectedEnvironment;
use crate::raster::{
    rasterize, rasterize_through, Frame, RasterCache, RasterMesh, Samples, SharedViews,
};
use crate::sh::ShScene;
use crate::tonemap::{self, Display};
use crate::triple::gpu::GpuTriple;
use crate::triple::materials::{parse_overrides, FamilyLibrary, MaterialError};
use crate::triple::scene::{FrameMaterials, TripleCache, TripleScene};
use crate::wavelet::relight;

/// Why a frame could not be made. Each case maps to its own API error code.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No environment of that name.
    #[error("unknown environment {0:?}")]
    UnknownEnvironment(String),
    /// The environment file could not be loaded.
    #[error("environment {name:?} could not be loaded: {message}")]
    EnvironmentUnavailable { name: String, message: String },
    /// Rotation, exposure or term count out of range.
    #[error("invalid environment parameters: {0}")]
    InvalidEnvironmentParameters(String),
    /// No camera preset of that name.
    #[error("unknown camera preset {0:?}")]
    UnknownCamera(String),
    /// The image is larger than the server allows.
    #[error("image {width}x{height} exceeds the limit of {max} pixels a side")]
    ImageTooLarge { width: u32, height: u32, max: u32 },
    /// The request asks for something the scene's relighting mode cannot do.
    #[error("{0}")]
    UnsupportedForMode(String),
    /// The camera or image size is unusable.
    #[error("invalid view: {0}")]
    InvalidView(String),
    /// The lighting is invalid for the scene.
    #[error(transparent)]
    Lighting(#[from] RelightError),
    /// An output parameter is out of range.
    #[error("invalid output: {0}")]
    InvalidOutput(String),
    /// The encoder failed.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// No relighting mode of that name exists.
    #[error("unknown mode {0:?} (modes: wavelet, triple, sh, inout)")]
    UnknownMode(String),
    /// The scene was not baked for the mode.
    #[error("the scene was not baked for the {mode} mode (its modes: {available})")]
    ModeNotBaked { mode: String, available: String },
    /// A material the request names or gives.
    #[error(transparent)]
    Material(#[from] MaterialError),
    /// SH lighting coefficients that are invalid.
    #[error("invalid SH lighting: {0}")]
    ShLighting(#[from] protocol::sh::ShError),
}

/// Named environment maps, loaded on first use and kept.
#[derive(Debug, Default)]
pub struct EnvironmentLibrary {
    paths: BTreeMap<String, PathBuf>,
    loaded: Mutex<HashMap<String, Arc<LatLongImage>>>,
    /// Recent projections by (name, rotation bits, resolution), at exposure 0: an exposure change is
    /// a scale of the coefficients ([`crate::lighting::scaled`]).
    projected: Mutex<HashMap<ProjectionKey, Arc<ProjectedEnvironment>>>,
    /// Sample positions by (resolution, image width, image height): with them a new rotation costs
    /// one bilinear lookup per sample.
    samplings: Mutex<HashMap<(u32, u32, u32), Arc<CubemapSampling>>>,
    /// Each loaded environment laid out for sampling.
    padded: Mutex<HashMap<String, Arc<PaddedImage>>>,
}

/// Environment name, rotation bits, basis resolution.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct ProjectionKey(String, u32, u32);

impl ProjectionKey {
    fn new(name: &str, layout: protocol::CubemapLayout, rotation_deg: f32) -> Self {
        Self(
            name.to_string(),
            rotation_deg.to_bits(),
            layout.resolution(),
        )
    }
}

/// Projections kept before the cache is cleared.
const PROJECTION_CACHE: usize = 64;
/// Sample sets kept before that cache is cleared (a few megabytes each).
const SAMPLING_CACHE: usize = 8;

impl EnvironmentLibrary {
    /// A library of `name → file` entries.
    pub fn new(paths: BTreeMap<String, PathBuf>) -> Self {
        Self {
            paths,
            ..Self::default()
        }
    }

    /// Every `.exr` and `.hdr` file in `dir`, named by file stem.
    pub fn from_dir(dir: &std::path::Path) -> std::io::Result<Self> {
        let mut paths = BTreeMap::new();
        for entry in std::fs::read_dir(dir)? {
            let p = entry?.path();
            let ext = p
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            if matches!(ext.as_deref(), Some("exr" | "hdr")) {
                if let Some(stem) = p.file_stem().and_then(|s| s.to_str()) {
                    paths.insert(stem.to_string(), p.clone());
                }
            }
        }
        Ok(Self::new(paths))
    }

    /// Names, sorted.
    pub fn names(&self) -> Vec<String> {
        let mut names: std::collections::BTreeSet<String> = self.paths.keys().cloned().collect();
        names.extend(self.loaded.lock().unwrap().keys().cloned());
        names.into_iter().collect()
    }

    /// Whether `name` is a bundled or uploaded environment.
    pub fn contains(&self, name: &str) -> bool {
        self.paths.contains_key(name) || self.loaded.lock().unwrap().contains_key(name)
    }

    /// Environments held in memory without a file (uploads).
    pub fn uploaded(&self) -> usize {
        let loaded = self.loaded.lock().unwrap();
        loaded
            .keys()
            .filter(|k| !self.paths.contains_key(*k))
            .count()
    }

    /// Adds (or replaces) an in-memory environment.
    pub fn insert(&self, name: &str, image: LatLongImage) {
        self.loaded
            .lock()
            .unwrap()
            .insert(name.to_string(), Arc::new(image));
        self.projected.lock().unwrap().retain(|k, _| k.0 != name);
        self.padded.lock().unwrap().remove(name);
    }

    /// The named environment projected onto `layout` at `rotation_deg` and exposure 0, cached.
    pub fn projected(
        &self,
        name: &str,
        layout: protocol::CubemapLayout,
        rotation_deg: f32,
    ) -> Result<Arc<ProjectedEnvironment>, RenderError> {
        let key = ProjectionKey::new(name, layout, rotation_deg);
        if let Some(p) = self.projected.lock().unwrap().get(&key) {
            return Ok(p.clone());
        }
        let env = self.padded(name)?;
        let (width, height) = env.size();
        let sampling = self.sampling(layout, width, height);
        let p = Arc::new(ProjectedEnvironment::with_sampling(
            &env,
            &sampling,
            EnvironmentTransform {
                rotation_deg,
                exposure_ev: 0.0,
            },
        ));
        let mut cache = self.projected.lock().unwrap();
        if cache.len() >= PROJECTION_CACHE {
            cache.clear();
        }
        cache.insert(key, p.clone());
        Ok(p)
    }

    /// Whether the named environment's projection onto `layout` at `rotation_deg` is cached (what
    /// [`crate::http::AppState::warm_environments`] leaves behind).
    pub fn is_projected(
        &self,
        name: &str,
        layout: protocol::CubemapLayout,
        rotation_deg: f32,
    ) -> bool {
        let key = ProjectionKey::new(name, layout, rotation_deg);
        self.projected.lock().unwrap().contains_key(&key)
    }

    /// The named environment laid out for sampling, cached.
    fn padded(&self, name: &str) -> Result<Arc<PaddedImage>, RenderError> {
        if let Some(p) = self.padded.lock().unwrap().get(name) {
            return Ok(p.clone());
        }
        let image = self.get(name)?;
        let p = Arc::new(PaddedImage::new(&image));
        self.padded
            .lock()
            .unwrap()
            .insert(name.to_string(), p.clone());
        Ok(p)
    }

    /// The sample positions of `layout`'s texels in `width × height` images, cached.
    fn sampling(
        &self,
        layout: protocol::CubemapLayout,
        width: u32,
        height: u32,
    ) -> Arc<CubemapSampling> {
        let key = (layout.resolution(), width, height);
        if let Some(s) = self.samplings.lock().unwrap().get(&key) {
            return s.clone();
        }
        let s = Arc::new(CubemapSampling::new(layout, width, height, 0));
        let mut cache = self.samplings.lock().unwrap();
        if cache.len() >= SAMPLING_CACHE {
            cache.clear();
        }
        cache.insert(key, s.clone());
        s
    }

    /// The named environment.
    pub fn get(&self, name: &str) -> Result<Arc<LatLongImage>, RenderError> {
        if let Some(img) = self.loaded.lock().unwrap().get(name) {
            return Ok(img.clone());
        }
        let path = self
            .paths
            .get(name)
            .ok_or_else(|| RenderError::UnknownEnvironment(name.to_string()))?;
        let img = scenes::load_environment(path)
            .map_err(|e| RenderError::EnvironmentUnavailable {
                name: name.to_string(),
                message: e.to_string(),
            })?
            .image;
        let img = Arc::new(img);
        self.loaded
            .lock()
            .unwrap()
            .insert(name.to_string(), img.clone());
        Ok(img)
    }
}

/// Per-frame limits a server enforces (the CLI uses the defaults, the protocol's maxima).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameLimits {
    /// Most lighting terms one frame may use.
    pub max_terms: usize,
    /// Largest image side, pixels (at most [`MAX_IMAGE_SIDE`]).
    pub max_image_side: u32,
}

impl Default for FrameLimits {
    fn default() -> Self {
        Self {
            max_terms: protocol::lighting::MAX_LIGHTING_TERMS,
            max_image_side: MAX_IMAGE_SIDE,
        }
    }
}

/// A scene as a server holds it: the transport file (always: the CPU path serves it when the GPU
/// cannot) and, when the server has a GPU and the scene fits it, its copy on the device.
#[derive(Debug)]
pub struct LoadedScene {
    /// The transport, geometry and metadata: the wavelet mode's file, or for a scene baked
    /// without that mode ([`Self::wavelet`] false), a host of its other modes' header and
    /// receivers with no matrix ([`ModeFiles::host`]).
    pub file: Arc<WaveletTransportFile>,
    /// Whether the scene was baked for the wavelet mode (its file is [`Self::file`]).
    pub wavelet: bool,
    /// The scene on the GPU.
    pub gpu: Option<GpuScene>,
    /// Why the scene is on the CPU although a GPU was offered.
    pub refused: Option<String>,
    /// The triple-product mode's transport, when the scene was baked for it.
    pub triple: Option<TripleScene>,
    /// The SH mode's transport, when the scene was baked for it.
    pub sh: Option<ShScene>,
    /// The in–out mode's transport, when the scene was baked for it.
    pub inout: Option<crate::inout::InOutScene>,
    /// The world box around the receivers of a vertex scene (`None` for pixel receivers), found
    /// once at load for `SceneInfo::bounds`.
    pub bounds: Option<protocol::api::Bounds>,
    /// The views more than one frame of this scene needed (a preset, every new session's first
    /// view), their visibility shared by every client: frames of the scene's meshes from those
    /// cameras are only shaded. Up to [`SHARED_VIEW_BYTES`].
    pub views: SharedViews,
}

/// The shared views' budget per scene: about 20 views at 512², or 5 at 1024², of the demo.
pub const SHARED_VIEW_BYTES: usize = 128 << 20;

/// The transports of a scene's other modes, read beside its wavelet transport.
#[derive(Debug, Default)]
pub struct ModeFiles {
    /// The triple-product mode's (`STEM.triple.rlt`).
    pub triple: Option<scenes::triple::TripleTransportFile>,
    /// The SH mode's (`STEM.sh.rlt`).
    pub sh: Option<scenes::sh::ShTransportFile>,
    /// The in–out mode's (`STEM.inout.rlt`).
    pub inout: Option<scenes::inout::InOutTransportFile>,
}

impl ModeFiles {
    /// The triple-product mode's transport only.
    pub fn triple(triple: scenes::triple::TripleTransportFile) -> Self {
        Self {
            triple: Some(triple),
            ..Self::default()
        }
    }
}

/// The wavelet mode's name: fixed materials, the transport file's matrix.
pub const WAVELET: &str = "wavelet";
/// The triple-product mode's name: swappable glossy materials, any view.
pub const TRIPLE: &str = "triple";
/// The SH mode's name: spherical-harmonic PRT (materials baked in, the low-frequency baseline).
pub const SH: &str = "sh";
/// The in–out mode's name: BRDF in–out factorization (glossy, any view, the view the cheap change).
pub const INOUT: &str = "inout";

/// Which mode renders a frame, with its run-time parameters.
#[derive(Clone)]
pub enum FrameMode {
    /// The wavelet mode (materials as baked).
    Wavelet,
    /// The triple-product mode with these materials; `cache` carries the lighting products and
    /// lobe selection from frame to frame (a session's; a fresh one for a single request).
    Triple {
        /// Per scene material.
        materials: FrameMaterials,
        /// Kept between the frames of one session.
        cache: Arc<Mutex<TripleCache>>,
    },
    /// The SH mode; `lighting` is the frame's SH lighting when its source was a named
    /// environment or SH coefficients (`None`: the SH projection of the frame's Haar lighting).
    Sh {
        /// SH lighting that replaces the projection of the Haar lighting.
        lighting: Option<Arc<protocol::sh::ShLighting>>,
        /// The glossy path's materials (per scene material, name order), when the frame takes
        /// it ([`crate::sh::ShScene::glossy_materials`]); `None`: the diffuse transfer.
        glossy: Option<Arc<Vec<Arc<crate::sh::glossy::GlossyMaterial>>>>,
    },
    /// The in–out mode with these outgoing factors per scene material (name order; overrides
    /// projected onto the baked incoming factors, [`crate::inout::InOutScene::materials`]).
    InOut {
        /// Per scene material.
        materials: Arc<Vec<Arc<crate::inout::ViewFactors>>>,
    },
}

impl FrameMode {
    /// The mode's wire name.
    pub fn name(&self) -> &'static str {
        match self {
            FrameMode::Wavelet => WAVELET,
            FrameMode::Triple { .. } => TRIPLE,
            FrameMode::Sh { .. } => SH,
            FrameMode::InOut { .. } => INOUT,
        }
    }

    /// The mode with the frame's SH lighting set (the SH mode only; other modes are returned as
    /// they are).
    pub fn with_sh_lighting(&self, lighting: Option<Arc<protocol::sh::ShLighting>>) -> FrameMode {
        match self {
            FrameMode::Sh { glossy, .. } => FrameMode::Sh {
                lighting,
                glossy: glossy.clone(),
            },
            other => other.clone(),
        }
    }
}

/// The world box around a vertex transport's receivers; `None` for pixel receivers.
fn bounds_of(file: &WaveletTransportFile) -> Option<protocol::api::Bounds> {
    match &file.geometry {
        ReceiverGeometry::Vertices { positions, .. } => protocol::api::Bounds::of(positions),
        ReceiverGeometry::Pixels { .. } => None,
    }
}

impl LoadedScene {
    /// A scene served by the CPU evaluator only.
    pub fn cpu(file: impl Into<Arc<WaveletTransportFile>>) -> Self {
        let file = file.into();
        Self {
            bounds: bounds_of(&file),
            file,
            wavelet: true,
            gpu: None,
            refused: None,
            triple: None,
            sh: None,
            inout: None,
            views: SharedViews::new(SHARED_VIEW_BYTES),
        }
    }

    /// A scene baked without the wavelet mode, from its other modes' `files` alone: [`Self::place`]
    /// of the host made from the first of them ([`ModeFiles::host`]), then [`Self::attach`] of all
    /// (whose refusal, of a mode that does not match the others, comes back beside the scene).
    /// `None` when `files` holds no transport.
    pub fn place_modes(
        files: ModeFiles,
        gpu: Option<&Arc<GpuContext>>,
    ) -> Option<(Self, Result<(), String>)> {
        let mut scene = Self::place(files.host()?, gpu);
        scene.wavelet = false;
        let attached = scene.attach(files);
        Some((scene, attached))
    }

    /// Adds the other modes' transports; each that does not match the wavelet transport is
    /// refused with its reason (the scene keeps the modes that were accepted).
    pub fn attach(&mut self, files: ModeFiles) -> Result<(), String> {
        let mut refused = Vec::new();
        if let Some(t) = files.triple {
            if let Err(e) = self.attach_triple(t) {
                refused.push(e);
            }
        }
        if let Some(t) = files.sh {
            if let Err(e) = self.attach_sh(t) {
                refused.push(e);
            }
        }
        if let Some(t) = files.inout {
            if let Err(e) = self.attach_inout(t) {
                refused.push(e);
            }
        }
        match refused.is_empty() {
            true => Ok(()),
            false => Err(refused.join("; ")),
        }
    }

    /// Adds the SH mode's transport, which must be of the same scene and basis as the wavelet
    /// mode's, and of the same receivers for pixels (vertex receivers may be another mesh of the
    /// scene, as an adaptively refined wavelet bake's is: the SH mode then stays on the CPU).
    pub fn attach_sh(&mut self, sh: scenes::sh::ShTransportFile) -> Result<(), String> {
        let (w, t) = (&self.file.meta, &sh.meta);
        if w.scene_hash != t.scene_hash {
            return Err(format!(
                "SH transport of scene {:?} (hash {}) does not match the wavelet transport's scene {:?} (hash {})",
                t.scene, t.scene_hash, w.scene, w.scene_hash
            ));
        }
        if w.resolution != t.resolution {
            return Err(format!(
                "SH transport integrated on 6×{}², the wavelet basis is 6×{}²",
                t.resolution, w.resolution
            ));
        }
        // Vertex receivers may differ (the wavelet bake may be refined adaptively): the SH mode
        // then rasterizes its own mesh, on the CPU. Pixel receivers must be the same camera's.
        let same = sh.geometry == self.file.geometry;
        if !same && !matches!(sh.geometry, ReceiverGeometry::Vertices { .. }) {
            return Err("SH transport of another camera than the wavelet transport's".into());
        }
        if !same && !matches!(self.file.geometry, ReceiverGeometry::Vertices { .. }) {
            return Err("SH transport of vertices for a pixel-receiver scene".into());
        }
        let mut scene = ShScene::new(sh);
        if let (Some(gpu), true) = (&self.gpu, same) {
            match crate::sh::gpu::GpuSh::upload(gpu.context(), &scene.file) {
                Ok(t) => {
                    tracing::info!(scene = %self.file.meta.scene, gpu_mb = t.bytes() as f64 / 1e6, dispatches = t.chunks(), "SH mode on the GPU");
                    scene.gpu = Some(t);
                }
                Err(e) => {
                    tracing::warn!(scene = %self.file.meta.scene, error = %e, "SH mode stays on the CPU")
                }
            }
        }
        // The glossy path rasterizes the SH bake's own mesh, so it needs no same geometry. (Glossy
        // matrices come with vertex receivers only: the file reader refuses them for pixels.)
        if let (
            Some(gpu),
            Some(glossy),
            ReceiverGeometry::Vertices {
                positions,
                normals,
                triangles,
            },
        ) = (&self.gpu, &scene.file.glossy, &scene.file.geometry)
        {
            match crate::sh::glossy_gpu::GpuShGlossy::upload(
                gpu.context(),
                glossy,
                positions,
                normals,
                triangles,
            ) {
                Ok(g) => {
                    tracing::info!(scene = %self.file.meta.scene, gpu_mb = g.bytes() as f64 / 1e6, dispatches = g.chunks(), "SH glossy path on the GPU");
                    scene.gpu_glossy = Some(g);
                }
                Err(e) => {
                    tracing::warn!(scene = %self.file.meta.scene, error = %e, "SH glossy path stays on the CPU")
                }
            }
        }
        self.sh = Some(scene);
        Ok(())
    }

    /// Adds the in–out mode's transport, which must be of the same scene and basis as the wavelet
    /// mode's (its mesh is its own, as the triple mode's is: the wavelet bake may be refined).
    pub fn attach_inout(&mut self, inout: scenes::inout::InOutTransportFile) -> Result<(), String> {
        let (w, t) = (&self.file.meta, &inout.meta);
        if w.scene_hash != t.scene_hash {
            return Err(format!(
                "in–out transport of scene {:?} (hash {}) does not match the wavelet transport's scene {:?} (hash {})",
                t.scene, t.scene_hash, w.scene, w.scene_hash
            ));
        }
        if w.resolution != t.resolution {
            return Err(format!(
                "in–out basis 6×{}² differs from the wavelet basis 6×{}²",
                t.resolution, w.resolution
            ));
        }
        let mut scene = crate::inout::InOutScene::new(inout);
        let vertices = w.receiver_kind == scenes::transport::ReceiverKind::Vertices;
        if let (Some(gpu), true) = (&self.gpu, vertices) {
            match crate::inout::gpu::GpuInOut::upload(gpu.context(), &scene.file) {
                Ok(t) => {
                    tracing::info!(scene = %self.file.meta.scene, gpu_mb = t.bytes() as f64 / 1e6, "in–out mode on the GPU");
                    scene.gpu = Some(t);
                }
                Err(e) => {
                    tracing::warn!(scene = %self.file.meta.scene, error = %e, "in–out mode stays on the CPU")
                }
            }
        }
        self.inout = Some(scene);
        Ok(())
    }

    /// Adds the triple-product mode's transport, which must be of the same scene, geometry and
    /// basis as the wavelet mode's.
    pub fn attach_triple(
        &mut self,
        triple: scenes::triple::TripleTransportFile,
    ) -> Result<(), String> {
        let (w, t) = (&self.file.meta, &triple.meta);
        if w.scene_hash != t.scene_hash {
            return Err(format!(
                "triple-product transport of scene {:?} (hash {}) does not match the wavelet transport's scene {:?} (hash {})",
                t.scene, t.scene_hash, w.scene, w.scene_hash
            ));
        }
        if w.resolution != t.resolution {
            return Err(format!(
                "triple-product basis 6×{}² differs from the wavelet basis 6×{}²",
                t.resolution, w.resolution
            ));
        }
        if w.receiver_kind != scenes::transport::ReceiverKind::Vertices {
            return Err("the triple-product mode needs a vertex-receiver scene".into());
        }
        let mut scene = TripleScene::new(triple);
        if let Some(gpu) = &self.gpu {
            let f = &scene.file;
            match GpuTriple::upload(gpu.context(), &f.visibility, &f.positions, &f.triangles) {
                Ok(t) => {
                    tracing::info!(scene = %self.file.meta.scene, gpu_mb = t.bytes() as f64 / 1e6, product_slots = t.capacity(), "triple-product mode on the GPU");
                    scene.gpu = Some(t);
                }
                Err(e) => {
                    tracing::warn!(scene = %self.file.meta.scene, error = %e, "triple-product mode stays on the CPU")
                }
            }
        }
        self.triple = Some(scene);
        Ok(())
    }

    /// The modes the scene was baked for.
    pub fn modes(&self) -> Vec<String> {
        let mut modes = Vec::new();
        if self.wavelet {
            modes.push(WAVELET.to_string());
        }
        if self.triple.is_some() {
            modes.push(TRIPLE.to_string());
        }
        if self.sh.is_some() {
            modes.push(SH.to_string());
        }
        if self.inout.is_some() {
            modes.push(INOUT.to_string());
        }
        modes
    }

    /// The mode of a request or session that names none: the wavelet mode, or for a scene baked
    /// without it, the first it lists.
    pub fn default_mode(&self) -> &'static str {
        match (self.wavelet, &self.triple, &self.sh) {
            (true, _, _) => WAVELET,
            (false, Some(_), _) => TRIPLE,
            (false, None, Some(_)) => SH,
            (false, None, None) => INOUT,
        }
    }

    /// Whether a mode of the scene swaps materials from the material families
    /// ([`crate::modes::MATERIAL_MODES`]): its info then lists them.
    pub fn swaps_materials(&self) -> bool {
        self.modes()
            .iter()
            .any(|m| crate::modes::MATERIAL_MODES.contains(&m.as_str()))
    }

    /// The basis resolution (face side) the scene's BRDF lobe tables are read on, where a mode
    /// reads them (the triple-product mode's).
    pub fn lobe_table_resolution(&self) -> Option<u32> {
        self.triple
            .as_ref()
            .map(|t| t.file.visibility.layout.resolution())
    }

    /// Whether a mode of the scene reads the family members' reflection parameterizations (the
    /// triple-product mode, and the SH mode's glossy path, which has no tables).
    pub fn reads_family_members(&self) -> bool {
        self.triple.is_some() || self.sh.as_ref().is_some_and(|sh| sh.file.glossy.is_some())
    }

    /// The SH mode's transport, or the error that says the scene was not baked for it.
    pub fn sh_scene(&self) -> Result<&ShScene, RenderError> {
        self.sh.as_ref().ok_or_else(|| RenderError::ModeNotBaked {
            mode: SH.into(),
            available: self.modes().join(", "),
        })
    }

    /// The in–out mode's transport, or the error that says the scene was not baked for it.
    pub fn inout_scene(&self) -> Result<&crate::inout::InOutScene, RenderError> {
        self.inout
            .as_ref()
            .ok_or_else(|| RenderError::ModeNotBaked {
                mode: INOUT.into(),
                available: self.modes().join(", "),
            })
    }

    /// The triple-product mode's transport, or the error that says the scene was not baked for it.
    fn triple_scene(&self) -> Result<&TripleScene, RenderError> {
        self.triple
            .as_ref()
            .ok_or_else(|| RenderError::ModeNotBaked {
                mode: TRIPLE.into(),
                available: self.modes().join(", "),
            })
    }

    /// The mode a request names (default: [`Self::default_mode`]), with its material overrides
    /// (an object from the scene's material names to materials, see
    /// [`crate::triple::materials`]); `cache` is the session's (`None`: a fresh one).
    pub fn frame_mode(
        &self,
        mode: Option<&str>,
        material: Option<&serde_json::Value>,
        library: &FamilyLibrary,
        cache: Option<Arc<Mutex<TripleCache>>>,
    ) -> Result<FrameMode, RenderError> {
        match mode.unwrap_or(self.default_mode()) {
            WAVELET => {
                if !self.wavelet {
                    return Err(RenderError::ModeNotBaked {
                        mode: WAVELET.into(),
                        available: self.modes().join(", "),
                    });
                }
                if material.is_some() {
                    return Err(RenderError::UnsupportedForMode("the wavelet mode bakes materials into the transport; no material parameter can change at run time (the triple mode can)".into()));
                }
                Ok(FrameMode::Wavelet)
            }
            TRIPLE => {
                let triple = self.triple_scene()?;
                let overrides = match material {
                    None => Default::default(),
                    Some(v) => parse_overrides(v, triple.baked_materials())?,
                };
                Ok(FrameMode::Triple {
                    materials: triple.materials(&overrides, library)?,
                    cache: cache.unwrap_or_default(),
                })
            }
            SH => {
                let sh = self.sh_scene()?;
                let overrides = match material {
                    None => Default::default(),
                    Some(_) if sh.file.glossy.is_none() => {
                        return Err(RenderError::UnsupportedForMode("this scene's SH transport has no glossy transfer matrices, so its materials are baked in; bake it with --glossy-order to swap them".into()));
                    }
                    Some(v) => parse_overrides(v, &sh.file.meta.materials)?,
                };
                Ok(FrameMode::Sh {
                    lighting: None,
                    glossy: sh.glossy_materials(&overrides, library),
                })
            }
            INOUT => {
                let inout = self.inout_scene()?;
                let overrides = match material {
                    None => Default::default(),
                    Some(v) => parse_overrides(v, inout.baked_materials())?,
                };
                Ok(FrameMode::InOut {
                    materials: inout.materials(&overrides)?,
                })
            }
            other => Err(RenderError::UnknownMode(other.to_string())),
        }
    }

    /// Uploads the scene to `gpu` when there is one; a scene that does not fit (memory budget,
    /// device limits) or a failed upload leaves it on the CPU, with the reason kept.
    pub fn place(
        file: impl Into<Arc<WaveletTransportFile>>,
        gpu: Option<&Arc<GpuContext>>,
    ) -> Self {
        let file = file.into();
        let Some(ctx) = gpu else {
            return Self::cpu(file);
        };
        match GpuScene::upload(ctx, &file) {
            Ok(scene) => {
                tracing::info!(scene = %file.meta.scene, gpu_mb = scene.bytes() as f64 / 1e6, "scene on the GPU");
                Self {
                    gpu: Some(scene),
                    ..Self::cpu(file)
                }
            }
            Err(e) => {
                tracing::warn!(scene = %file.meta.scene, error = %e, "scene stays on the CPU");
                Self {
                    refused: Some(e.to_string()),
                    ..Self::cpu(file)
                }
            }
        }
    }

    /// The GPU copy, while its device is usable.
    pub fn live_gpu(&self) -> Option<&GpuScene> {
        self.gpu.as_ref().filter(|g| g.context().lost().is_none())
    }

    /// `gpu` or `cpu`: where the next frame will be evaluated.
    pub fn backend(&self) -> &'static str {
        if self.live_gpu().is_some() {
            "gpu"
        } else {
            "cpu"
        }
    }

    /// The adapter the scene is on, or why it is on the CPU.
    pub fn backend_note(&self) -> Option<String> {
        match &self.gpu {
            Some(g) => Some(match g.context().lost() {
                None => g.context().adapter().name.clone(),
                Some(reason) => format!("GPU device lost ({reason}); serving from the CPU"),
            }),
            None => self.refused.clone(),
        }
    }
}

/// A frame ready for the encoder.
#[derive(Clone, Debug, PartialEq)]
pub enum FramePixels {
    /// Linear radiance composited over the background (opaque unless the background is
    /// transparent), with the display exposure multiplier measured before compositing.
    Linear {
        /// The frame.
        frame: Frame,
        /// Radiance multiplier of the 8-bit formats ([`crate::tonemap::exposure_scale`]).
        exposure: f32,
    },
    /// 8-bit sRGB RGBA rows (straight alpha), composited and tone mapped on the GPU.
    Srgb8 {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// `4 · width · height` bytes.
        rgba: Vec<u8>,
    },
}

impl FramePixels {
    /// Columns and rows.
    pub fn size(&self) -> (u32, u32) {
        match self {
            Self::Linear { frame, .. } => (frame.width, frame.height),
            Self::Srgb8 { width, height, .. } => (*width, *height),
        }
    }

    /// Encodes the frame for `output`.
    pub fn encode(&self, output: &OutputSpec) -> Result<Vec<u8>, EncodeError> {
        let alpha = output.background == Background::Transparent;
        match self {
            Self::Linear { frame, exposure } => encode(
                frame,
                output.format,
                output.quality,
                Display {
                    curve: output.tonemap,
                    scale: *exposure,
                },
                alpha,
            ),
            Self::Srgb8 {
                width,
                height,
                rgba,
            } => {
                if alpha || output.format == ImageFormat::Jpeg {
                    encode_srgb8(rgba, *width, *height, 4, output.format, output.quality)
                } else {
                    let rgb: Vec<u8> = rgba
                        .chunks_exact(4)
                        .flat_map(|p| [p[0], p[1], p[2]])
                        .collect();
                    encode_srgb8(&rgb, *width, *height, 3, output.format, output.quality)
                }
            }
        }
    }
}

/// The environment a lighting spec names, placed: what [`Background::Environment`] shows.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedEnvironment {
    /// Its name in the library.
    pub name: String,
    /// Rotation about +Y, degrees.
    pub rotation_deg: f32,
    /// Exposure, stops.
    pub exposure_ev: f32,
}

impl NamedEnvironment {
    /// The environment `spec` names, if it names one.
    pub fn of(spec: &LightingSpec) -> Option<Self> {
        match spec {
            LightingSpec::Environment {
                name,
                rotation_deg,
                exposure_ev,
                ..
            } => Some(Self {
                name: name.clone(),
                rotation_deg: *rotation_deg,
                exposure_ev: *exposure_ev,
            }),
            LightingSpec::Coefficients {
                backdrop: Some(b), ..
            }
            | LightingSpec::Sh {
                backdrop: Some(b), ..
            } => Some(Self {
                name: b.name.clone(),
                rotation_deg: b.rotation_deg,
                exposure_ev: b.exposure_ev,
            }),
            LightingSpec::Coefficients { .. } | LightingSpec::Sh { .. } => None,
        }
    }
}

/// Checks a session's backdrop: finite parameters, the exposure within ±64 stops (as a named
/// environment's lighting), and an environment the library has.
pub fn validate_backdrop(
    backdrop: &protocol::api::BackdropSpec,
    environments: &EnvironmentLibrary,
) -> Result<(), RenderError> {
    check_placement(backdrop.rotation_deg, backdrop.exposure_ev)?;
    if !environments.contains(&backdrop.name) {
        return Err(RenderError::UnknownEnvironment(backdrop.name.clone()));
    }
    Ok(())
}

/// An environment's rotation and exposure, as lighting and backdrops take them: finite, the
/// exposure within ±64 stops.
fn check_placement(rotation_deg: f32, exposure_ev: f32) -> Result<(), RenderError> {
    if !rotation_deg.is_finite() || !exposure_ev.is_finite() || exposure_ev.abs() > 64.0 {
        return Err(RenderError::InvalidEnvironmentParameters(
            "rotation_deg and exposure_ev must be finite, exposure within ±64".into(),
        ));
    }
    Ok(())
}

/// Whether `output`'s background shows what the lighting's Haar coefficients rebuild: the
/// `approximation` background, and the `environment` one when no environment is named.
pub fn backdrop_rebuilds_lighting(output: &OutputSpec, named: bool) -> bool {
    match output.background {
        Background::Black | Background::Transparent => false,
        Background::Environment => !named,
        Background::Approximation => true,
    }
}

/// The backdrop `output` asks for: the full environment when `named` is set and the background is
/// `environment`, otherwise what `lighting` reconstructs (or black, or nothing).
pub fn resolve_backdrop(
    output: &OutputSpec,
    named: Option<&NamedEnvironment>,
    lighting: &SparseLighting,
    environments: &EnvironmentLibrary,
) -> Result<Backdrop, RenderError> {
    Ok(match (output.background, named) {
        (Background::Transparent, _) => Backdrop::Transparent,
        (Background::Black, _) => Backdrop::Black,
        (Background::Environment, Some(env)) => Backdrop::Environment {
            image: environments.get(&env.name)?,
            rotation_deg: env.rotation_deg,
            scale: 2f32.powf(env.exposure_ev),
        },
        (Background::Environment | Background::Approximation, _) => {
            lighting
                .validate()
                .map_err(|e| RenderError::Lighting(e.into()))?;
            Backdrop::approximation(lighting)
        }
    })
}

/// Where the time of one frame went.
#[derive(Clone, Debug, Default)]
pub struct Timings {
    /// Environment projection and approximation.
    pub lighting: Duration,
    /// Sparse transport × lighting.
    pub evaluate: Duration,
    /// Rasterization (vertex receivers), the background and the exposure measurement.
    pub rasterize: Duration,
    /// Tone mapping and image encoding.
    pub encode: Duration,
    /// The frame was evaluated on the GPU.
    pub gpu: bool,
    /// Lighting coefficients written to the GPU for the frame (the delta against its frame slot).
    pub gpu_coefficients_uploaded: usize,
    /// The GPU failed this frame and the CPU rendered it instead: why.
    pub gpu_fallback: Option<String>,
}

/// Turns a lighting spec into validated-ready sparse lighting for `file`'s basis.
pub fn resolve_lighting(
    file: &WaveletTransportFile,
    spec: &LightingSpec,
    environments: &EnvironmentLibrary,
) -> Result<SparseLighting, RenderError> {
    match spec {
        LightingSpec::Coefficients { lighting, backdrop } => {
            if let Some(b) = backdrop {
                validate_backdrop(b, environments)?;
            }
            Ok(lighting.clone())
        }
        LightingSpec::Sh { lighting, backdrop } => {
            lighting.validate()?;
            if let Some(b) = backdrop {
                validate_backdrop(b, environments)?;
            }
            Ok(sh_on_cubemap(lighting, file.transport.layout))
        }
        LightingSpec::Environment {
            name,
            rotation_deg,
            exposure_ev,
            terms,
            weighting,
        } => {
            check_placement(*rotation_deg, *exposure_ev)?;
            if *terms as usize > protocol::lighting::MAX_LIGHTING_TERMS {
                return Err(RenderError::InvalidEnvironmentParameters(format!(
                    "terms {terms} exceeds {}",
                    protocol::lighting::MAX_LIGHTING_TERMS
                )));
            }
            let proj = environments.projected(name, file.transport.layout, *rotation_deg)?;
            let lighting = if *terms == 0 {
                proj.exact()
            } else {
                proj.approximate(*terms as usize, *weighting, Some(&file.column_weights()))
                    .expect("column weights have one entry per coefficient")
            };
            Ok(crate::lighting::scaled(lighting, 2f32.powf(*exposure_ev)))
        }
    }
}

/// SH lighting as Haar lighting of `layout`: its reconstruction at every texel centre,
/// transformed (every coefficient kept).
pub fn sh_on_cubemap(lighting: &protocol::sh::ShLighting, layout: CubemapLayout) -> SparseLighting {
    use rayon::prelude::*;
    let texels: Vec<[f32; 3]> = (0..layout.texel_count())
        .into_par_iter()
        .map(|t| {
            let d = layout.texel_direction(t);
            lighting.radiance([d.x as f64, d.y as f64, d.z as f64])
        })
        .collect();
    SparseLighting::from_dense(layout, &protocol::haar::forward_cubemap(layout, &texels))
}

/// The SH lighting a spec gives the SH mode of `scene` directly: a named environment projected in
/// full and turned by the SH rotation, or SH coefficients as given; `None` for Haar coefficients
/// (the frame projects its Haar lighting) or a scene without the SH mode. Call it after
/// [`resolve_lighting`] has checked the spec's parameters.
pub fn resolve_sh_lighting(
    scene: &LoadedScene,
    spec: &LightingSpec,
    environments: &EnvironmentLibrary,
) -> Result<Option<Arc<protocol::sh::ShLighting>>, RenderError> {
    let Some(sh) = &scene.sh else {
        return Ok(None);
    };
    Ok(match spec {
        LightingSpec::Coefficients { .. } => None,
        LightingSpec::Sh { lighting, .. } => {
            lighting.validate()?;
            Some(Arc::new(lighting.to_order(sh.order())))
        }
        LightingSpec::Environment {
            name,
            rotation_deg,
            exposure_ev,
            ..
        } => Some(Arc::new(sh.environment(
            name,
            *rotation_deg,
            *exposure_ev,
            environments,
        )?)),
    })
}

/// The camera a view asks for in `file`.
pub fn resolve_camera(
    file: &WaveletTransportFile,
    view: Option<&ViewSpec>,
    max_side: u32,
) -> Result<Camera, RenderError> {
    let camera = match (&file.geometry, view) {
        (ReceiverGeometry::Pixels { camera, .. }, None) => *camera,
        (
            ReceiverGeometry::Pixels { camera, .. },
            Some(ViewSpec::Preset {
                width: None,
                height: None,
                ..
            }),
        ) => *camera,
        (ReceiverGeometry::Pixels { .. }, Some(_)) => {
            return Err(RenderError::InvalidView(
                "this scene's transport is for one fixed camera and image size".into(),
            ))
        }
        (ReceiverGeometry::Vertices { .. }, Some(ViewSpec::Camera { camera })) => *camera,
        (ReceiverGeometry::Vertices { .. }, preset) => {
            let (name, w, h) = match preset {
                Some(ViewSpec::Preset {
                    name,
                    width,
                    height,
                }) => (Some(name.as_str()), *width, *height),
                _ => (None, None, None),
            };
            let name = name.or(file.meta.default_camera.as_deref());
            let mut cam = match name {
                Some(n) => *file
                    .meta
                    .cameras
                    .get(n)
                    .ok_or_else(|| RenderError::UnknownCamera(n.to_string()))?,
                None => *file.meta.cameras.values().next().ok_or_else(|| {
                    RenderError::InvalidView("the scene has no camera presets".into())
                })?,
            };
            cam.width = w.unwrap_or(cam.width);
            cam.height = h.unwrap_or(cam.height);
            cam
        }
    };
    let max = max_side.min(MAX_IMAGE_SIDE);
    if camera.width > max || camera.height > max {
        return Err(RenderError::ImageTooLarge {
            width: camera.width,
            height: camera.height,
            max,
        });
    }
    camera
        .validate(MAX_IMAGE_SIDE)
        .map_err(RenderError::InvalidView)?;
    Ok(camera)
}

/// Checks `lighting` against the scene's basis and the frame limits (its term count when the frame
/// evaluates it, `evaluated`), and resolves the camera.
fn check_frame(
    file: &WaveletTransportFile,
    lighting: &SparseLighting,
    evaluated: bool,
    view: Option<&ViewSpec>,
    limits: &FrameLimits,
) -> Result<Camera, RenderError> {
    let camera = resolve_camera(file, view, limits.max_image_side)?;
    if evaluated && lighting.terms.len() > limits.max_terms {
        return Err(RenderError::Lighting(RelightError::Lighting(
            protocol::LightingError::TooManyTerms {
                count: lighting.terms.len(),
                max: limits.max_terms,
            },
        )));
    }
    lighting
        .validate_for(file.transport.layout.resolution())
        .map_err(|e| RenderError::Lighting(e.into()))?;
    Ok(camera)
}

/// Renders a frame of `scene` for `output` over `backdrop`: on the GPU when the scene is there,
/// otherwise, or when the GPU fails the frame, on the CPU.
#[allow(clippy::too_many_arguments)]
pub fn render_pixels(
    scene: &LoadedScene,
    mode: &FrameMode,
    lighting: &SparseLighting,
    view: Option<&ViewSpec>,
    output: &OutputSpec,
    backdrop: &Backdrop,
    limits: &FrameLimits,
    cache: Option<&FrameCache>,
    timings: &mut Timings,
) -> Result<FramePixels, RenderError> {
    // The SH mode with its own SH lighting evaluates the Haar lighting only as a backdrop, at a
    // cost its order bounds, not its terms.
    let evaluated = !matches!(
        mode,
        FrameMode::Sh {
            lighting: Some(_),
            ..
        }
    );
    let camera = check_frame(&scene.file, lighting, evaluated, view, limits)?;
    if let FrameMode::Triple {
        materials,
        cache: products,
    } = mode
    {
        let triple = scene.triple_scene()?;
        let start = Instant::now();
        let eye = camera.frame().origin;
        let mut products = products.lock().unwrap();
        if let (Some(gpu), Some(gpu_triple)) = (scene.live_gpu(), &triple.gpu) {
            // The device rasterizes after the gather, so the frame cannot ask which vertices its
            // view reads: those that may face it (about half the bunny's from the front), the
            // same frame bit for bit (server/tests/gpu.rs).
            let facing = triple.facing(&camera, &mut products);
            let inputs = triple.inputs(materials, lighting, eye, &mut products, Some(&facing));
            let prepared = start.elapsed();
            if let Some(p) = gpu_or_fallback(
                gpu.render_triple(gpu_triple, &inputs, &camera, output, backdrop),
                prepared,
                &scene.file.meta.scene,
                "triple-product frame",
                timings,
            ) {
                return Ok(p);
            }
        }
        let f = &triple.file;
        let mesh = RasterMesh {
            positions: &f.positions,
            triangles: &f.triangles,
        };
        let setup = start.elapsed();
        // Only the vertices the frame's view reads (a third of the bunny's, from the front): the
        // same frame, from the products and gathers of what it sees.
        return Ok(mesh_pixels_reading(
            mesh,
            &camera,
            output,
            backdrop,
            (cache, &scene.views),
            timings,
            |read| {
                let start = Instant::now();
                let radiance =
                    triple.radiance_for(materials, lighting, eye, &mut products, Some(read));
                (radiance, setup + start.elapsed())
            },
        ));
    }
    if let FrameMode::InOut { materials } = mode {
        let inout = scene.inout_scene()?;
        let start = Instant::now();
        let eye = camera.frame().origin;
        if let (Some(gpu), Some(gpu_inout)) = (scene.live_gpu(), &inout.gpu) {
            let inputs = crate::inout::gpu::InOutInputs {
                lighting,
                materials,
                eye,
            };
            let prepared = start.elapsed();
            if let Some(p) = gpu_or_fallback(
                gpu.render_inout(gpu_inout, &inputs, &camera, output, backdrop),
                prepared,
                &scene.file.meta.scene,
                "in–out frame",
                timings,
            ) {
                return Ok(p);
            }
        }
        let radiance = inout.radiance(materials, lighting, eye)?;
        timings.evaluate = start.elapsed();
        let f = &inout.file;
        let mesh = RasterMesh {
            positions: &f.positions,
            triangles: &f.triangles,
        };
        return Ok(mesh_pixels(
            mesh,
            &radiance,
            &camera,
            output,
            backdrop,
            cache,
            &scene.views,
            timings,
        ));
    }
    if let FrameMode::Sh {
        lighting: given,
        glossy,
    } = mode
    {
        let sh = scene.sh_scene()?;
        let start = Instant::now();
        let projected;
        let lighting = match given {
            Some(l) => l.as_ref(),
            None => {
                projected = sh.from_haar(lighting);
                &projected
            }
        };
        if let (Some(materials), Some(matrices)) = (glossy, &sh.file.glossy) {
            let eye = camera.frame().origin;
            if let (Some(gpu), Some(gpu_glossy)) = (scene.live_gpu(), &sh.gpu_glossy) {
                let lighting = lighting.to_order(matrices.order);
                let inputs = crate::sh::glossy_gpu::GlossyInputs {
                    lighting: &lighting,
                    materials,
                    eye,
                };
                let prepared = start.elapsed();
                if let Some(p) = gpu_or_fallback(
                    gpu.render_sh_glossy(gpu_glossy, &inputs, &camera, output, backdrop),
                    prepared,
                    &scene.file.meta.scene,
                    "SH glossy frame",
                    timings,
                ) {
                    return Ok(p);
                }
            }
            // The glossy path on the CPU: the matrices at their own order, the view per vertex.
            let ReceiverGeometry::Vertices {
                positions, normals, ..
            } = &sh.file.geometry
            else {
                unreachable!("glossy matrices are read for vertex receivers only");
            };
            let transferred = sh.transferred(lighting);
            let radiance =
                crate::sh::glossy::exit(matrices, &transferred, positions, normals, materials, eye);
            timings.evaluate = start.elapsed();
            let frame = frame_of_radiance(
                &sh.file.geometry,
                radiance,
                &camera,
                output,
                cache,
                Some(&scene.views),
                timings,
            );
            return Ok(timed_display(
                frame, &camera, output, backdrop, cache, timings,
            ));
        }
        let lighting = sh.at_order(lighting);
        if let (Some(gpu), Some(gpu_sh)) = (scene.live_gpu(), &sh.gpu) {
            let prepared = start.elapsed();
            if let Some(p) = gpu_or_fallback(
                gpu.render_sh(gpu_sh, &lighting, &camera, output, backdrop),
                prepared,
                &scene.file.meta.scene,
                "SH frame",
                timings,
            ) {
                return Ok(p);
            }
        }
        let radiance = sh.radiance(&lighting);
        timings.evaluate = start.elapsed();
        let frame = frame_of_radiance(
            &sh.file.geometry,
            radiance,
            &camera,
            output,
            cache,
            Some(&scene.views),
            timings,
        );
        let camera = camera_of(&scene.file, &camera);
        return Ok(timed_display(
            frame, &camera, output, backdrop, cache, timings,
        ));
    }
    if let Some(gpu) = scene.live_gpu() {
        if let Some(p) = gpu_or_fallback(
            gpu.render(lighting, &camera, output, backdrop),
            Duration::ZERO,
            &scene.file.meta.scene,
            "frame",
            timings,
        ) {
            return Ok(p);
        }
    }
    let frame = cpu_frame(
        &scene.file,
        lighting,
        &camera,
        output,
        cache,
        Some(&scene.views),
        timings,
    )?;
    let camera = camera_of(&scene.file, &camera);
    Ok(timed_display(
        frame, &camera, output, backdrop, cache, timings,
    ))
}

/// The mesh of vertex receivers; `None` for pixel receivers, which have no mesh.
pub fn raster_mesh(geometry: &ReceiverGeometry) -> Option<RasterMesh<'_>> {
    match geometry {
        ReceiverGeometry::Vertices {
            positions,
            triangles,
            ..
        } => Some(RasterMesh {
            positions,
            triangles,
        }),
        ReceiverGeometry::Pixels { .. } => None,
    }
}

/// A mode's own mesh rasterized on the CPU with its vertices' `radiance`, then displayed (timed
/// as rasterization).
#[allow(clippy::too_many_arguments)]
fn mesh_pixels(
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
    output: &OutputSpec,
    backdrop: &Backdrop,
    cache: Option<&FrameCache>,
    views: &SharedViews,
    timings: &mut Timings,
) -> FramePixels {
    let start = Instant::now();
    let frame = rasterize_with(cache, Some(views), mesh, radiance, camera, samples(output));
    timings.rasterize = start.elapsed();
    timed_display(frame, camera, output, backdrop, cache, timings)
}

/// [`mesh_pixels`] for radiance that `evaluate` computes only at the vertices the view reads (the
/// mask it is given; it may leave anything at the others), returning it with its time: the view's
/// fragments are found first (or taken from the client's cache or the scene's shared views), then
/// evaluated and shaded. The same frame, bit for bit, as [`mesh_pixels`] of radiance right
/// everywhere.
fn mesh_pixels_reading(
    mesh: RasterMesh,
    camera: &Camera,
    output: &OutputSpec,
    backdrop: &Backdrop,
    (cache, views): (Option<&FrameCache>, &SharedViews),
    timings: &mut Timings,
    evaluate: impl FnOnce(&[bool]) -> (Vec<[f32; 3]>, Duration),
) -> FramePixels {
    let start = Instant::now();
    let samples = samples(output);
    let mut own = RasterCache::default();
    let mut held;
    let raster = match cache {
        // A panic while it was held left nothing half-written that matters (see
        // [`rasterize_with`]).
        Some(c) => {
            held = c.raster.lock().unwrap_or_else(|e| e.into_inner());
            &mut *held
        }
        None => &mut own,
    };
    raster.find_view(Some(views), mesh, camera, samples);
    let read = raster
        .read_vertices(mesh, camera, samples)
        .expect("the view just found");
    let found = start.elapsed();
    let (radiance, evaluated) = evaluate(&read);
    timings.evaluate = evaluated;
    let start = Instant::now();
    let frame = raster.rasterize_shared(Some(views), mesh, &radiance, camera, samples);
    timings.rasterize = found + start.elapsed();
    timed_display(frame, camera, output, backdrop, cache, timings)
}

/// [`display_frame`], its time added to the frame's rasterization.
fn timed_display(
    frame: Frame,
    camera: &Camera,
    output: &OutputSpec,
    backdrop: &Backdrop,
    cache: Option<&FrameCache>,
    timings: &mut Timings,
) -> FramePixels {
    let start = Instant::now();
    let pixels = display_frame(frame, camera, output, backdrop, cache);
    timings.rasterize += start.elapsed();
    pixels
}

/// A GPU frame's pixels, with its timings (`cpu_evaluate`: the CPU's share of the evaluation).
/// A GPU frame's pixels ([`gpu_pixels`]); or, when the GPU failed, `None` with the failure
/// logged and recorded in `timings`, and the caller renders the frame on the CPU.
fn gpu_or_fallback(
    frame: Result<crate::gpu::GpuFrame, crate::gpu::GpuError>,
    cpu_evaluate: Duration,
    scene: &str,
    what: &str,
    timings: &mut Timings,
) -> Option<FramePixels> {
    match frame {
        Ok(f) => Some(gpu_pixels(f, cpu_evaluate, timings)),
        Err(e) => {
            tracing::error!(scene = %scene, error = %e, "GPU {what} failed; rendering it on the CPU");
            timings.gpu_fallback = Some(e.to_string());
            None
        }
    }
}

fn gpu_pixels(f: GpuFrame, cpu_evaluate: Duration, timings: &mut Timings) -> FramePixels {
    timings.evaluate = cpu_evaluate + f.evaluate;
    timings.rasterize = f.rasterize;
    timings.gpu = true;
    timings.gpu_coefficients_uploaded = f.coefficients_uploaded;
    match f.pixels {
        // Linear output is EXR, which is not exposed.
        GpuPixels::Linear(frame) => FramePixels::Linear {
            frame,
            exposure: 1.0,
        },
        GpuPixels::Srgb8(rgba) => FramePixels::Srgb8 {
            width: f.width,
            height: f.height,
            rgba,
        },
    }
}

/// The camera whose rays a frame's pixels are: the baked one for pixel receivers.
fn camera_of(file: &WaveletTransportFile, camera: &Camera) -> Camera {
    match &file.geometry {
        ReceiverGeometry::Pixels { camera, .. } => *camera,
        ReceiverGeometry::Vertices { .. } => *camera,
    }
}

/// Measures the exposure (8-bit formats) and composites the background.
fn display_frame(
    mut frame: Frame,
    camera: &Camera,
    output: &OutputSpec,
    backdrop: &Backdrop,
    cache: Option<&FrameCache>,
) -> FramePixels {
    let exposure = match output.format {
        ImageFormat::Exr => 1.0,
        ImageFormat::Png | ImageFormat::Jpeg => {
            tonemap::exposure_scale(&frame, output.auto_exposure(), output.exposure_ev)
        }
    };
    match cache {
        Some(c) => backdrop.composite_cached(
            &mut frame,
            camera,
            &mut c.backdrop.lock().unwrap_or_else(|e| e.into_inner()),
        ),
        None => backdrop.composite(&mut frame, camera),
    }
    FramePixels::Linear { frame, exposure }
}

/// Relights `file` on the CPU and produces the linear frame for `view`, before the background.
pub fn render_frame(
    file: &WaveletTransportFile,
    lighting: &SparseLighting,
    view: Option<&ViewSpec>,
    output: &OutputSpec,
    limits: &FrameLimits,
    timings: &mut Timings,
) -> Result<Frame, RenderError> {
    let camera = check_frame(file, lighting, true, view, limits)?;
    cpu_frame(file, lighting, &camera, output, None, None, timings)
}

/// The CPU path for a checked frame: relight, then rasterize vertex receivers from `camera`.
fn cpu_frame(
    file: &WaveletTransportFile,
    lighting: &SparseLighting,
    camera: &Camera,
    output: &OutputSpec,
    cache: Option<&FrameCache>,
    views: Option<&SharedViews>,
    timings: &mut Timings,
) -> Result<Frame, RenderError> {
    let start = Instant::now();
    let radiance = relight(file, lighting)?;
    timings.evaluate = start.elapsed();
    Ok(frame_of_radiance(
        &file.geometry,
        radiance,
        camera,
        output,
        cache,
        views,
        timings,
    ))
}

/// The linear frame of per-receiver radiance: the pixels with their baked coverage, or vertex
/// radiance rasterized from `camera` (timed as rasterization).
fn frame_of_radiance(
    geometry: &ReceiverGeometry,
    radiance: Vec<[f32; 3]>,
    camera: &Camera,
    output: &OutputSpec,
    cache: Option<&FrameCache>,
    views: Option<&SharedViews>,
    timings: &mut Timings,
) -> Frame {
    let start = Instant::now();
    let frame = match geometry {
        ReceiverGeometry::Pixels { camera, coverage } => Frame {
            width: camera.width,
            height: camera.height,
            rgb: radiance,
            alpha: coverage.clone(),
        },
        ReceiverGeometry::Vertices {
            positions,
            triangles,
            ..
        } => rasterize_with(
            cache,
            views,
            RasterMesh {
                positions,
                triangles,
            },
            &radiance,
            camera,
            samples(output),
        ),
    };
    timings.rasterize = start.elapsed();
    frame
}

/// What a client's frames keep from one to the next (a WebSocket session's): the last visibility
/// of its mode's mesh, so that a frame whose camera has not moved is only shaded, and the
/// background's lookups under it. One-off frames (HTTP renders) have none.
#[derive(Debug, Default)]
pub struct FrameCache {
    raster: Mutex<RasterCache>,
    backdrop: Mutex<BackdropCache>,
}

impl FrameCache {
    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.raster
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .bytes()
            + self
                .backdrop
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .bytes()
    }
}

/// Rasterizes through `cache` when there is one, and through the scene's shared `views`.
fn rasterize_with(
    cache: Option<&FrameCache>,
    views: Option<&SharedViews>,
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
    samples: Samples,
) -> Frame {
    match (cache, views) {
        // A panic while it was held left nothing half-written that matters: the key is set
        // only with its visibility.
        (Some(c), views) => c
            .raster
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .rasterize_shared(views, mesh, radiance, camera, samples),
        (None, Some(views)) => rasterize_through(views, mesh, radiance, camera, samples),
        (None, None) => rasterize(mesh, radiance, camera, samples),
    }
}

/// The samples a pixel `output` asks for.
fn samples(output: &OutputSpec) -> Samples {
    if output.antialias {
        Samples::Four
    } else {
        Samples::One
    }
}

/// Checks output parameters.
pub fn validate_output(output: &OutputSpec) -> Result<(), RenderError> {
    if !(1..=100).contains(&output.quality) {
        return Err(RenderError::InvalidOutput(format!(
            "JPEG quality {} outside 1..=100",
            output.quality
        )));
    }
    if !output.exposure_ev.is_finite() || output.exposure_ev.abs() > 64.0 {
        return Err(RenderError::InvalidOutput(
            "exposure_ev must be finite and within ±64".into(),
        ));
    }
    if output.background == Background::Transparent && output.format == ImageFormat::Jpeg {
        return Err(RenderError::InvalidOutput(
            "a transparent background needs PNG or EXR (JPEG has no alpha)".into(),
        ));
    }
    Ok(())
}

/// An encoded image and how it was made.
#[derive(Clone, Debug)]
pub struct EncodedFrame {
    /// PNG, JPEG or EXR bytes.
    pub bytes: Vec<u8>,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Where the time went.
    pub timings: Timings,
}

/// A whole render request (`POST /v1/scenes/{id}/render`, a batch item) on `scene`: its mode and
/// material resolved, then rendered and encoded. Blocking: the first use of a BRDF family reads or
/// builds its tables.
pub fn render_request(
    scene: &LoadedScene,
    req: &protocol::api::RenderRequest,
    families: &FamilyLibrary,
    environments: &EnvironmentLibrary,
    limits: &FrameLimits,
) -> Result<EncodedFrame, RenderError> {
    let mode = scene.frame_mode(req.mode.as_deref(), req.material.as_ref(), families, None)?;
    render_encoded(
        scene,
        &mode,
        &req.lighting,
        req.view.as_ref(),
        &req.output,
        environments,
        limits,
    )
}

/// The whole pipeline: lighting, frame and encoded image bytes.
pub fn render_encoded(
    scene: &LoadedScene,
    mode: &FrameMode,
    lighting: &LightingSpec,
    view: Option<&ViewSpec>,
    output: &OutputSpec,
    environments: &EnvironmentLibrary,
    limits: &FrameLimits,
) -> Result<EncodedFrame, RenderError> {
    validate_output(output)?;
    let mut timings = Timings::default();
    let start = Instant::now();
    let named = NamedEnvironment::of(lighting);
    let spec = lighting;
    // The SH mode lit by SH coefficients needs their Haar form only for a backdrop that rebuilds
    // the lighting.
    let own_sh = matches!(mode, FrameMode::Sh { lighting: None, .. })
        && matches!(spec, LightingSpec::Sh { .. })
        && scene.sh.is_some();
    let lighting = if own_sh && !backdrop_rebuilds_lighting(output, named.is_some()) {
        if let LightingSpec::Sh {
            backdrop: Some(b), ..
        } = spec
        {
            validate_backdrop(b, environments)?;
        }
        SparseLighting {
            resolution: scene.file.meta.resolution,
            terms: Vec::new(),
        }
    } else {
        resolve_lighting(&scene.file, spec, environments)?
    };
    let sh_mode;
    let mode = match mode {
        FrameMode::Sh { lighting: None, .. } => {
            sh_mode = mode.with_sh_lighting(resolve_sh_lighting(scene, spec, environments)?);
            &sh_mode
        }
        mode => mode,
    };
    let backdrop = resolve_backdrop(output, named.as_ref(), &lighting, environments)?;
    timings.lighting = start.elapsed();
    let pixels = render_pixels(
        scene,
        mode,
        &lighting,
        view,
        output,
        &backdrop,
        limits,
        None,
        &mut timings,
    )?;
    let start = Instant::now();
    let bytes = pixels.encode(output)?;
    timings.encode = start.elapsed();
    let (width, height) = pixels.size();
    Ok(EncodedFrame {
        bytes,
        width,
        height,
        timings,
    })
}
