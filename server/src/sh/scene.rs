//! An SH scene as the server holds it: the transfer vectors, the projections its lighting needs
//! (built on first use), and the environments it has projected.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use protocol::sh::{CubemapSh, ShLighting, ShRotation};
use protocol::{CubemapLayout, SparseLighting};
use scenes::sh::ShTransportFile;

use super::glossy::GlossyMaterial;
use super::glossy_gpu::GpuShGlossy;
use super::gpu::GpuSh;
use super::{relight, HaarToSh};
use crate::lighting::ProjectedEnvironment;
use crate::render::{EnvironmentLibrary, RenderError};

/// A baked SH transport and what turns lighting into its basis.
#[derive(Debug)]
pub struct ShScene {
    /// The transfer vectors, receivers and header.
    pub file: Arc<ShTransportFile>,
    /// The transfer on the GPU, when the scene's wavelet transport is there too (whose frame
    /// slots, rasterizer and display stages the mode's frames use).
    pub gpu: Option<GpuSh>,
    /// The glossy matrices on the GPU with the SH bake's own mesh, when the scene's wavelet
    /// transport is there too (whose frame slots and display stages the mode's frames use).
    pub gpu_glossy: Option<GpuShGlossy>,
    projections: OnceLock<Arc<Projections>>,
    /// The glossy path's `F = M L` of the most recent lightings (at most [`KEPT_TRANSFERRED`]),
    /// by the lighting's bits, newest last.
    transferred: Mutex<Vec<Transferred>>,
    /// Glossy materials by their JSON, at the glossy matrices' order.
    glossy_materials: Mutex<HashMap<String, Arc<GlossyMaterial>>>,
    /// Named environments' coefficients at rotation 0 and exposure 0, with the cubemap projection
    /// they were made from (a replaced environment has a new one).
    environments: Mutex<HashMap<String, EnvironmentSh>>,
}

/// Lightings whose glossy `F = M L` a scene keeps: a view or material change of any of the
/// sessions lit by them costs only the lobe.
pub const KEPT_TRANSFERRED: usize = 4;

/// A lighting's bits and the glossy `F = M L` it gives.
type Transferred = (Vec<u32>, Arc<Vec<[f32; 3]>>);

/// An environment's cubemap projection and its SH coefficients.
type EnvironmentSh = (Arc<ProjectedEnvironment>, Arc<ShLighting>);

/// The cubemap projection and the Haar-to-SH matrix of the scene's layout and order.
#[derive(Debug)]
struct Projections {
    cubemap: CubemapSh,
    haar: HaarToSh,
}

impl ShScene {
    /// Wraps a file.
    pub fn new(file: impl Into<Arc<ShTransportFile>>) -> Self {
        Self {
            file: file.into(),
            gpu: None,
            gpu_glossy: None,
            glossy_materials: Mutex::default(),
            transferred: Mutex::default(),
            projections: OnceLock::new(),
            environments: Mutex::default(),
        }
    }

    /// The order of the basis.
    pub fn order(&self) -> u32 {
        self.file.order
    }

    /// The cubemap the transfer was integrated on (the scene's Haar basis).
    pub fn layout(&self) -> CubemapLayout {
        CubemapLayout::new(self.file.meta.resolution).expect("a read file's resolution is valid")
    }

    fn projections(&self) -> Arc<Projections> {
        self.projections
            .get_or_init(|| {
                let cubemap = CubemapSh::new(self.layout(), self.order());
                let haar = HaarToSh::new(&cubemap);
                Arc::new(Projections { cubemap, haar })
            })
            .clone()
    }

    /// The SH projection of Haar lighting of the scene's basis (validated by the caller).
    pub fn from_haar(&self, lighting: &SparseLighting) -> ShLighting {
        self.projections().haar.convert(lighting)
    }

    /// A named environment in full (its cubemap, every texel), turned by `rotation_deg` about +Y
    /// by the SH rotation and scaled by `2^exposure_ev`. The projection is made once per
    /// environment.
    pub fn environment(
        &self,
        name: &str,
        rotation_deg: f32,
        exposure_ev: f32,
        environments: &EnvironmentLibrary,
    ) -> Result<ShLighting, RenderError> {
        let projected = environments.projected(name, self.layout(), 0.0)?;
        let cached = self
            .environments
            .lock()
            .unwrap()
            .get(name)
            .filter(|(p, _)| Arc::ptr_eq(p, &projected))
            .map(|(_, l)| l.clone());
        let unturned = match cached {
            Some(l) => l,
            None => {
                let l = Arc::new(self.projections().cubemap.project(&projected.cubemap));
                self.environments
                    .lock()
                    .unwrap()
                    .insert(name.to_string(), (projected, l.clone()));
                l
            }
        };
        let turned = if rotation_deg == 0.0 {
            (*unturned).clone()
        } else {
            ShRotation::about_y(self.order(), rotation_deg).apply(&unturned)
        };
        Ok(turned.scaled(2f32.powf(exposure_ev)))
    }

