//! Material families: the lobe tables of one BRDF kind over a grid of its parameter, built once per
//! lighting basis, independent of any scene, and cached on disk, so that the triple-product mode
//! swaps any member in at run time without rebaking.
//!
//! A family is a lobe kind and its grid ([`FamilySpec`]); its members are the kind at each grid
//! value. A material belongs to a family when its [`LobeShape`] is one of the members'
//! ([`FamilySpec::member_of`]); its colours (specular and diffuse reflectance, Fresnel) are not in
//! the table and change freely ([`super::lobe::ReflectionBrdf`]).
//!
//! The family file (`.rlb`) shares the transport files' container ([`crate::transport`]):
//!
//! ```text
//! magic      8 bytes  "RLBRDFS\0"
//! version    u32      FamilyFile::VERSION
//! header_len u32      bytes of the JSON header
//! header     JSON     FamilyMeta (family, basis and reflection grid resolutions, tolerance)
//! payload    arrays   per member: reflection grid resolution (u32 ×1), row offsets (u32),
//!                     indices (u32), values (f32)
//! checksum   u32      CRC-32 (IEEE) of every byte before it
//! ```

use std::path::{Path, PathBuf};
use std::sync::Arc;

use protocol::CubemapLayout;
use serde::{Deserialize, Serialize};

use super::lobe::LobeShape;
use super::table::LobeTable;
use super::Material;
use crate::transport::{open, put, read_file, seal, write_atomic, Reader, TransportError};

/// The lobe kinds a family can hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FamilyKind {
    /// Normalized Phong, by exponent ([`Material::Phong`]).
    Phong,
    /// GGX rough conductor, by α ([`Material::RoughConductor`]).
    Ggx,
    /// GGX coat over a diffuse base, by α, with Mitsuba's default coat (`int_ior` 1.49)
    /// ([`Material::RoughPlastic`]).
    RoughPlastic,
}

impl FamilyKind {
    /// Every kind, in the order scenes list them.
    pub const ALL: [FamilyKind; 3] = [FamilyKind::Phong, FamilyKind::Ggx, FamilyKind::RoughPlastic];

    /// The wire name (`phong`, `ggx`, `rough_plastic`).
    pub fn name(self) -> &'static str {
        match self {
            FamilyKind::Phong => "phong",
            FamilyKind::Ggx => "ggx",
            FamilyKind::RoughPlastic => "rough_plastic",
        }
    }

    /// The kind a wire name names.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The parameter the grid runs over (`exponent` or `alpha`).
    pub fn parameter(self) -> &'static str {
        match self {
            FamilyKind::Phong => "exponent",
            FamilyKind::Ggx | FamilyKind::RoughPlastic => "alpha",
        }
    }

    /// The default grid: GGX α from 0.05 to 1, Phong exponents from 1 to 1000.
    pub fn default_grid(self) -> Vec<f32> {
        match self {
            FamilyKind::Phong => vec![
                1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0, 200.0, 500.0, 1000.0,
            ],
            FamilyKind::Ggx | FamilyKind::RoughPlastic => vec![
                0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0,
            ],
        }
    }

    /// The lobe of the member with parameter `value`.
    pub fn shape(self, value: f32) -> LobeShape {
        match self {
            FamilyKind::Phong => LobeShape::Phong { exponent: value },
            FamilyKind::Ggx => LobeShape::Ggx {
                alpha: value,
                coat_eta: None,
            },
            // The coat's relative index is its `int_ior` ([`super::RoughPlastic::new`]).
            FamilyKind::RoughPlastic => LobeShape::Ggx {
                alpha: value,
                coat_eta: Some(ROUGH_PLASTIC_IOR),
            },
        }
    }

    /// The member with parameter `value` and every other parameter at its default: the material
    /// a request's `{"type": ..., "<parameter>": value}` names (its colours white or the
    /// manifest's defaults, a conductor without a complex index).
    pub fn member(self, value: f32) -> Material {
        match self {
            FamilyKind::Phong => Material::Phong {
                exponent: value,
                specular_reflectance: super::default_phong_specular(),
                diffuse_reflectance: [0.0; 3],
            },
            FamilyKind::Ggx => Material::RoughConductor {
                alpha: value,
                specular_reflectance: super::default_rgb_one(),
                eta: None,
                k: None,
            },
            FamilyKind::RoughPlastic => Material::RoughPlastic {
                alpha: value,
                int_ior: super::default_ior(),
                diffuse_reflectance: super::default_diffuse(),
                specular_reflectance: super::default_specular(),
            },
        }
    }

    /// The kind of family `material` could belong to (none for Lambertian materials, which need
    /// no table).
    pub fn of(material: &Material) -> Option<Self> {
        match material {
            Material::Lambertian { .. } => None,
            Material::Phong { .. } => Some(FamilyKind::Phong),
            Material::RoughConductor { .. } => Some(FamilyKind::Ggx),
            Material::RoughPlastic { .. } => Some(FamilyKind::RoughPlastic),
        }
    }
}

