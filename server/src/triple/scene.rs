//! A triple-product scene as the server holds it, and the per-session cache that makes
//! one-thing-at-a-time edits cheap.

use std::collections::BTreeMap;
use std::hash::{Hash, Hasher};
use std::sync::Arc;

use glam::Vec3;
use protocol::{Camera, SparseLighting};
use scenes::brdf::Material;
use scenes::triple::TripleTransportFile;

use super::gpu::{GpuTriple, TripleInputs};
use super::materials::{FamilyLibrary, MaterialError};
use super::{relight_for, select_for, LightingProducts, TripleMaterial, VertexLobe};

/// A baked triple-product transport and the materials it was baked with (name order, the indices
/// of [`TripleTransportFile::vertex_material`]).
#[derive(Debug)]
pub struct TripleScene {
    /// The visibility rows, mesh and header.
    pub file: Arc<TripleTransportFile>,
    /// The visibility and mesh on the GPU, when the scene's wavelet transport is there too (whose
    /// frame slots, rasterizer and display stages the mode's frames use).
    pub gpu: Option<GpuTriple>,
}

/// The materials of one frame: per scene material (name order), ready for the triple product.
#[derive(Clone)]
pub struct FrameMaterials {
    /// Per scene material.
    pub materials: Arc<Vec<TripleMaterial>>,
    /// Identifies the choice (equal keys, equal materials).
    pub key: u64,
}

/// What a session keeps between frames: the lighting products of its current lighting and
/// materials, and the lobe selection of its current view and materials (and, for its GPU frames,
/// the vertices that may face its camera). A view change keeps the products (and makes those the
/// new view needs); a lighting change keeps the selection.
#[derive(Default)]
pub struct TripleCache {
    products: Option<(u64, LightingProducts)>,
    selection: Option<(u64, Vec<VertexLobe>)>,
    facing: Option<(Camera, Arc<[bool]>)>,
}

impl TripleScene {
    /// Wraps a file.
    pub fn new(file: impl Into<Arc<TripleTransportFile>>) -> Self {
        Self {
            file: file.into(),
            gpu: None,
        }
    }

    /// The vertices that may face `camera` ([`crate::raster::vertices_facing`] of the scene's
    /// mesh), kept in `cache` for the session's next frame from the same camera (a lighting or
    /// material edit): what a GPU frame selects, makes products for and gathers.
    pub fn facing(&self, camera: &Camera, cache: &mut TripleCache) -> Arc<[bool]> {
        if let Some((kept, facing)) = &cache.facing {
            if kept == camera {
                return facing.clone();
            }
        }
        let mesh = crate::raster::RasterMesh {
            positions: &self.file.positions,
            triangles: &self.file.triangles,
        };
        let facing: Arc<[bool]> = crate::raster::vertices_facing(mesh, camera).into();
        cache.facing = Some((*camera, facing.clone()));
        facing
    }

    /// The scene's materials as baked, by name.
    pub fn baked_materials(&self) -> &BTreeMap<String, Material> {
        &self.file.meta.materials
    }

