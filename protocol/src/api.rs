//! HTTP API wire types (version 1, under `/v1`).

use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::lighting::{SparseLighting, Weighting};

/// Largest image side the server renders.
pub const MAX_IMAGE_SIDE: u32 = 4096;

/// `POST /v1/scenes/{id}/render`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderRequest {
    /// The lighting.
    pub lighting: LightingSpec,
    /// The view; defaults to the scene's default camera.
    #[serde(default)]
    pub view: Option<ViewSpec>,
    /// Output encoding; defaults to an auto-exposed filmic PNG over the environment.
    #[serde(default)]
    pub output: OutputSpec,
    /// Material overrides, for modes with swappable BRDFs (refused by the wavelet mode, which bakes
    /// materials into the transport): an object from the scene's material names to materials in the
    /// scene format, e.g. `{"clay": {"type": "rough_conductor", "alpha": 0.2}}`, each a member of
    /// one of the scene's `material_families`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(value_type = Option<Object>))]
    pub material: Option<serde_json::Value>,
    /// Relighting mode (`GET /v1/scenes/{id}` lists the scene's `modes`); default `wavelet`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
}

/// A BRDF family a scene's materials can be swapped within (the triple-product mode).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialFamilyInfo {
    /// The parameter the family's members differ in (`alpha`, `exponent`).
    pub parameter: String,
    /// The parameter's values, ascending: a material's must be one of them.
    pub grid: Vec<f32>,
}

/// Where the lighting comes from.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LightingSpec {
    /// Explicit sparse Haar coefficients (validated against the scene's basis).
    Coefficients {
        /// The coefficients.
        lighting: SparseLighting,
        /// The environment the coefficients were computed from, which the `environment`
        /// background then shows at full resolution instead of what the coefficients reconstruct.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        backdrop: Option<BackdropSpec>,
    },
    /// A named environment the server holds, projected and approximated on the server.
    Environment {
        /// Environment name (`GET /v1/scenes/{id}` lists them).
        name: String,
        /// Rotation about +Y, degrees.
        #[serde(default)]
        rotation_deg: f32,
        /// Exposure, stops.
        #[serde(default)]
        exposure_ev: f32,
        /// Terms kept; 0 keeps all.
        #[serde(default = "default_terms")]
        terms: u32,
        /// Term selection.
        #[serde(default = "default_weighting")]
        weighting: Weighting,
    },
    /// Spherical-harmonic coefficients of radiance ([`crate::sh`]): the SH mode uses them as they
    /// are (truncated or padded with zeros to the scene's order); the other modes use their
    /// reconstruction on the scene's cubemap (texel means, every Haar coefficient).
    Sh {
        /// The coefficients.
        lighting: crate::sh::ShLighting,
        /// The environment the coefficients were projected from, which the `environment`
        /// background then shows at full resolution (as for Haar coefficients).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        backdrop: Option<BackdropSpec>,
    },
}

fn default_terms() -> u32 {
    200
}
fn default_weighting() -> Weighting {
    Weighting::Area
}

/// The view of a frame.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ViewSpec {
    /// A camera preset of the scene, optionally resized.
    Preset {
        /// Preset name.
        name: String,
        /// Width override, pixels.
        #[serde(default)]
        width: Option<u32>,
        /// Height override, pixels.
        #[serde(default)]
        height: Option<u32>,
    },
    /// A free camera (vertex-receiver scenes only; pixel scenes have one fixed view).
    Camera {
        /// The camera.
        camera: Camera,
    },
}

/// Image encodings.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageFormat {
    /// 8-bit sRGB PNG.
    #[default]
    Png,
    /// 8-bit sRGB JPEG.
    Jpeg,
    /// Linear 32-bit float OpenEXR.
    Exr,
}

impl ImageFormat {
    /// The MIME type.
    pub fn mime(self) -> &'static str {
        match self {
            ImageFormat::Png => "image/png",
            ImageFormat::Jpeg => "image/jpeg",
            ImageFormat::Exr => "image/x-exr",
        }
    }
}

/// How linear radiance becomes display values (8-bit formats; EXR stays linear).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ToneCurve {
    /// AgX's base look: highlights roll off to white instead of clipping (the server's `tonemap`
    /// module documents it).
    #[default]
    Filmic,
    /// `clip(2^exposure_ev · radiance)`, as earlier versions did.
    Clamp,
}