/// The rough plastic family's coat index of refraction (Mitsuba's default `int_ior`).
pub const ROUGH_PLASTIC_IOR: f32 = 1.49;

/// A family: a kind and its parameter grid (ascending).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilySpec {
    /// The lobe kind.
    pub kind: FamilyKind,
    /// The parameter at each member, ascending.
    pub grid: Vec<f32>,
}

/// Why a material is not a member of a family.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MembershipError {
    /// The material's kind is another family's.
    #[error("a {material} material is not in the {family} family")]
    OtherKind {
        material: &'static str,
        family: &'static str,
    },
    /// The parameter lies outside the grid.
    #[error("{parameter} {value} outside the {family} family's range {min}..={max}")]
    OutOfRange {
        family: &'static str,
        parameter: &'static str,
        value: f32,
        min: f32,
        max: f32,
    },
    /// The parameter lies between grid values.
    #[error("{parameter} {value} is not on the {family} family's grid; nearest members: {below} and {above}")]
    OffGrid {
        family: &'static str,
        parameter: &'static str,
        value: f32,
        below: f32,
        above: f32,
    },
    /// A parameter the table depends on differs from the family's (a rough plastic's coat).
    #[error("{0}")]
    Unsupported(String),
}

impl FamilySpec {
    /// The kind with its default grid.
    pub fn default_for(kind: FamilyKind) -> Self {
        Self {
            kind,
            grid: kind.default_grid(),
        }
    }

    /// The member `material` is: the index of its parameter on the grid (within a relative 1e-4).
    pub fn member_of(&self, material: &Material) -> Result<usize, MembershipError> {
        let (family, parameter) = (self.kind.name(), self.kind.parameter());
        let value = match (self.kind, material) {
            (FamilyKind::Phong, Material::Phong { exponent, .. }) => *exponent,
            (FamilyKind::Ggx, Material::RoughConductor { alpha, .. }) => *alpha,
            (FamilyKind::RoughPlastic, Material::RoughPlastic { alpha, int_ior, .. }) => {
                if (*int_ior - ROUGH_PLASTIC_IOR).abs() > 1e-4 {
                    return Err(MembershipError::Unsupported(format!(
                        "the rough_plastic family's coat has int_ior 1.49, not {int_ior}"
                    )));
                }
                *alpha
            }
            _ => {
                return Err(MembershipError::OtherKind {
                    material: FamilyKind::of(material).map_or("lambertian", FamilyKind::name),
                    family,
                })
            }
        };
        let (min, max) = (self.grid[0], *self.grid.last().unwrap());
        let near = |g: f32| (g - value).abs() <= 1e-4 * g.abs().max(1e-3);
        if let Some(i) = self.grid.iter().position(|&g| near(g)) {
            return Ok(i);
        }
        if !(min..=max).contains(&value) {
            return Err(MembershipError::OutOfRange {
                family,
                parameter,
                value,
                min,
                max,
            });
        }
        let above = self.grid.partition_point(|&g| g < value);
        Err(MembershipError::OffGrid {
            family,
            parameter,
            value,
            below: self.grid[above - 1],
            above: self.grid[above],
        })
    }
}

/// What a family file was built for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilyMeta {
    /// The family.
    pub family: FamilySpec,
    /// Face resolution of the lighting basis the rows are in.
    pub resolution: u32,
    /// Face resolution of the coarsest reflection-direction grid; narrower lobes get finer ones
    /// ([`LobeShape::reflection_grid`]).
    pub reflection_resolution: u32,
    /// Relative L2 truncation tolerance per row.
    pub tolerance: f32,
}

