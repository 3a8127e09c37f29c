//! Fuzz targets: each takes arbitrary bytes, feeds them to one decoder of untrusted input the way
//! the server does, and panics only when that decoder (or what the server does next with its
//! output) breaks a property: a panic inside, or a decoded value that does not survive its own
//! round trip. Errors are the expected answer to bad input and pass.
//!
//! `tests/targets.rs` runs every target over the committed corpus (`corpus/<target>/`: valid
//! inputs, and in `corpus/<target>/regressions/` every input that once failed), then over
//! proptest-generated mutations of the corpus and arbitrary bytes, `RELIGHT_FUZZ_CASES` cases a
//! target (1,000 by default, the smoke run of the test command). Only stable Rust exists where this
//! runs, so `cargo fuzz` (nightly, libFuzzer) is out; proptest's shrinking turns a failure into a
//! small input to keep as a regression file.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use protocol::api::{LightingSpec, RenderRequest};
use protocol::stream::{ControlMessage, FrameHeader};
use protocol::SparseLighting;
use server::http::{AppState, Limits};
use server::render::{render_encoded, EnvironmentLibrary, FrameLimits, FrameMode};

/// The targets, by the name of their corpus folder.
pub const TARGETS: [&str; 10] = [
    "control_message",
    "render_request",
    "frame_header",
    "transport",
    "triple_transport",
    "sh_transport",
    "inout_transport",
    "part_file",
    "environment",
    "api_keys",
];

/// Runs target `name` on `bytes`; whether the input was accepted all the way (parsed, and
/// rendered or loaded where the target goes that far), which every corpus seed must be.
pub fn run(name: &str, bytes: &[u8]) -> bool {
    match name {
        "control_message" => control_message(bytes),
        "render_request" => render_request(bytes),
        "frame_header" => frame_header(bytes),
        "transport" => transport(bytes),
        "triple_transport" => triple_transport(bytes),
        "sh_transport" => sh_transport(bytes),
        "inout_transport" => inout_transport(bytes),
        "part_file" => part_file(bytes),
        "environment" => environment(bytes),
        "api_keys" => api_keys(bytes),
        other => panic!("no fuzz target {other}"),
    }
}

/// The corpus folder of a target.
pub fn corpus_dir(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(name)
}

/// The corpus files of a target, regressions included, sorted by path.
pub fn corpus(name: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = Vec::new();
    for dir in [corpus_dir(name), corpus_dir(name).join("regressions")] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries {
            let path = e.unwrap().path();
            if path.is_file() {
                let bytes = std::fs::read(&path).unwrap();
                files.push((path, bytes));
            }
        }
    }
    files.sort();
    files
}

/// The plane scene of the corpus and the bundled environments, loaded once: what requests and
/// control messages are checked and rendered against.
fn state() -> &'static AppState {
    static STATE: OnceLock<AppState> = OnceLock::new();
    STATE.get_or_init(|| {
        let envs = EnvironmentLibrary::from_dir(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/assets/envs"),
        )
        .unwrap();
        let state = AppState::new(envs, Limits::default());
        let bytes = std::fs::read(corpus_dir("transport").join("plane.rlt")).unwrap();
        let file = scenes::wavelet::WaveletTransportFile::from_bytes(&bytes, "plane.rlt").unwrap();
        state
            .insert_scene("plane", file, Default::default())
            .unwrap();
        state
    })
}

/// Frames the targets render are small: the limits a server would set, scaled down.
const LIMITS: FrameLimits = FrameLimits {
    max_terms: 2000,
    max_image_side: 96,
};

/// A WebSocket control message, parsed as the session parses it ([`ControlMessage::parse`], which
/// must give what serde's derived parser gives, message or error), then checked as the session
/// checks it; a parsed message serializes and parses back to itself.
pub fn control_message(bytes: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return false;
    };
    let parsed = ControlMessage::parse(text);
    match (&parsed, serde_json::from_str::<ControlMessage>(text)) {
        (Ok(a), Ok(b)) => assert_eq!(a, &b, "the direct parse of {text}"),
        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string(), "the errors for {text}"),
        (a, b) => panic!("{text}: the session's parse gave {a:?}, the derived parser {b:?}"),
    }
    let Ok(msg) = parsed else {
        return false;
    };
    // A number too large for its f32 field parses as an infinity, which JSON cannot write back
    // (it becomes null): such a message must be refused by what checks it next.
    let finite = match serde_json::from_str::<ControlMessage>(&serde_json::to_string(&msg).unwrap())
    {
        Ok(again) => {
            assert_eq!(again, msg, "control message round trip");
            true
        }
        Err(_) => false,
    };
    let accepted = control_message_checks(&msg);
    assert!(
        finite || !accepted,
        "a message with a non-finite number was accepted: {text}"
    );
    accepted
}