/// The environment shown behind the scene for lighting given as coefficients
/// ([`LightingSpec::Coefficients`], [`crate::stream::ControlMessage::SetBackdrop`]): a named or
/// uploaded environment's full map, at a rotation and exposure, for coefficients the client
/// computed from that environment, so that the `environment` background is the map itself rather
/// than what the kept coefficients reconstruct.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackdropSpec {
    /// Environment name (`GET /v1/scenes/{id}` lists them) or the id of an uploaded one.
    pub name: String,
    /// Rotation about +Y, degrees, as [`LightingSpec::Environment`] takes it.
    #[serde(default)]
    pub rotation_deg: f32,
    /// Exposure, stops (within ±64).
    #[serde(default)]
    pub exposure_ev: f32,
}

/// What shows where no surface covers a pixel.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Background {
    /// The lighting's environment at full resolution, at its rotation and exposure, when the
    /// lighting names one (a named environment, or coefficients' `backdrop`; in a session the last
    /// one `set_lighting` named, or the backdrop `set_backdrop` set since); otherwise, for lighting
    /// given as coefficients, what those coefficients reconstruct.
    #[default]
    Environment,
    /// What the kept lighting coefficients reconstruct: the environment as the relighting sees it.
    Approximation,
    /// Black.
    Black,
    /// Nothing: PNG with straight alpha, EXR with premultiplied alpha (not JPEG).
    Transparent,
}

impl std::str::FromStr for ToneCurve {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "filmic" => Ok(Self::Filmic),
            "clamp" => Ok(Self::Clamp),
            _ => Err(format!(
                "unknown tone curve {s:?}: expected filmic or clamp"
            )),
        }
    }
}

impl std::str::FromStr for Background {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "environment" => Ok(Self::Environment),
            "approximation" => Ok(Self::Approximation),
            "black" => Ok(Self::Black),
            "transparent" => Ok(Self::Transparent),
            _ => Err(format!(
                "unknown background {s:?}: expected environment, approximation, black or transparent"
            )),
        }
    }
}

/// How a frame is encoded.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Encoding.
    #[serde(default)]
    pub format: ImageFormat,
    /// JPEG quality, 1..=100.
    #[serde(default = "default_quality")]
    pub quality: u8,
    /// Display exposure for 8-bit formats, stops: an offset from the automatic exposure, or the
    /// exposure itself without it.
    #[serde(default)]
    pub exposure_ev: f32,
    /// Tone curve for 8-bit formats.
    #[serde(default)]
    pub tonemap: ToneCurve,
    /// Expose from the frame's log-average luminance (middle grey at the key); default: on for the
    /// filmic curve, off for the clamp curve (which then reproduces earlier versions exactly).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub auto_exposure: Option<bool>,
    /// What shows behind the scene.
    #[serde(default)]
    pub background: Background,
    /// Four samples per pixel (on by default); off: one, at the pixel centre. Fixed-view (pixel)
    /// scenes are filtered in the bake and ignore it.
    #[serde(default = "default_antialias")]
    pub antialias: bool,
}

fn default_quality() -> u8 {
    90
}

fn default_antialias() -> bool {
    true
}

impl OutputSpec {
    /// Whether this output is exposed automatically.
    pub fn auto_exposure(&self) -> bool {
        self.auto_exposure
            .unwrap_or(self.tonemap == ToneCurve::Filmic)
    }
}

impl Default for OutputSpec {
    fn default() -> Self {
        Self {
            format: ImageFormat::Png,
            quality: default_quality(),
            exposure_ev: 0.0,
            tonemap: ToneCurve::default(),
            auto_exposure: None,
            background: Background::default(),
            antialias: default_antialias(),
        }
    }
}

/// Most requests one `POST /v1/scenes/{id}/render-batch` may carry.
pub const MAX_BATCH: usize = 64;

/// `POST /v1/scenes/{id}/render-batch`: rendered in parallel, answered as newline-delimited JSON
/// [`BatchItem`]s in the order they finish.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    /// The renders, at most [`MAX_BATCH`].
    pub requests: Vec<RenderRequest>,
}