impl FamilyMeta {
    /// The file name this family is cached under in a cache directory.
    pub fn file_name(&self) -> String {
        format!(
            "{}-{}-r{}-tol{:e}.rlb",
            self.family.kind.name(),
            self.resolution,
            self.reflection_resolution,
            self.tolerance
        )
    }
}

/// A family's lobe tables, one per grid value.
#[derive(Clone, Debug, PartialEq)]
pub struct FamilyFile {
    /// What the tables are.
    pub meta: FamilyMeta,
    /// Per member (grid order), shared: a material that is a member holds its table without a
    /// copy.
    pub tables: Vec<Arc<LobeTable>>,
}

impl FamilyFile {
    /// Magic bytes.
    pub const MAGIC: [u8; 8] = *b"RLBRDFS\0";
    /// Format version this build writes and reads.
    pub const VERSION: u32 = 2;

    /// Tabulates every member, each on the reflection grid its lobe's width asks for.
    pub fn build(meta: FamilyMeta) -> Result<Self, String> {
        let layout = CubemapLayout::new(meta.resolution).map_err(|e| e.to_string())?;
        CubemapLayout::new(meta.reflection_resolution).map_err(|e| e.to_string())?;
        if meta.family.grid.is_empty()
            || meta.family.grid.windows(2).any(|w| w[0] >= w[1])
            || meta
                .family
                .grid
                .iter()
                .any(|g| !(g.is_finite() && *g > 0.0))
        {
            return Err("a family's grid must be positive and ascending".into());
        }
        let tables = meta
            .family
            .grid
            .iter()
            .map(|&g| {
                let shape = meta.family.kind.shape(g);
                let grid = shape.reflection_grid(meta.reflection_resolution);
                Arc::new(LobeTable::build(
                    shape,
                    layout,
                    CubemapLayout::new(grid).expect("a power of two in 8..=64"),
                    meta.tolerance,
                ))
            })
            .collect();
        Ok(Self { meta, tables })
    }

    /// The cached family in `dir`, built and written there first if it is missing or unreadable
    /// (a stale or corrupt file is rebuilt, and replaced atomically).
    pub fn cached(dir: &Path, meta: FamilyMeta) -> Result<(Self, PathBuf), TransportError> {
        let path = dir.join(meta.file_name());
        if let Ok(f) = Self::read(&path) {
            if f.meta == meta {
                return Ok((f, path));
            }
        }
        let f = Self::build(meta).map_err(|what| TransportError::Malformed {
            path: path.display().to_string(),
            what,
        })?;
        f.write(&path)?;
        Ok((f, path))
    }

    /// Bytes of every member's rows in memory.
    pub fn bytes(&self) -> usize {
        self.tables.iter().map(|t| t.bytes()).sum()
    }

    /// Serializes the whole file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.meta).expect("meta serializes");
        let mut out = Vec::with_capacity(self.bytes() + 64);
        for t in &self.tables {
            put(
                &mut out,
                [t.reflections.resolution()].into_iter(),
                u32::to_le_bytes,
            );
            put(&mut out, t.offsets.iter().copied(), u32::to_le_bytes);
            put(&mut out, t.indices.iter().copied(), u32::to_le_bytes);
            put(&mut out, t.values.iter().copied(), f32::to_le_bytes);
        }
        seal(Self::MAGIC, Self::VERSION, &header, &out)
    }

    /// Writes atomically.
    pub fn write(&self, path: &Path) -> Result<(), TransportError> {
        write_atomic(path, &self.to_bytes())
    }

    /// Reads and validates a file.
    pub fn read(path: &Path) -> Result<Self, TransportError> {
        read_file(path, Self::from_bytes)
    }

    /// Parses and validates bytes; `name` is used in messages.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, TransportError> {
        open(bytes, Self::MAGIC, Self::VERSION, name)?.parse(read_payload)
    }
}

