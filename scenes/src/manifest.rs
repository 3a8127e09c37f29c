//! Scene manifests (TOML): objects, materials, cameras and environments.
//!
//! ```toml
//! name = "bunny-demo"
//!
//! [[objects]]
//! name = "bunny"
//! mesh = "../assets/models/bunny.gltf"   # glTF 2.0, relative to the manifest
//! material = "clay"
//! scale = 0.546                          # p_world = R_y R_x (scale · p) + translation
//! rotation_x_deg = 0.0                   # tilt about +X (degrees), then
//! rotation_y_deg = 0.0                   # turn about +Y (degrees)
//! translation = [0.0, 0.0, 0.0]
//! normals = "angle_weighted"             # or "file" (the glTF NORMAL attribute)
//! subdivide_to = 20000                   # optional: split triangles until this many vertices
//!
//! [[objects]]
//! name = "ground"
//! plane = { size = 4.0, subdivisions = 64 }   # square in the xz plane, normal +Y
//! material = "floor"
//!
//! [materials.clay]
//! type = "lambertian"
//! albedo = [0.8, 0.8, 0.8]
//!
//! [materials.glossy]
//! type = "rough_plastic"                 # GGX coat over a diffuse base (Mitsuba's roughplastic)
//! alpha = 0.2
//!
//! [materials.gold]
//! type = "rough_conductor"               # GGX conductor (Mitsuba's roughconductor)
//! alpha = 0.1
//! eta = [0.143, 0.374, 1.442]            # optional complex IOR per channel; without it F = 1
//! k = [3.983, 2.385, 1.603]
//!
//! [materials.shiny]
//! type = "phong"                         # normalized Phong, lobe about the mirror direction
//! exponent = 50.0
//! specular_reflectance = [0.5, 0.5, 0.5]
//! diffuse_reflectance = [0.3, 0.3, 0.3]
//!
//! [cameras.front]
//! origin = [0.0, 0.6, 2.6]
//! target = [0.0, 0.0, 0.0]
//! up = [0.0, 1.0, 0.0]
//! fov_x_deg = 35.0
//! width = 256
//! height = 256
//!
//! [environments]
//! sunset = "../assets/envs/sunset.exr"
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use protocol::Camera;
use serde::{Deserialize, Serialize};

use crate::brdf::Material;

/// A parsed scene manifest. Paths inside are resolved against [`SceneManifest::base_dir`].
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneManifest {
    /// Scene identifier (letters, digits, `-` and `_`).
    pub name: String,
    /// Objects, in order.
    pub objects: Vec<ObjectSpec>,
    /// Materials by name.
    pub materials: BTreeMap<String, Material>,
    /// Camera presets by name.
    #[serde(default)]
    pub cameras: BTreeMap<String, Camera>,
    /// Environment maps by name, paths relative to the manifest.
    #[serde(default)]
    pub environments: BTreeMap<String, PathBuf>,
    /// The environment shown first.
    #[serde(default)]
    pub default_environment: Option<String>,
    /// The camera used first.
    #[serde(default)]
    pub default_camera: Option<String>,
    /// Directory the manifest was read from (not part of the file).
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// One object of a scene.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Name, unique in the scene.
    pub name: String,
    /// A glTF 2.0 file (all its triangle primitives, node transforms applied).
    #[serde(default)]
    pub mesh: Option<PathBuf>,
    /// A built-in square in the xz plane centred at the origin, normal +Y.
    #[serde(default)]
    pub plane: Option<PlaneSpec>,
    /// Material name.
    pub material: String,
    /// Uniform scale, applied first.
    #[serde(default = "one")]
    pub scale: f32,
    /// Rotation about +X in degrees (right-handed: +Y turns towards +Z), applied after the scale.
    #[serde(default)]
    pub rotation_x_deg: f32,
    /// Rotation about +Y in degrees (right-handed: +Z turns towards +X), applied after the rotation
    /// about +X.
    #[serde(default)]
    pub rotation_y_deg: f32,
    /// Translation, applied last.
    #[serde(default)]
    pub translation: [f32; 3],
    /// Where shading normals come from.
    #[serde(default)]
    pub normals: NormalSource,
    /// Subdivide (1-to-4 midpoint splits, the surface unchanged) until at least this many vertices.
    #[serde(default)]
    pub subdivide_to: Option<u32>,
}

fn one() -> f32 {
    1.0
}

/// A square plane.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneSpec {
    /// Side length.
    pub size: f32,
    /// Quads along each side (1 = two triangles).
    #[serde(default = "one_u32")]
    pub subdivisions: u32,
}

fn one_u32() -> u32 {
    1
}

/// Where an object's shading normals come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalSource {
    /// Recomputed from the triangles, each face weighted by its angle at the vertex (as Mitsuba does).
    #[default]
    AngleWeighted,
    /// The glTF `NORMAL` attribute.
    File,
}

/// Why a manifest was refused.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// Unreadable file.
    #[error("cannot read manifest {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// TOML syntax or schema error.
    #[error("manifest {path}: {message}")]
    Parse { path: String, message: String },
    /// A semantic rule is broken.
    #[error("manifest {path}: {message}")]
    Invalid { path: String, message: String },
}