fn control_message_checks(msg: &ControlMessage) -> bool {
    let state = state();
    let scene = state.scenes.read().unwrap()["plane"].clone();
    let resolution = scene.file.meta.resolution;
    match msg {
        ControlMessage::UpdateLighting {
            resolution: r,
            changes,
            ..
        } => SparseLighting {
            resolution: *r,
            terms: changes.clone(),
        }
        .validate_for(resolution)
        .is_ok(),
        ControlMessage::SetLighting { lighting, .. } => render_encoded(
            &scene,
            &FrameMode::Wavelet,
            lighting,
            None,
            &Default::default(),
            &state.environments,
            &LIMITS,
        )
        .is_ok(),
        ControlMessage::SetView { view, .. } => render_encoded(
            &scene,
            &FrameMode::Wavelet,
            &flat_lighting(resolution),
            Some(view),
            &Default::default(),
            &state.environments,
            &LIMITS,
        )
        .is_ok(),
        ControlMessage::SetOutput { output, .. } => render_encoded(
            &scene,
            &FrameMode::Wavelet,
            &flat_lighting(resolution),
            None,
            output,
            &state.environments,
            &LIMITS,
        )
        .is_ok(),
        ControlMessage::SetMaterial { material, .. } => {
            // The corpus scene has no triple file: a material is refused for the mode, after
            // its parsing.
            let _ = scene.frame_mode(Some("triple"), Some(material), &state.families, None);
            true
        }
        ControlMessage::SetMode { mode, .. } => {
            let _ = scene.frame_mode(Some(mode), None, &state.families, None);
            true
        }
        ControlMessage::SetBackdrop { backdrop, .. } => backdrop
            .as_ref()
            .is_none_or(|b| server::render::validate_backdrop(b, &state.environments).is_ok()),
        ControlMessage::Hello { .. } | ControlMessage::Ack { .. } => true,
    }
}

fn flat_lighting(resolution: u32) -> LightingSpec {
    LightingSpec::Coefficients {
        lighting: SparseLighting {
            resolution,
            terms: vec![protocol::LightingTerm {
                index: 0,
                rgb: [1.0; 3],
            }],
        },
        backdrop: None,
    }
}

/// An HTTP render request, parsed as the handler parses it and rendered.
pub fn render_request(bytes: &[u8]) -> bool {
    let Ok(req) = serde_json::from_slice::<RenderRequest>(bytes) else {
        return false;
    };
    let finite =
        serde_json::from_str::<RenderRequest>(&serde_json::to_string(&req).unwrap()).is_ok();
    let accepted = render_request_checks(&req);
    assert!(
        finite || !accepted,
        "a request with a non-finite number was rendered: {}",
        String::from_utf8_lossy(bytes)
    );
    accepted
}

fn render_request_checks(req: &RenderRequest) -> bool {
    let state = state();
    let scene = state.scenes.read().unwrap()["plane"].clone();
    let rendered =
        server::render::render_request(&scene, req, &state.families, &state.environments, &LIMITS);
    // The corpus scene has no triple file: a triple request ends at its mode.
    rendered.is_ok()
        || matches!(
            rendered,
            Err(server::render::RenderError::ModeNotBaked { .. })
        )
}

/// A binary frame header: a decoded header encodes back to the bytes it came from (version 2),
/// and the image after it is the rest of the message.
pub fn frame_header(bytes: &[u8]) -> bool {
    let Ok((header, image)) = FrameHeader::decode(bytes) else {
        return false;
    };
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    let len = usize::from(u16::from_le_bytes([bytes[6], bytes[7]]));
    assert_eq!(image, &bytes[len..], "the image follows the header");
    if version == FrameHeader::VERSION {
        let encoded = header.encode();
        let (again, _) = FrameHeader::decode(&encoded).unwrap();
        assert_eq!(again, header, "frame header round trip");
    }
    true
}

