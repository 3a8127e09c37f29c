//! An in–out scene as the server holds it: the factor transport, the vertices' local frames, the
//! materials' outgoing factors (baked, and any overrides projected onto the baked incoming
//! factors), and the factor light of the most recent lightings.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

use glam::Vec3;
use protocol::SparseLighting;
use scenes::brdf::factor::project;
use scenes::brdf::Material;
use scenes::inout::InOutTransportFile;

use super::gpu::GpuInOut;
use super::{exit, factor_light, lighting_key, VertexFrames, ViewFactors};
use crate::evaluate::RelightError;
use crate::triple::materials::MaterialError;

/// Lightings whose factor light a scene keeps: a view or material change of any session lit by
/// one of them costs the view step only.
pub const KEPT_LIGHTINGS: usize = 4;

/// A lighting's terms as bits, and its factor light.
type Lit = (Vec<(u32, [u32; 3])>, Arc<Vec<[f32; 3]>>);

/// A baked in–out transport and what its frames reuse.
#[derive(Debug)]
pub struct InOutScene {
    /// The factor tables, transport, mesh and header.
    pub file: Arc<InOutTransportFile>,
    /// Positions and local frames of the vertices.
    pub frames: VertexFrames,
    /// Per material (name order), the outgoing factors as baked.
    baked: Arc<Vec<Arc<ViewFactors>>>,
    /// Overridden materials' projected factors, by material name and JSON.
    projected: Mutex<HashMap<(String, String), Arc<ViewFactors>>>,
    /// The most recent lightings' factor light, newest last.
    lit: Mutex<Vec<Lit>>,
    /// The transport on the GPU, when the scene's wavelet transport is there and this one fits.
    pub gpu: Option<GpuInOut>,
}

impl InOutScene {
    /// Wraps a file.
    pub fn new(file: impl Into<Arc<InOutTransportFile>>) -> Self {
        let file: Arc<InOutTransportFile> = file.into();
        Self {
            frames: VertexFrames::new(&file.positions, &file.normals),
            baked: Arc::new(
                file.materials
                    .iter()
                    .map(|m| Arc::new(ViewFactors::new(m.tables.clone())))
                    .collect(),
            ),
            projected: Mutex::default(),
            lit: Mutex::default(),
            gpu: None,
            file,
        }
    }

    /// The scene's materials as baked, by name.
    pub fn baked_materials(&self) -> &BTreeMap<String, Material> {
        &self.file.meta.materials
    }

    /// The outgoing factors of every scene material (name order), with `overrides` (by name)
    /// projected onto the baked material's incoming factors; an override the projection leaves
    /// beyond the bake's error bound is refused ([`MaterialError::NotRepresentable`]).
    pub fn materials(
        &self,
        overrides: &BTreeMap<String, Material>,
    ) -> Result<Arc<Vec<Arc<ViewFactors>>>, MaterialError> {
        if overrides.is_empty() {
            return Ok(self.baked.clone());
        }
        let mut out = self.baked.as_ref().clone();
        for (i, name) in self.file.meta.materials.keys().enumerate() {
            let Some(m) = overrides.get(name) else {
                continue;
            };
            m.validate().map_err(|message| MaterialError::Invalid {
                name: name.clone(),
                message,
            })?;
            let key = (
                name.clone(),
                serde_json::to_string(m).expect("materials serialize"),
            );
            if let Some(t) = self.projected.lock().unwrap().get(&key) {
                out[i] = t.clone();
                continue;
            }
            let (tables, error) = project(m, &self.file.materials[i].tables);
            if error > self.file.bound {
                return Err(MaterialError::NotRepresentable {
                    name: name.clone(),
                    error,
                    bound: self.file.bound,
                    factors: tables.len(),
                });
            }
            let tables = Arc::new(ViewFactors::new(tables));
            self.projected.lock().unwrap().insert(key, tables.clone());
            out[i] = tables;
        }
        Ok(Arc::new(out))
    }

    /// Factors per vertex, `K`.
    pub fn factors(&self) -> usize {
        self.file.transport.factors() as usize
    }

    /// The factor light of `lighting` (see [`factor_light`]), from the cache when a recent frame
    /// had the same lighting.
    pub fn factor_light(
        &self,
        lighting: &SparseLighting,
    ) -> Result<Arc<Vec<[f32; 3]>>, RelightError> {
        let key = lighting_key(lighting);
        if let Some((_, light)) = self.lit.lock().unwrap().iter().find(|(k, _)| *k == key) {
            return Ok(light.clone());
        }
        let light = Arc::new(factor_light(
            &self.file.transport,
            self.file.positions.len(),
            lighting,
        )?);
        let mut lit = self.lit.lock().unwrap();
        if lit.len() >= KEPT_LIGHTINGS {
            lit.remove(0);
        }
        lit.push((key, light.clone()));
        Ok(light)
    }

    /// Every vertex's radiance towards `eye` under `lighting` with `materials`' outgoing factors
    /// ([`Self::materials`]).
    pub fn radiance(
        &self,
        materials: &[Arc<ViewFactors>],
        lighting: &SparseLighting,
        eye: Vec3,
    ) -> Result<Vec<[f32; 3]>, RelightError> {
        let light = self.factor_light(lighting)?;
        Ok(exit(
            &self.frames,
            &self.file.vertex_material,
            materials,
            &light,
            self.factors(),
            eye,
        ))
    }
}