fn read_payload(meta: FamilyMeta, r: &mut Reader) -> Result<FamilyFile, String> {
    let layout = CubemapLayout::new(meta.resolution).map_err(|e| e.to_string())?;
    let mut tables = Vec::with_capacity(meta.family.grid.len());
    for m in 0..meta.family.grid.len() {
        let grid = match r.u32s("reflection grid")?[..] {
            [g] => g,
            _ => return Err(format!("member {m}: bad reflection grid")),
        };
        let reflections = CubemapLayout::new(grid).map_err(|e| format!("member {m}: {e}"))?;
        let rows = reflections.texel_count();
        let offsets = r.u32s("row offsets")?;
        let indices = r.u32s("indices")?;
        let values = r.f32s("values")?;
        if offsets.len() != rows + 1
            || offsets[0] != 0
            || offsets.windows(2).any(|w| w[0] > w[1])
            || offsets[rows] as usize != indices.len()
            || values.len() != indices.len()
        {
            return Err(format!("member {m}: inconsistent rows"));
        }
        let table = LobeTable {
            layout,
            reflections,
            offsets,
            indices,
            values,
        };
        for e in 0..rows {
            let (i, _) = table.row(e);
            if i.windows(2).any(|w| w[0] >= w[1])
                || i.last()
                    .is_some_and(|&x| x as usize >= layout.texel_count())
            {
                return Err(format!(
                    "member {m}, row {e}: indices out of order or range"
                ));
            }
        }
        tables.push(Arc::new(table));
    }
    Ok(FamilyFile { meta, tables })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta() -> FamilyMeta {
        FamilyMeta {
            family: FamilySpec {
                kind: FamilyKind::Ggx,
                grid: vec![0.2, 0.5],
            },
            resolution: 8,
            reflection_resolution: 8,
            tolerance: 1e-2,
        }
    }

    #[test]
    fn a_member_is_what_a_body_naming_only_its_parameter_reads_as() {
        for (kind, name) in [
            (FamilyKind::Phong, "phong"),
            (FamilyKind::Ggx, "rough_conductor"),
            (FamilyKind::RoughPlastic, "rough_plastic"),
        ] {
            let spec = FamilySpec::default_for(kind);
            for (i, &v) in spec.grid.iter().enumerate() {
                let body = serde_json::json!({"type": name, kind.parameter(): v});
                let read: Material = serde_json::from_value(body).unwrap();
                assert_eq!(kind.member(v), read, "{name} {v}");
                assert_eq!(spec.member_of(&read), Ok(i));
            }
        }
    }

    #[test]
    fn family_files_round_trip_and_refuse_damage() {
        let f = FamilyFile::build(meta()).unwrap();
        let bytes = f.to_bytes();
        assert_eq!(FamilyFile::from_bytes(&bytes, "f").unwrap(), f);
        let mut flipped = bytes.clone();
        flipped[bytes.len() / 2] ^= 1;
        assert!(matches!(
            FamilyFile::from_bytes(&flipped, "f"),
            Err(TransportError::Checksum { .. })
        ));
        assert!(matches!(
            FamilyFile::from_bytes(&bytes[..bytes.len() - 9], "f"),
            Err(TransportError::Truncated { .. })
        ));
        let dir = std::env::temp_dir().join(format!("relight-family-{}", std::process::id()));
        let (built, path) = FamilyFile::cached(&dir, meta()).unwrap();
        let (again, _) = FamilyFile::cached(&dir, meta()).unwrap();
        assert_eq!(built, again);
        // A corrupt cache entry is rebuilt.
        std::fs::write(&path, &flipped).unwrap();
        assert_eq!(FamilyFile::cached(&dir, meta()).unwrap().0, f);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn membership_names_the_reason() {
        let spec = FamilySpec::default_for(FamilyKind::Ggx);
        let ggx = |alpha| Material::RoughConductor {
            alpha,
            specular_reflectance: [1.0; 3],
            eta: None,
            k: None,
        };
        assert_eq!(spec.member_of(&ggx(0.2)), Ok(4));
        assert!(matches!(
            spec.member_of(&ggx(0.01)),
            Err(MembershipError::OutOfRange { .. })
        ));
        assert!(matches!(
            spec.member_of(&ggx(0.22)),
            Err(MembershipError::OffGrid { below, above, .. }) if below == 0.2 && above == 0.25
        ));
        assert!(matches!(
            spec.member_of(&Material::Lambertian { albedo: [0.5; 3] }),
            Err(MembershipError::OtherKind { .. })
        ));
    }
}