/// A wavelet-mode transport file, read and loaded as the server loads a file dropped into its
/// scenes folder.
pub fn transport(bytes: &[u8]) -> bool {
    let Ok(file) = scenes::wavelet::WaveletTransportFile::from_bytes(bytes, "fuzz.rlt") else {
        return false;
    };
    let loaded = state()
        .insert_scene("fuzzed", file, Default::default())
        .is_ok();
    state().scenes.write().unwrap().remove("fuzzed");
    loaded
}

/// A triple-mode transport file, read as the server reads one.
pub fn triple_transport(bytes: &[u8]) -> bool {
    scenes::triple::TripleTransportFile::from_bytes(bytes, "fuzz.triple.rlt").is_ok()
}

/// An SH-mode transport file, read as the server reads one, paired with the corpus scene when it
/// was baked from it (as a sibling `STEM.sh.rlt` is), and rendered in the SH mode: a file that
/// reads gives a frame of finite pixels.
pub fn sh_transport(bytes: &[u8]) -> bool {
    let Ok(file) = scenes::sh::ShTransportFile::from_bytes(bytes, "fuzz.sh.rlt") else {
        return false;
    };
    let plane = state().scenes.read().unwrap()["plane"].clone();
    let mut scene = server::render::LoadedScene::cpu(plane.file.clone());
    if scene.attach_sh(file).is_err() {
        return false;
    }
    let sh = scene.sh.as_ref().expect("attached");
    let mut light = protocol::sh::ShLighting::zero(sh.order());
    light.coefficients[0] = [1.0, 2.0, 3.0];
    let radiance = sh.radiance(&light);
    assert!(
        radiance.iter().flatten().all(|v| v.is_finite()),
        "an SH file that reads gives finite radiance"
    );
    if let Some(glossy) = &sh.file.glossy {
        // Every scene material swapped for a Phong lobe: the glossy path.
        let phong = scenes::brdf::Material::Phong {
            exponent: 8.0,
            specular_reflectance: [0.5; 3],
            diffuse_reflectance: [0.2; 3],
        };
        let overrides = sh
            .file
            .meta
            .materials
            .keys()
            .map(|k| (k.clone(), phong.clone()))
            .collect();
        let library = server::triple::materials::FamilyLibrary::new(None);
        let materials = sh
            .glossy_materials(&overrides, &library)
            .expect("glossy matrices");
        let scenes::transport::ReceiverGeometry::Vertices {
            positions, normals, ..
        } = &sh.file.geometry
        else {
            panic!("glossy matrices of pixel receivers read");
        };
        let radiance = server::sh::glossy::relight_glossy(
            glossy,
            positions,
            normals,
            &materials,
            &light.to_order(glossy.order),
            glam::Vec3::new(0.5, 2.0, 1.0),
        );
        assert!(
            radiance.iter().flatten().all(|v| v.is_finite()),
            "glossy radiance of a file that reads is finite"
        );
    }
    let mode = FrameMode::Sh {
        lighting: None,
        glossy: None,
    };
    renders_sunset(&scene, &mode)
}

/// An in–out-mode transport file, read as the server reads one, paired with the corpus scene when
/// it was baked from it (as a sibling `STEM.inout.rlt` is), and rendered in the in–out mode with
/// its baked materials and with every material overridden: a file that reads gives finite
/// radiance from any view, and a frame, or a material's own refusal.
pub fn inout_transport(bytes: &[u8]) -> bool {
    let Ok(file) = scenes::inout::InOutTransportFile::from_bytes(bytes, "fuzz.inout.rlt") else {
        return false;
    };
    let plane = state().scenes.read().unwrap()["plane"].clone();
    let mut scene = server::render::LoadedScene::cpu(plane.file.clone());
    if scene.attach_inout(file).is_err() {
        return false;
    }
    let inout = scene.inout.as_ref().expect("attached");
    let layout = inout.file.transport.matrix().layout;
    let light = SparseLighting {
        resolution: layout.resolution(),
        terms: vec![
            protocol::LightingTerm {
                index: 0,
                rgb: [1.0, 2.0, 3.0],
            },
            protocol::LightingTerm {
                index: (layout.texel_count() - 1) as u32,
                rgb: [0.5, -0.5, 0.25],
            },
        ],
    };
    let baked = inout
        .materials(&Default::default())
        .expect("the baked materials");
    for eye in [
        glam::Vec3::new(0.5, 2.0, 1.0),
        glam::Vec3::new(-3.0, 0.1, 0.0),
    ] {
        let radiance = inout
            .radiance(&baked, &light, eye)
            .expect("lighting of the file's basis");
        assert!(
            radiance.iter().flatten().all(|v| v.is_finite()),
            "an in–out file that reads gives finite radiance"
        );
    }
    let phong = scenes::brdf::Material::Phong {
        exponent: 4.0,
        specular_reflectance: [0.3; 3],
        diffuse_reflectance: [0.3; 3],
    };
    let overrides = inout
        .file
        .meta
        .materials
        .keys()
        .map(|k| (k.clone(), phong.clone()))
        .collect();
    match inout.materials(&overrides) {
        Ok(m) => {
            let radiance = inout
                .radiance(&m, &light, glam::Vec3::new(0.5, 2.0, 1.0))
                .expect("lighting of the file's basis");
            assert!(
                radiance.iter().flatten().all(|v| v.is_finite()),
                "projected materials give finite radiance"
            );
        }
        Err(server::triple::materials::MaterialError::NotRepresentable { .. }) => {}
        Err(e) => panic!("a valid override: {e}"),
    }
    let mode = FrameMode::InOut { materials: baked };
    renders_sunset(&scene, &mode)
}

