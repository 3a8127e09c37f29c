//! Frames of the per-vertex modes through `render_pixels`, against their parts assembled by hand.

mod common;

use protocol::api::{Background, ImageFormat, LightingSpec, OutputSpec, ViewSpec};
use protocol::Camera;
use relight_server::background::Backdrop;
use relight_server::http::Limits;
use relight_server::raster::{rasterize, RasterMesh, Samples};
use relight_server::render::{render_pixels, resolve_lighting, FrameCache, FramePixels, Timings};
use relight_server::triple::scene::TripleCache;

/// A triple-product frame evaluates only the vertices its view reads, for a new view as under a
/// still camera, for a session as for a one-off request: each frame equals, bit for bit, the
/// rasterization of the radiance evaluated at every vertex.
#[test]
fn triple_frames_evaluate_what_their_view_reads_and_equal_the_whole_evaluation() {
    let state = common::triple_state(Limits::default());
    let scene = state.scenes.read().unwrap()["plane"].clone();
    let material = serde_json::json!({"m": {"type": "rough_conductor", "alpha": 0.1}});
    let lighting = resolve_lighting(
        &scene.file,
        &serde_json::from_value::<LightingSpec>(serde_json::json!(
            {"kind": "environment", "name": "sunset", "rotation_deg": 30, "terms": 64}
        ))
        .unwrap(),
        &state.environments,
    )
    .unwrap();
    let camera = |origin: [f32; 3], target: [f32; 3]| Camera {
        origin,
        target,
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 40.0,
        width: 64,
        height: 48,
    };
    // The whole floor; a corner of it; the whole floor again.
    let views = [
        camera([0.0, 2.0, 2.0], [0.0, 0.0, 0.0]),
        camera([1.6, 0.5, 1.6], [0.7, 0.0, 0.7]),
        camera([0.0, 2.0, 2.0], [0.0, 0.0, 0.0]),
    ];
    let session = FrameCache::default();
    let triple = scene.triple.as_ref().unwrap();
    let materials = triple
        .materials(
            &relight_server::triple::materials::parse_overrides(
                &material,
                triple.baked_materials(),
            )
            .unwrap(),
            &state.families,
        )
        .unwrap();
    let mesh = RasterMesh {
        positions: &triple.file.positions,
        triangles: &triple.file.triangles,
    };
    for (k, view) in views.iter().enumerate() {
        for antialias in [true, false] {
            let output = OutputSpec {
                format: ImageFormat::Exr,
                background: Background::Transparent,
                antialias,
                ..Default::default()
            };
            let everywhere = triple.radiance(
                &materials,
                &lighting,
                view.frame().origin,
                &mut TripleCache::default(),
            );
            let samples = if antialias {
                Samples::Four
            } else {
                Samples::One
            };
            let expected = rasterize(mesh, &everywhere, view, samples);
            for cache in [Some(&session), None] {
                let mode = scene
                    .frame_mode(Some("triple"), Some(&material), &state.families, None)
                    .unwrap();
                let pixels = render_pixels(
                    &scene,
                    &mode,
                    &lighting,
                    Some(&ViewSpec::Camera { camera: *view }),
                    &output,
                    &Backdrop::Transparent,
                    &state.limits.frame(),
                    cache,
                    &mut Timings::default(),
                )
                .unwrap();
                let FramePixels::Linear { frame, .. } = pixels else {
                    panic!("a CPU frame is linear");
                };
                assert_eq!(
                    frame,
                    expected,
                    "view {k}, antialias {antialias}, session {}",
                    cache.is_some()
                );
            }
        }
    }
}
