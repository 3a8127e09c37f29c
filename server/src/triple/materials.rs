//! The materials of the triple-product mode: which family member each scene material is, its lobe
//! table (from the BRDF family cache) and its reflection parameterization, and the overrides a
//! request or a session sends.
//!
//! A request names materials by the scene's material names (`GET /v1/scenes/{id}` lists them) and
//! gives each a whole material in the manifest's format, for example
//! `{"clay": {"type": "rough_conductor", "alpha": 0.2}}`. The CLI's shorthand
//! `clay=ggx:0.2` ([`parse_shorthand`]) means the same.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};

use protocol::CubemapLayout;
use scenes::brdf::family::{FamilyFile, FamilyKind, FamilyMeta, FamilySpec, MembershipError};
use scenes::brdf::lobe::ReflectionBrdf;
use scenes::brdf::table::LobeTable;
use scenes::brdf::Material;

use super::TripleMaterial;

/// Face resolution of the reflection-direction grid of every family table.
pub const REFLECTION_RESOLUTION: u32 = scenes::brdf::lobe::MIN_REFLECTION_GRID;
/// Relative L2 truncation tolerance of every family table row.
pub const TABLE_TOLERANCE: f32 = 1e-2;

/// Why a material could not be used.
#[derive(Debug, thiserror::Error)]
pub enum MaterialError {
    /// The request names a material the scene does not have.
    #[error("the scene has no material {name:?} (materials: {known})")]
    UnknownMaterial { name: String, known: String },
    /// Not a valid material.
    #[error("material {name:?}: {message}")]
    Invalid { name: String, message: String },
    /// A valid material that no family holds (kind, coat, parameter off the grid or outside it).
    #[error("material {name:?}: {source}")]
    NotInFamily {
        name: String,
        source: MembershipError,
    },
    /// The in–out mode: the baked incoming factors represent the material only beyond the
    /// bake's error bound.
    #[error("material {name:?}: the scene's {factors} baked in–out factors represent it with a relative error of {error:.3}, above the bake's bound {bound} (rebake with this material, or use the triple mode)")]
    NotRepresentable {
        name: String,
        error: f64,
        bound: f64,
        factors: usize,
    },
    /// The family's tables could not be built or cached.
    #[error("BRDF family {family}: {message}")]
    Family {
        family: &'static str,
        message: String,
    },
}

type FamilySlot = Arc<Mutex<Option<Arc<FamilyFile>>>>;

/// The BRDF families a server holds: read from (or built into) a cache directory on first use,
/// then kept; and the reflection parameterizations of the materials used so far.
#[derive(Debug)]
pub struct FamilyLibrary {
    /// Where family files are cached; `None` builds them in memory only.
    dir: Option<PathBuf>,
    /// Face resolution of the tables' reflection grid ([`REFLECTION_RESOLUTION`]).
    reflection_resolution: u32,
    /// Rows' relative L2 tolerance ([`TABLE_TOLERANCE`]).
    tolerance: f32,
    /// One slot per family and basis, each locked on its own while it is read or built, so that a
    /// family being built holds up only the requests that need it.
    families: Mutex<HashMap<(FamilyKind, u32), FamilySlot>>,
    /// Reflection parameterizations of colourless materials ([`ReflectionBrdf::neutral`]), by
    /// their JSON.
    brdfs: Mutex<HashMap<String, Arc<OnceLock<Arc<ReflectionBrdf>>>>>,
    /// Parameterizations integrated ([`Self::integrations`]).
    integrations: std::sync::atomic::AtomicUsize,
    empty: Mutex<HashMap<u32, Arc<LobeTable>>>,
}

impl FamilyLibrary {
    /// A library caching family files in `dir`, with the default tables.
    pub fn new(dir: Option<PathBuf>) -> Self {
        Self::with_tables(dir, REFLECTION_RESOLUTION, TABLE_TOLERANCE)
    }

    /// A library whose tables have a `reflection_resolution` grid and rows to `tolerance`
    /// (studies of the parameterization's error).
    pub fn with_tables(dir: Option<PathBuf>, reflection_resolution: u32, tolerance: f32) -> Self {
        Self {
            dir,
            reflection_resolution,
            tolerance,
            families: Mutex::default(),
            brdfs: Mutex::default(),
            integrations: Default::default(),
            empty: Mutex::default(),
        }
    }

    /// The families every triple-product scene offers (kind and grid), by name.
    pub fn specs() -> Vec<FamilySpec> {
        FamilyKind::ALL
            .into_iter()
            .map(FamilySpec::default_for)
            .collect()
    }