    /// The baked materials with `overrides` (by material name) swapped in, resolved through
    /// `library` (blocking the first time a family is used: its tables are read or built).
    pub fn materials(
        &self,
        overrides: &BTreeMap<String, Material>,
        library: &FamilyLibrary,
    ) -> Result<FrameMaterials, MaterialError> {
        let layout = self.file.visibility.layout;
        let mut hasher = std::collections::hash_map::DefaultHasher::new();
        let materials = self
            .baked_materials()
            .iter()
            .map(|(name, baked)| {
                let m = overrides.get(name).unwrap_or(baked);
                serde_json::to_string(m).unwrap().hash(&mut hasher);
                library.material(name, m, layout)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(FrameMaterials {
            materials: Arc::new(materials),
            key: hasher.finish(),
        })
    }

    /// Per vertex RGB exit radiance towards a camera at `eye` (world space), reusing what `cache`
    /// holds for the same lighting and materials or the same view and materials.
    pub fn radiance(
        &self,
        materials: &FrameMaterials,
        lighting: &SparseLighting,
        eye: Vec3,
        cache: &mut TripleCache,
    ) -> Vec<[f32; 3]> {
        self.radiance_for(materials, lighting, eye, cache, None)
    }

    /// [`Self::radiance`] at the vertices `read` marks (all with `None`), zero at the others
    /// ([`relight_for`]): a frame whose cached view reads only those.
    pub fn radiance_for(
        &self,
        materials: &FrameMaterials,
        lighting: &SparseLighting,
        eye: Vec3,
        cache: &mut TripleCache,
        read: Option<&[bool]>,
    ) -> Vec<[f32; 3]> {
        let inputs = self.inputs_for(materials, lighting, eye, cache, read, |_| true);
        relight_for(
            &self.file.visibility,
            inputs.selection,
            inputs.products,
            read,
        )
    }

    /// What a frame towards `eye` reads, brought up to date in `cache`: the lobe selection of the
    /// view and the lighting products it needs (the CPU's part of a GPU frame), for the vertices
    /// `read` marks (all with `None`; the others get zero lobes, and the gather zero radiance:
    /// a frame whose view reads none of them, as [`crate::raster::vertices_facing`] finds).
    ///
    /// The scene's GPU makes the products of the materials it should
    /// ([`GpuTriple::prefers_device_products`]); the CPU makes the others (all of them without a
    /// GPU).
    pub fn inputs<'c>(
        &self,
        materials: &'c FrameMaterials,
        lighting: &SparseLighting,
        eye: Vec3,
        cache: &'c mut TripleCache,
        read: Option<&[bool]>,
    ) -> TripleInputs<'c> {
        let on_cpu: Vec<bool> = materials
            .materials
            .iter()
            .map(|m| {
                !self
                    .gpu
                    .as_ref()
                    .is_some_and(|g| g.prefers_device_products(&m.table))
            })
            .collect();
        self.inputs_for(materials, lighting, eye, cache, read, |m| {
            on_cpu[m as usize]
        })
    }

    /// [`Self::inputs`] with the products of the vertices `read` marks only (all with `None`),
    /// those of the materials `make` names made on the CPU.
    fn inputs_for<'c>(
        &self,
        materials: &'c FrameMaterials,
        lighting: &SparseLighting,
        eye: Vec3,
        cache: &'c mut TripleCache,
        read: Option<&[bool]>,
        make: impl Fn(u16) -> bool,
    ) -> TripleInputs<'c> {
        let f = &self.file;
        let view_key = {
            let mut h = std::collections::hash_map::DefaultHasher::new();
            (materials.key, eye.to_array().map(f32::to_bits), read).hash(&mut h);
            h.finish()
        };
        let lighting_key = {
            let mut h = std::collections::hash_map::DefaultHasher::new();
            materials.key.hash(&mut h);
            for t in &lighting.terms {
                (t.index, t.rgb.map(f32::to_bits)).hash(&mut h);
            }
            h.finish()
        };
        if cache.selection.as_ref().map(|s| s.0) != Some(view_key) {
            let selection = select_for(
                &f.positions,
                &f.normals,
                &f.vertex_material,
                &materials.materials,
                eye,
                read,
            );
            cache.selection = Some((view_key, selection));
        }
        match &mut cache.products {
            Some((key, _)) if *key == lighting_key => {}
            // A new lighting: the products' buffers are reused for its products.
            Some((key, products)) => {
                products.set_lighting(lighting);
                *key = lighting_key;
            }
            None => {
                cache.products = Some((
                    lighting_key,
                    LightingProducts::new(f.visibility.layout, lighting),
                ))
            }
        }
        let selection = &cache.selection.as_ref().unwrap().1;
        let products = &mut cache.products.as_mut().unwrap().1;
        products.prepare_rows(&materials.materials, selection, read, make);
        TripleInputs {
            materials: &materials.materials,
            selection,
            products,
            lighting_key,
        }
    }
}
