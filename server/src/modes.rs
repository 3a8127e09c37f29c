//! Which files a scene's relighting modes are read from, and what the service asks of a scene's
//! modes, in one place: the HTTP and session code ask here and in [`crate::render::LoadedScene`],
//! so that adding a mode touches neither.
//!
//! A scene `ID` is its wavelet mode's file `ID.rlt` (the host: identity, cameras, environments)
//! and, beside it, one file `ID.MODE.rlt` for each other mode it was baked for
//! ([`SIBLING_MODES`]). A scene baked without the wavelet mode has no `ID.rlt`: its host is then
//! made from its first mode's file ([`ModeFiles::host`]: the same header, its receivers, no
//! matrix), and the scene lists only the modes it was baked for.

use std::path::{Path, PathBuf};

use scenes::transport::{
    Quantization, ReceiverGeometry, SparseTransport, TransportError, TransportMeta,
};
use scenes::WaveletTransportFile;

use crate::render::{ModeFiles, INOUT, SH, TRIPLE};

/// The modes read from files beside the wavelet mode's, in the order a scene lists them.
pub const SIBLING_MODES: [&str; 3] = [TRIPLE, SH, INOUT];

/// The modes that swap materials from the material families (a scene with one of them lists the
/// families in its info).
pub const MATERIAL_MODES: [&str; 2] = [TRIPLE, INOUT];

/// `DIR/ID.MODE.rlt` for the wavelet mode's `DIR/ID.rlt`: the file of `mode` paired with it.
pub fn sibling(wavelet: &Path, mode: &str) -> PathBuf {
    let stem = wavelet
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scene");
    wavelet.with_file_name(format!("{stem}.{mode}.rlt"))
}

/// The other modes whose files lie beside the wavelet file `wavelet`.
pub fn siblings_present(wavelet: &Path) -> Vec<&'static str> {
    SIBLING_MODES
        .into_iter()
        .filter(|m| sibling(wavelet, m).exists())
        .collect()
}

/// For a file `DIR/ID.MODE.rlt` of another mode than the wavelet one, its wavelet file
/// `DIR/ID.rlt` and the mode; `None` for a wavelet file (or any other name).
pub fn host_of(path: &Path) -> Option<(PathBuf, &'static str)> {
    let stem = path.file_stem()?.to_str()?;
    SIBLING_MODES.into_iter().find_map(|mode| {
        let id = stem.strip_suffix(mode)?.strip_suffix('.')?;
        Some((path.with_file_name(format!("{id}.rlt")), mode))
    })
}

/// The header of the file of `mode` at `path`, read without its payload (what a listing of
/// another shard's scenes needs).
pub fn read_header(path: &Path, mode: &str) -> Result<TransportMeta, TransportError> {
    match mode {
        TRIPLE => scenes::triple::TripleTransportFile::read_header(path),
        SH => scenes::sh::ShTransportFile::read_header(path),
        INOUT => scenes::inout::InOutTransportFile::read_header(path),
        _ => WaveletTransportFile::read_header(path),
    }
}

impl ModeFiles {
    /// Whether it holds no mode's file.
    pub fn is_empty(&self) -> bool {
        self.triple.is_none() && self.sh.is_none() && self.inout.is_none()
    }

    /// A host for a scene baked without the wavelet mode: the header and receivers of its first
    /// mode's file in [`SIBLING_MODES`] order, with an empty matrix (no receiver reads a lighting
    /// coefficient), for the other modes to attach to. `None` when it holds no file.
    pub fn host(&self) -> Option<WaveletTransportFile> {
        let vertices =
            |p: &[[f32; 3]], n: &[[f32; 3]], t: &[[u32; 3]]| ReceiverGeometry::Vertices {
                positions: p.to_vec(),
                normals: n.to_vec(),
                triangles: t.to_vec(),
            };
        let (meta, geometry) = match (&self.triple, &self.sh, &self.inout) {
            (Some(t), _, _) => (&t.meta, vertices(&t.positions, &t.normals, &t.triangles)),
            (None, Some(s), _) => (&s.meta, s.geometry.clone()),
            (None, None, Some(i)) => (&i.meta, vertices(&i.positions, &i.normals, &i.triangles)),
            (None, None, None) => return None,
        };
        let receivers = match &geometry {
            ReceiverGeometry::Vertices { positions, .. } => positions.len(),
            ReceiverGeometry::Pixels { camera, .. } => (camera.width * camera.height) as usize,
        };
        let layout = protocol::CubemapLayout::new(meta.resolution).ok()?;
        let rows = vec![Vec::<(u32, f32)>::new(); receivers];
        Some(WaveletTransportFile {
            meta: TransportMeta {
                receivers: receivers as u32,
                ..meta.clone()
            },
            geometry,
            tints: vec![[1.0; 3]; receivers],
            transport: SparseTransport::from_rows(layout, &rows, 4096, Quantization::I16),
            indirect: None,
        })
    }

    /// The other modes' transports beside the wavelet transport at `wavelet` (those that exist),
    /// and the `(file, error)` of each that could not be read (its mode is left out).
    pub fn read_beside(wavelet: &Path) -> (ModeFiles, Vec<(String, String)>) {
        fn read<T>(
            path: PathBuf,
            read: fn(&Path) -> Result<T, scenes::transport::TransportError>,
            failed: &mut Vec<(String, String)>,
        ) -> Option<T> {
            if !path.exists() {
                return None;
            }
            read(&path)
                .map_err(|e| {
                    tracing::error!(file = %path.display(), error = %e, "skipping unreadable transport");
                    failed.push((path.display().to_string(), e.to_string()));
                })
                .ok()
        }
        let mut failed = Vec::new();
        let files = ModeFiles {
            triple: read(
                sibling(wavelet, TRIPLE),
                scenes::triple::TripleTransportFile::read,
                &mut failed,
            ),
            sh: read(
                sibling(wavelet, SH),
                scenes::sh::ShTransportFile::read,
                &mut failed,
            ),
            inout: read(
                sibling(wavelet, INOUT),
                scenes::inout::InOutTransportFile::read,
                &mut failed,
            ),
        };
        (files, failed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn siblings_and_their_hosts_round_trip() {
        let wavelet = Path::new("/scenes/bunny.vertices.rlt");
        for mode in SIBLING_MODES {
            let file = sibling(wavelet, mode);
            assert_eq!(
                file,
                PathBuf::from(format!("/scenes/bunny.vertices.{mode}.rlt"))
            );
            assert_eq!(host_of(&file), Some((wavelet.to_path_buf(), mode)));
        }
        // A wavelet file, and names that only look like siblings, have no host.
        assert_eq!(host_of(wavelet), None);
        assert_eq!(host_of(Path::new("/scenes/bunnytriple.rlt")), None);
        assert_eq!(host_of(Path::new("/scenes/triple.rlt")), None);
    }
}