    /// Whether the named environment's SH projection is kept (what
    /// [`crate::http::AppState::warm_environments`] leaves behind).
    pub fn has_projected(&self, name: &str) -> bool {
        self.environments.lock().unwrap().contains_key(name)
    }

    /// The glossy path's materials, per scene material in name order: the baked ones with
    /// `overrides` (by name) swapped in; `None` when the scene has no glossy matrices, or when no
    /// material is overridden and every baked one is Lambertian (the diffuse transfer, with its
    /// higher order and bounced light, serves those).
    ///
    /// A material's reflection parameterization comes from `library`, which integrates each
    /// colourless material once (and warms the families' members at start): a new colour is a
    /// scale of it. No lock is held while one is integrated.
    pub fn glossy_materials(
        &self,
        overrides: &std::collections::BTreeMap<String, scenes::brdf::Material>,
        library: &crate::triple::materials::FamilyLibrary,
    ) -> Option<Arc<Vec<Arc<GlossyMaterial>>>> {
        let glossy = self.file.glossy.as_ref()?;
        let baked = &self.file.meta.materials;
        let lambertian =
            |m: &scenes::brdf::Material| matches!(m, scenes::brdf::Material::Lambertian { .. });
        if overrides.is_empty() && baked.values().all(lambertian) {
            return None;
        }
        Some(Arc::new(
            baked
                .iter()
                .map(|(name, m)| {
                    let m = overrides.get(name).unwrap_or(m);
                    let key = serde_json::to_string(m).expect("materials serialize");
                    if let Some(kept) = self.glossy_materials.lock().unwrap().get(&key) {
                        return kept.clone();
                    }
                    let colourless = library.colourless_parameterization(m);
                    let brdf = scenes::brdf::lobe::ReflectionBrdf::recoloured(&colourless, m);
                    let made = Arc::new(GlossyMaterial::of(brdf, glossy.order));
                    let mut kept = self.glossy_materials.lock().unwrap();
                    kept.entry(key).or_insert(made).clone()
                })
                .collect(),
        ))
    }

    /// The glossy path's `F = M L` under `lighting` (at the glossy order), from the recent ones
    /// when the same lighting was seen.
    ///
    /// # Panics
    /// If the scene has no glossy matrices.
    pub fn transferred(&self, lighting: &ShLighting) -> Arc<Vec<[f32; 3]>> {
        let glossy = self.file.glossy.as_ref().expect("glossy matrices");
        let lighting = lighting.to_order(glossy.order);
        let key: Vec<u32> = lighting
            .coefficients
            .iter()
            .flatten()
            .map(|v| v.to_bits())
            .collect();
        if let Some((_, f)) = self
            .transferred
            .lock()
            .unwrap()
            .iter()
            .find(|(k, _)| *k == key)
        {
            return f.clone();
        }
        let f = Arc::new(super::glossy::transferred(glossy, &lighting));
        let mut kept = self.transferred.lock().unwrap();
        if kept.len() >= KEPT_TRANSFERRED {
            kept.remove(0);
        }
        kept.push((key, f.clone()));
        f
    }

    /// `lighting` at the scene's order (truncated or padded with zeros).
    pub fn at_order<'a>(&self, lighting: &'a ShLighting) -> std::borrow::Cow<'a, ShLighting> {
        if lighting.order == self.order() {
            std::borrow::Cow::Borrowed(lighting)
        } else {
            std::borrow::Cow::Owned(lighting.to_order(self.order()))
        }
    }

    /// Radiance per receiver under `lighting` (any order: see [`Self::at_order`]), on the CPU.
    pub fn radiance(&self, lighting: &ShLighting) -> Vec<[f32; 3]> {
        let f = &self.file;
        relight(
            &f.transfer,
            &f.tints,
            f.indirect.as_ref(),
            &self.at_order(lighting),
        )
    }
}
