//! An SH scene as the server holds it: the transfer vectors, the projections its lighting needs
//! (built on first use), and the environments it has projected.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use protocol::sh::{CubemapSh, ShLighting, ShRotation};
use protocol::{CubemapLayout, SparseLighting};
use scenes::sh::ShTransportFile;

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
    projections: OnceLock<Arc<Projections>>,
    /// Named environments' coefficients at rotation 0 and exposure 0, with the cubemap projection
    /// they were made from (a replaced environment has a new one).
    environments: Mutex<HashMap<String, EnvironmentSh>>,
}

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