impl SceneManifest {
    /// Reads and validates a manifest file.
    pub fn load(path: &Path) -> Result<Self, ManifestError> {
        let text = std::fs::read_to_string(path).map_err(|source| ManifestError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        Self::parse(&text, base, &path.display().to_string())
    }

    /// Parses and validates manifest text; `base_dir` resolves relative paths.
    pub fn parse(text: &str, base_dir: PathBuf, name: &str) -> Result<Self, ManifestError> {
        let mut m: SceneManifest = toml::from_str(text).map_err(|e| ManifestError::Parse {
            path: name.to_string(),
            message: e.to_string(),
        })?;
        m.base_dir = base_dir;
        m.validate().map_err(|message| ManifestError::Invalid {
            path: name.to_string(),
            message,
        })?;
        Ok(m)
    }

    fn validate(&self) -> Result<(), String> {
        let id_ok = |s: &str| {
            !s.is_empty()
                && s.len() <= 64
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        };
        if !id_ok(&self.name) {
            return Err(format!(
                "scene name {:?} must be 1-64 letters, digits, - or _",
                self.name
            ));
        }
        if self.objects.is_empty() {
            return Err("a scene needs at least one object".into());
        }
        let mut names = std::collections::HashSet::new();
        for o in &self.objects {
            if !names.insert(&o.name) {
                return Err(format!("object name {:?} is used twice", o.name));
            }
            if o.mesh.is_some() == o.plane.is_some() {
                return Err(format!(
                    "object {:?} needs exactly one of `mesh` and `plane`",
                    o.name
                ));
            }
            if !self.materials.contains_key(&o.material) {
                return Err(format!(
                    "object {:?} uses unknown material {:?}",
                    o.name, o.material
                ));
            }
            if !(o.scale.is_finite()
                && o.scale > 0.0
                && o.rotation_x_deg.is_finite()
                && o.rotation_y_deg.is_finite()
                && o.translation.iter().all(|v| v.is_finite()))
            {
                return Err(format!(
                    "object {:?} has a non-finite or non-positive transform",
                    o.name
                ));
            }
            if let Some(p) = o.plane {
                if !(p.size.is_finite() && p.size > 0.0 && (1..=1024).contains(&p.subdivisions)) {
                    return Err(format!(
                        "object {:?}: plane size must be > 0, subdivisions 1..=1024",
                        o.name
                    ));
                }
            }
            if o.subdivide_to.is_some_and(|n| n > 2_000_000) {
                return Err(format!(
                    "object {:?}: subdivide_to is limited to 2,000,000 vertices",
                    o.name
                ));
            }
        }
        for (name, m) in &self.materials {
            m.validate()
                .map_err(|e| format!("material {name:?}: {e}"))?;
        }
        for (name, c) in &self.cameras {
            c.validate(4096)
                .map_err(|e| format!("camera {name:?}: {e}"))?;
        }
        if let Some(e) = &self.default_environment {
            if !self.environments.contains_key(e) {
                return Err(format!(
                    "default_environment {e:?} is not among the environments"
                ));
            }
        }
        if let Some(c) = &self.default_camera {
            if !self.cameras.contains_key(c) {
                return Err(format!("default_camera {c:?} is not among the cameras"));
            }
        }
        Ok(())
    }

    /// Absolute path of a path written in the manifest.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        self.base_dir.join(p)
    }

    /// The named camera, or the default one, or the first.
    pub fn camera(&self, name: Option<&str>) -> Option<(&str, &Camera)> {
        let name = name.or(self.default_camera.as_deref());
        match name {
            Some(n) => self.cameras.get_key_value(n).map(|(k, v)| (k.as_str(), v)),
            None => self.cameras.iter().next().map(|(k, v)| (k.as_str(), v)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
name = "t"
[[objects]]
name = "floor"
plane = { size = 2.0 }
material = "m"
[materials.m]
type = "lambertian"
albedo = [0.5, 0.5, 0.5]
"#;

    fn parse(text: &str) -> Result<SceneManifest, ManifestError> {
        SceneManifest::parse(text, PathBuf::from("."), "test")
    }

    #[test]
    fn parses_minimal() {
        let m = parse(BASE).unwrap();
        assert_eq!(m.objects[0].plane.unwrap().subdivisions, 1);
        assert_eq!(m.objects[0].normals, NormalSource::AngleWeighted);
    }

    #[test]
    fn refuses_bad_manifests() {
        let bad = [
            BASE.replace("material = \"m\"", "material = \"nope\""),
            BASE.replace("plane = { size = 2.0 }", "plane = { size = -2.0 }"),
            BASE.replace(
                "plane = { size = 2.0 }",
                "plane = { size = 2.0 }\nmesh = \"x.gltf\"",
            ),
            BASE.replace("albedo = [0.5, 0.5, 0.5]", "albedo = [1.5, 0.5, 0.5]"),
            BASE.replace("name = \"t\"", "name = \"a b\""),
            BASE.replace("material = \"m\"", "material = \"m\"\nrotation_x_deg = nan"),
            format!("{BASE}\nunknown_key = 1"),
            format!("{BASE}\ndefault_environment = \"missing\""),
        ];
        for text in bad {
            assert!(
                matches!(
                    parse(&text),
                    Err(ManifestError::Parse { .. } | ManifestError::Invalid { .. })
                ),
                "{text}"
            );
        }
    }
}