    /// The family of `kind` on `layout`, from the cache or built (blocking: seconds).
    pub fn family(
        &self,
        kind: FamilyKind,
        layout: CubemapLayout,
    ) -> Result<Arc<FamilyFile>, MaterialError> {
        let key = (kind, layout.resolution());
        let slot = self
            .families
            .lock()
            .unwrap()
            .entry(key)
            .or_default()
            .clone();
        let mut slot = slot.lock().unwrap();
        if let Some(f) = slot.as_ref() {
            return Ok(f.clone());
        }
        let meta = FamilyMeta {
            family: FamilySpec::default_for(kind),
            resolution: layout.resolution(),
            reflection_resolution: self.reflection_resolution,
            tolerance: self.tolerance,
        };
        let error = |message: String| MaterialError::Family {
            family: kind.name(),
            message,
        };
        let start = std::time::Instant::now();
        // A cache that cannot be written (a read-only directory) costs a rebuild per start only.
        let cached = self
            .dir
            .as_ref()
            .map(|dir| FamilyFile::cached(dir, meta.clone()));
        let file = match cached {
            Some(Ok((f, _))) => f,
            Some(Err(e)) => {
                tracing::warn!(family = kind.name(), error = %e, "BRDF family cache unusable; building in memory");
                FamilyFile::build(meta).map_err(error)?
            }
            None => FamilyFile::build(meta).map_err(error)?,
        };
        tracing::info!(
            family = kind.name(),
            resolution = layout.resolution(),
            mib = file.bytes() as f64 / (1 << 20) as f64,
            seconds = start.elapsed().as_secs_f64(),
            "BRDF family ready"
        );
        let file = Arc::new(file);
        *slot = Some(file.clone());
        Ok(file)
    }

    /// `material` (named `name` in messages) ready for the triple product on `layout`.
    pub fn material(
        &self,
        name: &str,
        material: &Material,
        layout: CubemapLayout,
    ) -> Result<TripleMaterial, MaterialError> {
        material
            .validate()
            .map_err(|message| MaterialError::Invalid {
                name: name.into(),
                message,
            })?;
        let family = match FamilyKind::of(material) {
            None => None,
            Some(kind) => {
                let spec = FamilySpec::default_for(kind);
                spec.member_of(material)
                    .map_err(|source| MaterialError::NotInFamily {
                        name: name.into(),
                        source,
                    })?;
                Some((kind, spec))
            }
        };
        let base = self.colourless_parameterization(material);
        let table = match family {
            None => self.empty_table(layout),
            Some((kind, spec)) => {
                // The member whose lobe the parameterization reads: the material's own or a
                // narrower one of the same family ([`ReflectionBrdf::new`]).
                let member = spec
                    .grid
                    .iter()
                    .position(|&v| kind.shape(v) == base.shape)
                    .expect("a parameterization's table lobe is a member of its family");
                self.family(kind, layout)?.tables[member].clone()
            }
        };
        Ok(TripleMaterial {
            brdf: Arc::new(ReflectionBrdf::recoloured(&base, material)),
            table,
        })
    }

    /// The reflection parameterization of `material` without its colours
    /// ([`ReflectionBrdf::neutral`]), integrated on its first use and then kept: a colour change
    /// is a scale of it ([`ReflectionBrdf::recoloured`]). One slot per material, so that sessions
    /// asking for a new material at once wait for one integration instead of each making its own
    /// (half a second or more each).
    pub fn colourless_parameterization(&self, material: &Material) -> Arc<ReflectionBrdf> {
        let neutral = ReflectionBrdf::neutral(material);
        self.parameterization_slot(&neutral)
            .get_or_init(|| self.integrate(&neutral))
            .clone()
    }

    /// Integrates the reflection parameterization of every member of `kind`'s family at its
    /// default parameters ([`FamilyKind::member`]: what a client naming only the family's
    /// parameter asks for) that no request has yet, so that a session's first swap to one does
    /// not wait for it (0.5-0.8 s each). Returns how many it integrated. Runs on the calling
    /// thread's rayon pool (the server's idle pool at start) and holds no slot while it
    /// integrates: a request for the same member meanwhile integrates it at its own priority
    /// rather than wait for a background thread, and the first to finish is kept.
    pub fn warm_members(&self, kind: FamilyKind) -> usize {
        use rayon::prelude::*;
        FamilySpec::default_for(kind)
            .grid
            .par_iter()
            .filter(|&&v| {
                let neutral = ReflectionBrdf::neutral(&kind.member(v));
                let slot = self.parameterization_slot(&neutral);
                if slot.get().is_some() {
                    return false;
                }
                slot.set(self.integrate(&neutral)).is_ok()
            })
            .count()
    }