/// Whether `scene` renders in `mode` under sunset (100 terms, EXR), as a request would.
fn renders_sunset(scene: &server::render::LoadedScene, mode: &FrameMode) -> bool {
    render_encoded(
        scene,
        mode,
        &LightingSpec::Environment {
            name: "sunset".into(),
            rotation_deg: 20.0,
            exposure_ev: 0.0,
            terms: 100,
            weighting: protocol::Weighting::Area,
        },
        None,
        &protocol::api::OutputSpec {
            format: protocol::api::ImageFormat::Exr,
            ..Default::default()
        },
        &state().environments,
        &LIMITS,
    )
    .is_ok()
}

/// A part of a sharded bake (`relight merge` reads them from shared storage): a part that reads
/// survives its own round trip, and a whole cut of one part (shard 0/1) merges into a transport
/// file that reads back as the server reads one. Other parts read alone are refused as missing
/// the rest.
pub fn part_file(bytes: &[u8]) -> bool {
    use scenes::shard::{merge, MergeError, Merged, PartFile};
    let Ok(part) = PartFile::from_bytes(bytes, "fuzz.part.rlt") else {
        return false;
    };
    let bytes = part.to_bytes();
    let again = PartFile::from_bytes(&bytes, "again").expect("a part reads back");
    assert!(again == part, "part round trip: {:?}", again.meta);
    let count = part.meta.shard.count;
    match merge(vec![("fuzz.part.rlt".into(), part)]) {
        Ok(Merged::Wavelet(file)) => {
            assert_eq!(count, 1);
            scenes::wavelet::WaveletTransportFile::from_bytes(&file.to_bytes(), "merged")
                .expect("a merged wavelet file reads back");
        }
        Ok(Merged::Triple(file)) => {
            assert_eq!(count, 1);
            scenes::triple::TripleTransportFile::from_bytes(&file.to_bytes(), "merged")
                .expect("a merged triple file reads back");
        }
        Ok(Merged::Sh(file)) => {
            assert_eq!(count, 1);
            scenes::sh::ShTransportFile::from_bytes(&file.to_bytes(), "merged")
                .expect("a merged SH file reads back");
        }
        Err(MergeError::Missing { .. }) => assert!(count > 1),
        Err(e) => panic!("one part alone: {e}"),
    }
    true
}

/// An environment upload (`POST /v1/environments`): OpenEXR or Radiance HDR by its magic bytes.
pub fn environment(bytes: &[u8]) -> bool {
    let decoded = scenes::environment::decode_environment(bytes, "upload");
    if let Ok(loaded) = &decoded {
        let image = &loaded.image;
        assert_eq!(image.texels.len(), (image.width * image.height) as usize);
        assert!(
            image
                .texels
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v >= 0.0),
            "a decoded environment is finite and non-negative"
        );
    }
    decoded.is_ok()
}

/// An API key file (`--keys`, `RELIGHT_API_KEYS`).
pub fn api_keys(bytes: &[u8]) -> bool {
    std::str::from_utf8(bytes).is_ok_and(|text| server::auth::Auth::parse(text).is_ok())
}