/// One line of a batch response.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BatchItem {
    /// Position of the request in the batch.
    pub index: usize,
    /// HTTP status the request alone would have had.
    pub status: u16,
    /// MIME type of the image (success only).
    #[serde(default)]
    pub content_type: Option<String>,
    /// Image size (success only).
    #[serde(default)]
    pub width: u32,
    /// Image size (success only).
    #[serde(default)]
    pub height: u32,
    /// The encoded image, base64 (standard alphabet, padded).
    #[serde(default)]
    pub image_base64: Option<String>,
    /// The error (failure only).
    #[serde(default)]
    pub error: Option<ErrorBody>,
}

/// An axis-aligned box in world space (scene units, +Y up).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    /// The least x, y and z.
    pub min: [f32; 3],
    /// The greatest x, y and z.
    pub max: [f32; 3],
}

impl Bounds {
    /// The box around `points`; `None` when there are none.
    pub fn of(points: &[[f32; 3]]) -> Option<Self> {
        let first = *points.first()?;
        Some(points.iter().fold(
            Self {
                min: first,
                max: first,
            },
            |b, p| Self {
                min: std::array::from_fn(|c| b.min[c].min(p[c])),
                max: std::array::from_fn(|c| b.max[c].max(p[c])),
            },
        ))
    }
}

/// `GET /v1/scenes/{id}`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneInfo {
    /// Scene id (the transport file's stem).
    pub id: String,
    /// Scene name from its manifest.
    pub name: String,
    /// `vertices` or `pixels`.
    pub receiver_kind: String,
    /// Number of receivers.
    pub receivers: u32,
    /// Cubemap face resolution of the lighting basis.
    pub basis_resolution: u32,
    /// Rendering modes this scene supports.
    pub modes: Vec<String>,
    /// The SH mode's order (bands `0..=sh_order`), when the scene has that mode: SH lighting of
    /// another order is truncated or padded with zeros to it. Absent without the mode, and in a
    /// sharded replica's list for another replica's scene.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sh_order: Option<u32>,
    /// Modes whose transport is being baked while the scene is served (the demo's first run bakes
    /// them after the server starts): each joins `modes` when its bake is done, for sessions
    /// opened after that. Clients poll the scene while this is not empty.
    #[serde(default)]
    pub pending_modes: Vec<String>,
    /// The BRDF families materials can be swapped within, by kind (`phong`, `ggx`,
    /// `rough_plastic`; their materials are `phong`, `rough_conductor`, `rough_plastic`); empty
    /// without the triple and in–out modes (the in–out mode takes the members its baked factors
    /// represent, and refuses others with `material_not_representable`).
    #[serde(default)]
    pub material_families: std::collections::BTreeMap<String, MaterialFamilyInfo>,
    /// Materials by name, as baked into the transport (scene-format objects such as
    /// `{"type": "lambertian", "albedo": [0.8, 0.8, 0.8]}`).
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub materials: std::collections::BTreeMap<String, serde_json::Value>,
    /// Camera presets.
    pub cameras: std::collections::BTreeMap<String, Camera>,
    /// Default camera.
    pub default_camera: Option<String>,
    /// The world-space box around the receivers' mesh (vertex scenes; absent for a fixed-view
    /// pixel scene, and in a sharded replica's list for another replica's scene). Clients frame
    /// the scene with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<Bounds>,
    /// Environments the server can light this scene with.
    pub environments: Vec<String>,
    /// Default environment.
    pub default_environment: Option<String>,
    /// Transport bytes in memory.
    pub transport_bytes: u64,
    /// Where frames of this scene are evaluated now: `gpu` or `cpu`; `remote` in a sharded
    /// replica's list for a scene another replica serves (`backend_note` names it; requests for the
    /// scene reach it through the router).
    #[serde(default)]
    pub backend: String,
    /// Device memory the scene holds, bytes (0 on the CPU backend).
    #[serde(default)]
    pub gpu_bytes: u64,
    /// The GPU adapter the scene is on, or why it is on the CPU although the server has a GPU
    /// (over the memory budget, device lost).
    #[serde(default)]
    pub backend_note: Option<String>,
}

/// Every error response body.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// Stable machine-readable code, e.g. `unknown_scene`.
    pub code: String,
    /// Human-readable explanation.
    pub message: String,
    /// Extra structured details.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(value_type = Option<Object>))]
    pub details: serde_json::Value,
}