    /// Reflection parameterizations integrated so far (by requests and by [`Self::warm_members`],
    /// including any made twice).
    pub fn integrations(&self) -> usize {
        self.integrations.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The slot of the colourless material `neutral`'s parameterization.
    fn parameterization_slot(&self, neutral: &Material) -> Arc<OnceLock<Arc<ReflectionBrdf>>> {
        let key = serde_json::to_string(neutral).expect("materials serialize");
        self.brdfs.lock().unwrap().entry(key).or_default().clone()
    }

    /// `neutral`'s parameterization, integrated (counted in [`Self::integrations`]).
    fn integrate(&self, neutral: &Material) -> Arc<ReflectionBrdf> {
        self.integrations
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Arc::new(ReflectionBrdf::new(neutral))
    }

    fn empty_table(&self, layout: CubemapLayout) -> Arc<LobeTable> {
        self.empty
            .lock()
            .unwrap()
            .entry(layout.resolution())
            .or_insert_with(|| {
                Arc::new(LobeTable::empty(
                    layout,
                    CubemapLayout::new(self.reflection_resolution).expect("a valid grid"),
                ))
            })
            .clone()
    }
}

/// Material overrides from a request's `material` field: an object from the scene's material
/// names to materials in the manifest's format.
pub fn parse_overrides(
    value: &serde_json::Value,
    scene_materials: &BTreeMap<String, Material>,
) -> Result<BTreeMap<String, Material>, MaterialError> {
    let object = value.as_object().ok_or_else(|| MaterialError::Invalid {
        name: String::new(),
        message: "expected an object from material names to materials".into(),
    })?;
    object
        .iter()
        .map(|(name, m)| {
            if !scene_materials.contains_key(name) {
                return Err(MaterialError::UnknownMaterial {
                    name: name.clone(),
                    known: scene_materials
                        .keys()
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            let m: Material =
                serde_json::from_value(m.clone()).map_err(|e| MaterialError::Invalid {
                    name: name.clone(),
                    message: e.to_string(),
                })?;
            Ok((name.clone(), m))
        })
        .collect()
}

/// The CLI's `NAME=KIND:VALUE` (or `NAME=lambertian`): `ggx:0.2` is a rough conductor of α 0.2
/// with `F = 1`, `rough_plastic:0.2` Mitsuba's default rough plastic of α 0.2, `phong:50` a Phong
/// lobe of exponent 50 with the material's default reflectances, `lambertian` a grey 0.8 albedo.
pub fn parse_shorthand(s: &str) -> Result<(String, Material), String> {
    let (name, spec) = s
        .split_once('=')
        .ok_or_else(|| format!("material {s:?}: expected NAME=KIND:VALUE, e.g. clay=ggx:0.2"))?;
    let (kind, value) = spec.split_once(':').unwrap_or((spec, ""));
    let number = || {
        value
            .parse::<f32>()
            .map_err(|_| format!("material {s:?}: {kind} needs a number after ':'"))
    };
    let material = match kind {
        "lambertian" => Material::Lambertian { albedo: [0.8; 3] },
        "ggx" => Material::RoughConductor {
            alpha: number()?,
            specular_reflectance: [1.0; 3],
            eta: None,
            k: None,
        },
        "rough_plastic" => Material::RoughPlastic {
            alpha: number()?,
            int_ior: scenes::brdf::family::ROUGH_PLASTIC_IOR,
            diffuse_reflectance: 0.5,
            specular_reflectance: 1.0,
        },
        "phong" => Material::Phong {
            exponent: number()?,
            specular_reflectance: [0.5; 3],
            diffuse_reflectance: [0.3; 3],
        },
        _ => {
            return Err(format!(
                "material {s:?}: kind {kind:?} is not lambertian, ggx, rough_plastic or phong"
            ))
        }
    };
    material
        .validate()
        .map_err(|e| format!("material {s:?}: {e}"))?;
    Ok((name.to_string(), material))
}

impl Default for FamilyLibrary {
    fn default() -> Self {
        Self::new(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmed_members_are_integrated_once_and_then_served_in_any_colour() {
        let library = FamilyLibrary::new(None);
        let kind = FamilyKind::Phong;
        let grid = FamilySpec::default_for(kind).grid;
        // One member asked for before the warm-up is not integrated again.
        library.colourless_parameterization(&kind.member(grid[3]));
        assert_eq!(library.warm_members(kind), grid.len() - 1);
        assert_eq!(library.integrations(), grid.len());
        assert_eq!(library.warm_members(kind), 0);
        for &v in &grid {
            let Material::Phong { exponent, .. } = kind.member(v) else {
                unreachable!("a Phong member")
            };
            let coloured = Material::Phong {
                exponent,
                specular_reflectance: [0.1, 0.2, 0.3],
                diffuse_reflectance: [0.4, 0.3, 0.2],
            };
            let warm = library.colourless_parameterization(&coloured);
            if v == grid[5] {
                assert_eq!(
                    *warm,
                    ReflectionBrdf::new(&ReflectionBrdf::neutral(&coloured))
                );
            }
        }
        assert_eq!(
            library.integrations(),
            grid.len(),
            "a warmed member was integrated again"
        );
    }
}
