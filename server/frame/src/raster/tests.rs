use super::setup::ScreenTriangle;
use super::*;

fn camera(origin: [f32; 3], target: [f32; 3], side: u32) -> Camera {
    Camera {
        origin,
        target,
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 60.0,
        width: side,
        height: side,
    }
}

#[test]
fn nearer_triangle_wins_and_back_faces_are_black() {
    let cam = camera([0.0, 0.0, 3.0], [0.0; 3], 32);
    // Two big triangles facing the camera (+Z), the nearer one at z = 1.
    let positions = [
        [-5.0, -5.0, 0.0],
        [5.0, -5.0, 0.0],
        [0.0, 5.0, 0.0],
        [-5.0, -5.0, 1.0],
        [5.0, -5.0, 1.0],
        [0.0, 5.0, 1.0],
    ];
    let radiance = [[1.0; 3], [1.0; 3], [1.0; 3], [2.0; 3], [2.0; 3], [2.0; 3]];
    for samples in [Samples::One, Samples::Four] {
        let draw = |triangles: &[[u32; 3]]| {
            rasterize(
                RasterMesh {
                    positions: &positions,
                    triangles,
                },
                &radiance,
                &cam,
                samples,
            )
        };
        let f = draw(&[[0, 1, 2], [3, 4, 5]]);
        assert_eq!(f.rgb[16 * 32 + 16], [2.0; 3]);
        assert_eq!(f.alpha[16 * 32 + 16], 1.0);
        // The nearer triangle seen from behind: black, but it still covers and occludes.
        let f = draw(&[[0, 1, 2], [3, 5, 4]]);
        assert_eq!(f.rgb[16 * 32 + 16], [0.0; 3]);
        assert_eq!(f.alpha[16 * 32 + 16], 1.0);
    }
}

#[test]
fn a_shared_edge_is_drawn_exactly_once() {
    // A square split along its diagonal, placed so that the diagonal and the square's sides run
    // through sample positions: every sample of the square belongs to exactly one triangle.
    let cam = Camera {
        origin: [0.0, 0.0, 1.0],
        target: [0.0; 3],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 90.0,
        width: 16,
        height: 16,
    };
    // At depth 1 with a 90° view the plane z = 0 spans [-1, 1]: one unit is 8 pixels. The square
    // [-0.5, 0.5]² covers pixels 4..12 exactly, its diagonal passes through pixel centres.
    let positions = [
        [-0.5, -0.5, 0.0],
        [0.5, -0.5, 0.0],
        [0.5, 0.5, 0.0],
        [-0.5, 0.5, 0.0],
        [-0.4375, -0.4375, 0.0],
    ];
    let radiance = [[1.0; 3]; 5];
    for samples in [Samples::One, Samples::Four] {
        let draw = |triangles: &[[u32; 3]]| {
            rasterize(
                RasterMesh {
                    positions: &positions,
                    triangles,
                },
                &radiance,
                &cam,
                samples,
            )
        };
        for (first, second) in [
            ([0u32, 1, 2], [0u32, 2, 3]),
            // A fan about an interior vertex on a sample position.
            ([4, 1, 2], [4, 2, 3]),
        ] {
            let (a, b, both) = (draw(&[first]), draw(&[second]), draw(&[first, second]));
            for p in 0..16 * 16 {
                assert_eq!(
                    a.alpha[p] + b.alpha[p],
                    both.alpha[p],
                    "{samples:?} pixel {p}: {} + {} vs {}",
                    a.alpha[p],
                    b.alpha[p],
                    both.alpha[p]
                );
            }
        }
        // The whole square covers its 8×8 pixels fully and nothing else.
        let f = draw(&[[0, 1, 2], [0, 2, 3]]);
        for j in 0..16 {
            for i in 0..16 {
                let inside = (4..12).contains(&i) && (4..12).contains(&j);
                assert_eq!(
                    f.alpha[j * 16 + i],
                    if inside { 1.0 } else { 0.0 },
                    "{samples:?} ({i}, {j})"
                );
            }
        }
    }
}

/// The demo scene's mesh, a smooth radiance over it and its first camera.
struct Demo {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    radiance: Vec<[f32; 3]>,
    camera: Camera,
}

impl Demo {
    fn mesh(&self) -> RasterMesh<'_> {
        RasterMesh {
            positions: &self.positions,
            triangles: &self.triangles,
        }
    }
}

fn demo() -> Demo {
    let scene = scenes::Scene::load(&std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/demo/scene.toml"
    )))
    .unwrap();
    let m = &scene.mesh;
    let positions: Vec<[f32; 3]> = m.positions.iter().map(|p| p.to_array()).collect();
    let radiance: Vec<[f32; 3]> = m
        .positions
        .iter()
        .map(|p| [1.0 + p.x, 2.0 + p.y.sin(), 1.5 + 0.5 * p.z])
        .collect();
    Demo {
        positions,
        triangles: m.triangles.clone(),
        radiance,
        camera: *scene.manifest.cameras.values().next().unwrap(),
    }
}

#[test]
fn the_demo_frames_have_no_holes() {
    let scene = scenes::Scene::load(&std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/demo/scene.toml"
    )))
    .unwrap();
    let tracer = scenes::bake::Tracer::new(&scene);
    let Demo {
        positions,
        triangles,
        radiance,
        camera: front,
    } = demo();
    let mesh = RasterMesh {
        positions: &positions,
        triangles: &triangles,
    };
    let mut side = front;
    side.origin = [2.4, 0.9, 1.2];
    for base in [front, side] {
        for size in [256, 512, 1024] {
            let mut camera = base;
            camera.width = size;
            camera.height = size;
            // The frames as served (four samples): not one pixel short of coverage inside the
            // silhouette.
            let f = rasterize(mesh, &radiance, &camera, Samples::Four);
            assert_eq!(f.holes(), [], "{size}² four samples");
            // One sample per pixel: a pixel whose neighbours are all covered may still rightly be
            // empty where the outline has a notch narrower than a pixel (one at 256², between the
            // bunny's ear and head); it is a hole when the camera ray through its centre hits the
            // mesh.
            let f = rasterize(mesh, &radiance, &camera, Samples::One);
            let frame = camera.frame();
            let real: Vec<_> = f
                .holes()
                .into_iter()
                .filter(|&(i, j)| {
                    let d = camera.ray_direction(&frame, i as f32 + 0.5, j as f32 + 0.5);
                    tracer.closest(frame.origin, d).is_some()
                })
                .collect();
            assert_eq!(real, [], "{size}² one sample");
        }
    }
}

/// The demo's camera `front`, and two harder views of its scene: from a grazing angle (slivers,
/// long spans, clipping) and standing on the ground among the triangles that cross the near plane.
fn hard_views(front: Camera) -> [Camera; 3] {
    let mut grazing = front;
    grazing.origin = [3.0, 0.05, 0.4];
    grazing.width = 200;
    grazing.height = 150;
    let mut inside = front;
    inside.origin = [0.3, -0.45, 1.2];
    inside.target = [0.0, -0.2, 0.0];
    inside.width = 160;
    inside.height = 120;
    [front, grazing, inside]
}

#[test]
fn fast_rasterizer_matches_the_reference_on_a_real_scene() {
    // The bundled bunny on the demo's ground, radiance varying smoothly over the vertices, seen
    // by the demo camera and from the harder views.
    let demo = demo();
    let (mesh, radiance) = (demo.mesh(), &demo.radiance);
    for camera in hard_views(demo.camera) {
        for samples in [Samples::One, Samples::Four] {
            let fast = rasterize(mesh, radiance, &camera, samples);
            let slow = rasterize_reference(mesh, radiance, &camera, samples);
            let covered = slow.frame.alpha.iter().filter(|&&a| a > 0.0).count();
            assert!(covered > slow.frame.alpha.len() / 10, "{covered} covered");
            let ties = slow.ties.iter().filter(|&&t| t).count();
            // Coverage is integer arithmetic in both: identical everywhere.
            assert_eq!(fast.alpha, slow.frame.alpha, "{samples:?} coverage");
            // Radiance agrees to single-precision rounding wherever the depth test had no near tie.
            for (p, (a, b)) in fast.rgb.iter().zip(&slow.frame.rgb).enumerate() {
                if slow.ties[p] {
                    continue;
                }
                let scale = b.iter().fold(1f32, |m, &x| m.max(x.abs()));
                for c in 0..3 {
                    assert!(
                        (a[c] - b[c]).abs() <= 2e-4 * scale,
                        "{samples:?} pixel {p}: {a:?} vs {b:?} ({ties} tied pixels)"
                    );
                }
            }
            assert!(
                ties <= covered / 50,
                "{ties} of {covered} pixels tied: the tie test excuses too much"
            );
        }
    }
}

#[test]
fn boxes_and_spans_draw_the_same_frames_bit_for_bit() {
    // Every triangle by its spans, every one by its box (with four samples, the 32-bit SSE2 walk
    // where its edge values fit; its spans where they do not, and with one sample), and the mix
    // the rasterizer uses: the same frames, from the cameras of the test against the reference.
    let demo = demo();
    let (mesh, radiance) = (demo.mesh(), &demo.radiance);
    for camera in hard_views(demo.camera) {
        for samples in [Samples::One, Samples::Four] {
            let drawn = |box_columns| Drawing {
                box_columns,
                ..DRAWING
            };
            let spans = rasterize_drawn(mesh, radiance, &camera, samples, drawn(0));
            let boxes = rasterize_drawn(mesh, radiance, &camera, samples, drawn(i64::MAX));
            let mixed = rasterize(mesh, radiance, &camera, samples);
            assert!(spans.alpha.iter().filter(|&&a| a > 0.0).count() > spans.alpha.len() / 10);
            for (name, frame) in [("boxes", &boxes), ("mixed", &mixed)] {
                assert_eq!(frame.alpha, spans.alpha, "{samples:?} {name} coverage");
                let bits = |f: &Frame| {
                    f.rgb
                        .iter()
                        .flatten()
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>()
                };
                assert!(bits(frame) == bits(&spans), "{samples:?} {name} radiance");
            }
        }
    }
}

/// Standing on an infinite-looking floor (two triangles 2 km wide, the camera 1 above them,
/// 64² looking along it): its triangles reach behind the camera and far past the image, so every
/// one of them is clipped.
fn standing_on_a_floor() -> ([[f32; 3]; 4], Camera) {
    let s = 1000.0;
    let positions = [[-s, 0.0, s], [s, 0.0, s], [s, 0.0, -s], [-s, 0.0, -s]];
    let camera = Camera {
        origin: [0.0, 1.0, 0.0],
        target: [0.0, 1.0, -3.0],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 60.0,
        width: 64,
        height: 64,
    };
    (positions, camera)
}

/// The floor's two triangles ([`standing_on_a_floor`]).
const FLOOR: [[u32; 3]; 2] = [[0, 1, 2], [0, 2, 3]];

#[test]
fn a_plane_through_the_near_plane_covers_the_image_below_the_horizon() {
    // Every triangle is clipped; the lower half must still be covered fully.
    let (positions, cam) = standing_on_a_floor();
    let radiance = [[1.0; 3]; 4];
    let f = rasterize(
        RasterMesh {
            positions: &positions,
            triangles: &FLOOR,
        },
        &radiance,
        &cam,
        Samples::Four,
    );
    for j in 0..64 {
        for i in 0..64 {
            let a = f.alpha[j * 64 + i];
            if j >= 33 {
                assert_eq!(a, 1.0, "({i}, {j})");
                assert!((f.rgb[j * 64 + i][0] - 1.0).abs() < 1e-4);
            } else if j < 31 {
                assert_eq!(a, 0.0, "({i}, {j})");
            }
        }
    }
}

#[test]
fn floor_matches_the_float_one() {
    for x in [
        -3.5f32,
        -3.0,
        -0.25,
        -0.0,
        0.0,
        0.25,
        1.0,
        1.5,
        1023.999,
        1e6 + 0.5,
    ] {
        assert_eq!(setup::floor(x), x.floor() as i64, "{x}");
    }
}

#[test]
fn interpolation_is_perspective_correct() {
    // A floor plane receding from the camera with radiance equal to world z: the pixel whose ray
    // hits the floor at z must show z.
    let cam = Camera {
        origin: [0.0, 1.0, 0.0],
        target: [0.0, 0.0, -3.0],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 60.0,
        width: 64,
        height: 64,
    };
    let positions = [[-10.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, -20.0]];
    let radiance: Vec<[f32; 3]> = positions.iter().map(|p| [-p[2]; 3]).collect();
    let f = rasterize(
        RasterMesh {
            positions: &positions,
            triangles: &[[0, 1, 2]],
        },
        &radiance,
        &cam,
        Samples::One,
    );
    let frame = cam.frame();
    let (i, j) = (32u32, 40u32);
    let d = cam.ray_direction(&frame, i as f32 + 0.5, j as f32 + 0.5);
    let t = -frame.origin.y / d.y;
    let z = -(frame.origin + d * t).z;
    let got = f.rgb[(j * 64 + i) as usize][0];
    assert!((got - z).abs() < 1e-3 * z, "{got} vs {z}");
}

#[cfg(target_arch = "x86_64")]
#[test]
fn the_sse_kernel_matches_the_portable_one_bit_for_bit() {
    let t = ScreenTriangle {
        fixed: [[0, 0], [4096, 0], [0, 4096]],
        a: [0; 3],
        b: [0; 3],
        c: [0; 3],
        q: [0.5, 0.25, 0.125],
        weights: [[1.0, 2.0, 3.0], [0.5, 0.25, 4.0], [7.0, 0.0, 1.5]],
        source: 0,
        front: true,
        rows: (0, 16),
        columns: (0, 16),
    };
    let mut interp = Interpolation::of(&t);
    interp.planes = [[0.1, 0.05, -0.02], [0.3, -0.01, 0.04]];
    let mut state = 7u32;
    let mut random = || {
        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
        (state >> 8) as f32 / (1 << 24) as f32
    };
    for _ in 0..2000 {
        let lanes = RowLanes::<4> {
            l1: std::array::from_fn(|_| random() - 0.2),
            l2: std::array::from_fn(|_| random() - 0.2),
        };
        let spans = RowSpans::<4> {
            first: std::array::from_fn(|_| (random() * 4.0).floor()),
            last: std::array::from_fn(|_| (random() * 8.0).floor()),
        };
        let start = PixelSamples::<4> {
            q: std::array::from_fn(|_| if random() < 0.3 { 0.0 } else { random() * 0.6 }),
            weights: std::array::from_fn(|_| std::array::from_fn(|_| random())),
            tag: std::array::from_fn(|_| (random() * 1e6) as u32),
        };
        let tag = (random() * 1e6) as u32 | (u32::from(random() < 0.5) << 31);
        let x = (random() * 8.0).floor();
        let (mut a, mut b) = (start, start);
        let covered = std::array::from_fn(|s| (x >= spans.first[s]) & (x <= spans.last[s]));
        shade_pixel(&mut a, &lanes, &interp, x, tag, covered);
        sse::shade_pixel(&mut b, &lanes, &interp, x, tag, sse::within(&spans, x));
        assert_eq!(a.q.map(f32::to_bits), b.q.map(f32::to_bits));
        assert_eq!(
            a.weights.map(|c| c.map(f32::to_bits)),
            b.weights.map(|c| c.map(f32::to_bits))
        );
        assert_eq!(a.tag, b.tag);
    }
}

#[test]
fn small_triangles_at_the_image_borders_match_the_reference() {
    // Slivers and specks around every border, many with horizontal or vertical edges (a grid of
    // quarter pixels makes them common): no sample row may stray outside the image, and coverage
    // equals the reference's.
    let cam = Camera {
        origin: [0.0, 0.0, 1.0],
        target: [0.0; 3],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 90.0,
        width: 16,
        height: 16,
    };
    let mut state = 99u32;
    let mut r = |n: u32| {
        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
        (state >> 8) % n
    };
    // Film (px, py) to the plane z = 0 at depth 1: 8 pixels a unit.
    let world = |px: f32, py: f32| [(px - 8.0) / 8.0, (8.0 - py) / 8.0, 0.0];
    for _ in 0..3000 {
        let corner = |r: &mut dyn FnMut(u32) -> u32| {
            let edge = r(4);
            let along = r(17 * 4) as f32 * 0.25 - 0.5;
            let across = r(12) as f32 * 0.25 - 1.0;
            match edge {
                0 => (along, across),
                1 => (along, 16.0 - across),
                2 => (across, along),
                _ => (16.0 - across, along),
            }
        };
        let (x, y) = corner(&mut r);
        let p = [
            (x, y),
            (x + r(9) as f32 * 0.25 - 1.0, y),
            (x + r(9) as f32 * 0.25 - 1.0, y + r(9) as f32 * 0.25 - 1.0),
        ];
        let positions: Vec<[f32; 3]> = p.iter().map(|&(x, y)| world(x, y)).collect();
        let radiance = [[1.0, 2.0, 3.0]; 3];
        for triangles in [[[0u32, 1, 2]], [[0, 2, 1]]] {
            let mesh = RasterMesh {
                positions: &positions,
                triangles: &triangles,
            };
            for samples in [Samples::One, Samples::Four] {
                let fast = rasterize(mesh, &radiance, &cam, samples);
                let slow = rasterize_reference(mesh, &radiance, &cam, samples);
                assert_eq!(fast.alpha, slow.frame.alpha, "{p:?} {samples:?}");
            }
        }
    }
}

#[test]
fn a_cached_visibility_shades_new_radiance_exactly_as_a_fresh_rasterization() {
    let Demo {
        positions,
        triangles,
        radiance,
        camera,
    } = demo();
    let mesh = RasterMesh {
        positions: &positions,
        triangles: &triangles,
    };
    let relit: Vec<[f32; 3]> = radiance
        .iter()
        .map(|&[r, g, b]| [2.0 * g, 0.5 * r + b, r * r])
        .collect();
    let mut moved = camera;
    moved.origin[0] += 0.1;
    let mut cache = RasterCache::default();
    for samples in [Samples::Four, Samples::One] {
        for (camera, radiance) in [
            (camera, &radiance),
            (camera, &relit),
            (moved, &relit),
            (moved, &radiance),
        ] {
            let cached = cache.rasterize(mesh, radiance, &camera, samples);
            let fresh = rasterize(mesh, radiance, &camera, samples);
            assert_eq!(cached, fresh, "{samples:?}");
        }
    }
    // Each camera and sample count was found once and reused once.
    assert_eq!((cache.misses, cache.hits), (4, 4));
    assert!(cache.bytes() > camera.width as usize * camera.height as usize * 5);
    // Another mesh with the same camera is not the cached one.
    let fewer = &triangles[..triangles.len() / 2];
    let half = RasterMesh {
        positions: &positions,
        triangles: fewer,
    };
    let f = cache.rasterize(half, &radiance, &moved, Samples::One);
    assert_eq!(cache.misses, 5);
    assert_eq!(f, rasterize(half, &radiance, &moved, Samples::One));
}

#[test]
fn a_pixel_has_one_fragment_per_front_triangle_its_samples_see() {
    let Demo {
        positions,
        triangles,
        radiance,
        camera,
    } = demo();
    let mesh = RasterMesh {
        positions: &positions,
        triangles: &triangles,
    };
    let mut cache = RasterCache::default();
    let fresh = cache.rasterize(mesh, &radiance, &camera, Samples::Four);
    let v = &cache.visibility;
    let fragments: usize = v.bands.iter().map(Vec::len).sum();
    assert_eq!(
        fragments,
        v.counts.iter().map(|&n| n as usize).sum::<usize>()
    );
    assert!(v.counts.iter().all(|&n| n <= 4));
    // A fully covered pixel's fragments' weights sum to one (they are its samples' barycentric
    // weights, a quarter each); most covered pixels see one triangle (64% at the demo camera's
    // 512², whose bunny triangles are a few pixels wide).
    let mut at = 0;
    let mut single = 0;
    let mut covered = 0;
    for (p, &n) in v.counts.iter().enumerate() {
        let band = &v.bands[p / (camera.width as usize * BAND)];
        if p % (camera.width as usize * BAND) == 0 {
            at = 0;
        }
        let fs = &band[at..at + n as usize];
        at += n as usize;
        if v.covered[p] as usize == v.samples && n > 0 {
            covered += 1;
            single += usize::from(n == 1);
            let sum: f32 = fs.iter().flat_map(|f| f.weights).sum();
            assert!((sum - 1.0).abs() < 1e-5, "pixel {p}: weights sum to {sum}");
        }
    }
    assert!(
        covered > 10_000 && single > covered / 2,
        "{single} of {covered}"
    );
    assert_eq!(fresh, rasterize(mesh, &radiance, &camera, Samples::Four));
    assert_eq!(v.shade(&triangles, &radiance), fresh);
}

/// The vertices a cached view reads: a frame shaded from radiance that is right only there (and
/// huge elsewhere) is the frame bit for bit, the demo camera reads a part of the mesh only, and
/// a view that is not the cached one has no answer.
#[test]
fn a_cached_view_reads_only_the_vertices_it_names() {
    let Demo {
        positions,
        triangles,
        radiance,
        camera,
    } = demo();
    let mesh = RasterMesh {
        positions: &positions,
        triangles: &triangles,
    };
    let mut cache = RasterCache::default();
    assert_eq!(cache.read_vertices(mesh, &camera, Samples::Four), None);
    for samples in [Samples::Four, Samples::One] {
        let full = cache.rasterize(mesh, &radiance, &camera, samples);
        let read = cache.read_vertices(mesh, &camera, samples).unwrap();
        let kept = read.iter().filter(|&&r| r).count();
        assert!(
            kept > 1000 && kept < positions.len() * 9 / 10,
            "{kept} of {} vertices read",
            positions.len()
        );
        let partial: Vec<[f32; 3]> = radiance
            .iter()
            .zip(&read)
            .map(|(&c, &r)| if r { c } else { [1e30; 3] })
            .collect();
        assert_eq!(cache.rasterize(mesh, &partial, &camera, samples), full);
        let mut moved = camera;
        moved.target[1] += 0.05;
        assert_eq!(cache.read_vertices(mesh, &moved, samples), None);
        // Another sample count is another visibility.
        let other = match samples {
            Samples::Four => Samples::One,
            Samples::One => Samples::Four,
        };
        assert_eq!(cache.read_vertices(mesh, &camera, other), None);
    }
}

/// A view found before its radiance: the cache then names the vertices it reads, and the frame
/// shaded from radiance right only at those is the fresh rasterization, bit for bit, for a new
/// view as for the cached one; a view another client found is taken from the shared views.
#[test]
fn a_view_found_before_its_radiance_reads_only_what_it_names() {
    let Demo {
        positions,
        triangles,
        radiance,
        camera,
    } = demo();
    let mesh = RasterMesh {
        positions: &positions,
        triangles: &triangles,
    };
    let shared = SharedViews::new(64 << 20);
    let mut cache = RasterCache::default();
    let mut moved = camera;
    moved.origin[0] += 0.7;
    for (k, view) in [camera, moved, moved, camera].into_iter().enumerate() {
        for samples in [Samples::Four, Samples::One] {
            cache.find_view(Some(&shared), mesh, &view, samples);
            let read = cache.read_vertices(mesh, &view, samples).unwrap();
            let partial: Vec<[f32; 3]> = radiance
                .iter()
                .zip(&read)
                .map(|(&c, &r)| if r { c } else { [1e30; 3] })
                .collect();
            let (hits, misses) = (cache.hits, cache.misses);
            let frame = cache.rasterize_shared(Some(&shared), mesh, &partial, &view, samples);
            assert_eq!(
                frame,
                rasterize(mesh, &radiance, &view, samples),
                "view {k}"
            );
            // Shading the found view is a hit: it is not found again.
            assert_eq!((cache.hits, cache.misses), (hits + 1, misses), "view {k}");
        }
    }
    // Every view was found by this cache (the shared views keep those seen twice), so a second
    // client takes the camera's from them.
    assert_eq!(cache.misses, 8);
    let mut other = RasterCache::default();
    other.find_view(Some(&shared), mesh, &camera, Samples::One);
    assert_eq!((other.hits, other.misses), (1, 0));
    assert!(other.read_vertices(mesh, &camera, Samples::One).is_some());
}

#[test]
fn shared_views_serve_other_clients_the_same_frames_and_keep_only_views_seen_twice() {
    let Demo {
        positions,
        triangles,
        radiance,
        camera,
    } = demo();
    let mesh = RasterMesh {
        positions: &positions,
        triangles: &triangles,
    };
    let relit: Vec<[f32; 3]> = radiance.iter().map(|&[r, g, b]| [g, b, r]).collect();
    let shared = SharedViews::new(1 << 30);
    let mut clients: Vec<RasterCache> = (0..4).map(|_| RasterCache::default()).collect();
    // The first client's view is sighted, not kept; the second client's frame of it is found and
    // kept; the third and fourth only shade it. Every frame is the fresh one, bit for bit.
    for (k, client) in clients.iter_mut().enumerate() {
        let lit = if k % 2 == 0 { &radiance } else { &relit };
        let frame = client.rasterize_shared(Some(&shared), mesh, lit, &camera, Samples::Four);
        assert_eq!(
            frame,
            rasterize(mesh, lit, &camera, Samples::Four),
            "client {k}"
        );
        assert_eq!(shared.views(), usize::from(k >= 1), "after client {k}");
    }
    assert_eq!(
        clients
            .iter()
            .map(|c| (c.misses, c.hits))
            .collect::<Vec<_>>(),
        [(1, 0), (1, 0), (0, 1), (0, 1)]
    );
    assert_eq!(shared.hits(), 2);
    // A client that moves on finds its new view into new buffers (its old ones are shared), and
    // the kept view is unchanged for the others.
    let mut moved = camera;
    moved.origin[0] += 0.1;
    let frame = clients[2].rasterize_shared(Some(&shared), mesh, &relit, &moved, Samples::Four);
    assert_eq!(frame, rasterize(mesh, &relit, &moved, Samples::Four));
    let frame = clients[3].rasterize_shared(Some(&shared), mesh, &relit, &camera, Samples::Four);
    assert_eq!(frame, rasterize(mesh, &relit, &camera, Samples::Four));
    assert_eq!(shared.views(), 1, "a view seen once is not kept");
    // One-off frames: the first is sighted, the second kept, the third shaded from it.
    let one_off = SharedViews::new(1 << 30);
    for k in 0..3 {
        let frame = rasterize_through(&one_off, mesh, &radiance, &moved, Samples::One);
        assert_eq!(
            frame,
            rasterize(mesh, &radiance, &moved, Samples::One),
            "{k}"
        );
        assert_eq!(
            (one_off.views(), one_off.hits()),
            [(0, 0), (1, 0), (1, 1)][k]
        );
    }
}

#[test]
fn shared_views_stay_within_their_budget_the_least_recently_used_going_first() {
    let Demo {
        positions,
        triangles,
        radiance,
        camera,
    } = demo();
    let mesh = RasterMesh {
        positions: &positions,
        triangles: &triangles,
    };
    let mut small = camera;
    (small.width, small.height) = (64, 64);
    let view = |k: usize| {
        let mut c = small;
        c.origin[1] += 0.01 * k as f32;
        c
    };
    // The size of one kept 64² view, from a shared cache that keeps anything.
    let probe = SharedViews::new(usize::MAX);
    for _ in 0..2 {
        rasterize_through(&probe, mesh, &radiance, &view(0), Samples::Four);
    }
    let size = probe.bytes();
    assert!(size > 0);
    // Room for two views (sizes differ a little between views; three never fit).
    let shared = SharedViews::new(2 * size + size / 2);
    let seen_twice = |k: usize| {
        for _ in 0..2 {
            let frame = rasterize_through(&shared, mesh, &radiance, &view(k), Samples::Four);
            assert_eq!(frame, rasterize(mesh, &radiance, &view(k), Samples::Four));
        }
    };
    seen_twice(0);
    seen_twice(1);
    assert_eq!(shared.views(), 2);
    // View 0 used again, then view 2 kept: view 1, the least recently used, makes room.
    let hits = shared.hits();
    rasterize_through(&shared, mesh, &radiance, &view(0), Samples::Four);
    assert_eq!(shared.hits(), hits + 1);
    seen_twice(2);
    assert_eq!(shared.views(), 2);
    assert!(shared.bytes() <= 2 * size + size / 2);
    let hits = shared.hits();
    rasterize_through(&shared, mesh, &radiance, &view(0), Samples::Four);
    rasterize_through(&shared, mesh, &radiance, &view(2), Samples::Four);
    assert_eq!(shared.hits(), hits + 2, "views 0 and 2 are kept");
    rasterize_through(&shared, mesh, &radiance, &view(1), Samples::Four);
    assert_eq!(shared.hits(), hits + 2, "view 1 was evicted");
    // A view larger than the whole budget is never kept.
    let tiny = SharedViews::new(size / 2);
    for _ in 0..3 {
        rasterize_through(&tiny, mesh, &radiance, &view(0), Samples::Four);
    }
    assert_eq!((tiny.views(), tiny.bytes()), (0, 0));
}

/// A frame set up in the buffers a larger view left behind (more chunks of screen triangles, more
/// bands) draws its own mesh only: exactly the reference's coverage.
#[test]
fn set_up_buffers_a_larger_view_left_behind_draw_nothing_of_it() {
    let demo = demo();
    let positions = [[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.0, 0.5, 0.0]];
    let small = RasterMesh {
        positions: &positions,
        triangles: &[[0, 1, 2]],
    };
    let view = camera([0.0, 0.0, 3.0], [0.0; 3], 64);
    let reference = rasterize_reference(small, &[[1.0; 3]; 3], &view, Samples::Four);
    // The demo from its camera at 512², then at the small view's size (its triangles reach every
    // row and column of it), then the small mesh; the buffers are most likely the demo's (the
    // last given back is the first taken), so four times.
    let mut near = demo.camera;
    (near.width, near.height) = (64, 64);
    for _ in 0..4 {
        for camera in [demo.camera, near] {
            let large = rasterize(demo.mesh(), &demo.radiance, &camera, Samples::Four);
            let covered = large.alpha.iter().filter(|&&a| a > 0.0).count();
            assert!(covered > large.alpha.len() / 4, "{covered}");
        }
        let frame = rasterize(small, &[[1.0; 3]; 3], &view, Samples::Four);
        assert_eq!(frame.alpha, reference.frame.alpha);
    }
}

/// Set-up buffers are kept between frames only up to their byte budget: a mesh's whose set alone
/// is over it are dropped, and the demo's (several sets at once) fit.
#[test]
fn set_up_buffers_are_kept_within_their_budget() {
    let demo = demo();
    let mut set = SetupBuffers::default();
    set.set_up(demo.mesh(), &demo.camera);
    set.bin(demo.camera.height as usize);
    let bytes = set.bytes();
    let triangles: usize = set.chunks.iter().map(|c| c.triangles.len()).sum();
    assert!(bytes >= triangles * std::mem::size_of::<PackedTriangle>());
    assert!(
        SetupBuffers::KEPT * bytes <= SetupBuffers::KEPT_BYTES,
        "{bytes} bytes a set of the demo's"
    );
    // A set over the budget: not kept (other tests' sets come and go in the same pool, so the
    // check is that this one is not among those kept).
    let mut large = SetupBuffers::default();
    large.vertices.reserve_exact(SetupBuffers::KEPT_BYTES / 8);
    assert!(large.bytes() > SetupBuffers::KEPT_BYTES);
    let address = large.vertices.as_ptr() as usize;
    large.give_back();
    let spare = SPARE_SETUPS.lock().unwrap();
    assert!(spare
        .iter()
        .all(|s| s.vertices.as_ptr() as usize != address));
    assert!(spare.iter().map(SetupBuffers::bytes).sum::<usize>() <= SetupBuffers::KEPT_BYTES);
    assert!(spare.len() <= SetupBuffers::KEPT);
}

/// The hard views of the demo's camera `front`, an orbit of `orbit` cameras around the bunny at
/// several heights and image sizes, a view from below the ground (where back faces show) and one
/// from inside the bunny.
fn views_around_the_bunny(front: Camera, orbit: usize) -> Vec<Camera> {
    let mut cameras = hard_views(front).to_vec();
    for k in 0..orbit {
        let a = k as f32 * std::f32::consts::TAU / orbit as f32;
        let mut c = front;
        c.origin = [1.6 * a.sin(), 0.3 + 0.4 * (a * 2.0).cos(), 1.6 * a.cos()];
        c.target = [0.0, 0.1, 0.0];
        c.width = 96 + 16 * k as u32;
        c.height = 72 + 8 * k as u32;
        cameras.push(c);
    }
    let mut below = front;
    below.origin = [0.2, -1.5, 0.9];
    below.target = [0.0, 0.0, 0.0];
    let mut inside = front;
    inside.origin = [0.0, 0.1, 0.0];
    inside.target = [0.0, 0.1, 1.0];
    cameras.extend([below, inside]);
    cameras
}

/// The vertices found facing a view without rasterizing it hold every vertex its rasterization
/// reads, both sample counts, from the demo's camera, the hard views (slivers at a grazing angle,
/// triangles through the near plane), an orbit around the bunny and views from below the ground
/// and from inside the bunny; and they leave out most of what the rasterization does not read.
#[test]
fn vertices_facing_a_view_hold_every_vertex_it_reads() {
    let demo = demo();
    let mesh = demo.mesh();
    let cameras = views_around_the_bunny(demo.camera, 12);
    let n = demo.positions.len();
    let mut cache = RasterCache::default();
    for (k, camera) in cameras.iter().enumerate() {
        let facing = vertices_facing(mesh, camera);
        for samples in [Samples::Four, Samples::One] {
            cache.find_view(None, mesh, camera, samples);
            let read = cache.read_vertices(mesh, camera, samples).unwrap();
            let missed: Vec<usize> = (0..n).filter(|&v| read[v] && !facing[v]).collect();
            assert_eq!(
                missed,
                [] as [usize; 0],
                "camera {k} {samples:?}: read, not facing"
            );
        }
    }
    // From the demo's camera: a sizeable cut, not every vertex.
    let count = |m: &[bool]| m.iter().filter(|&&r| r).count();
    let facing = count(&vertices_facing(mesh, &demo.camera));
    cache.find_view(None, mesh, &demo.camera, Samples::Four);
    let read = count(
        &cache
            .read_vertices(mesh, &demo.camera, Samples::Four)
            .unwrap(),
    );
    eprintln!("facing {facing}, read {read} of {n}");
    assert!(
        read <= facing && facing < n * 6 / 10,
        "{facing} facing of {n}"
    );
}

/// Where the facing test draws its lines, on single triangles in front of a 100² camera looking
/// down −z: a front face in the image is kept; the same triangle wound the other way (a back
/// face) is left out, unless it reaches behind the near plane; a triangle seen edge-on (zero
/// area) is kept; one wholly beyond the image's right side is left out past the margin and kept
/// within it.
#[test]
fn the_facing_test_keeps_what_snapping_or_clipping_could_show() {
    let camera = camera([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], 100);
    // At depth 1 the image spans x, y in [−tan 30°, tan 30°]: one pixel is 2·tan 30° / 100.
    let pixel = 2.0 * 30f32.to_radians().tan() / 100.0;
    let keeps = |positions: &[[f32; 3]]| {
        let mesh = RasterMesh {
            positions,
            triangles: &[[0, 1, 2]],
        };
        vertices_facing(mesh, &camera) == [true; 3]
    };
    let front = [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.0, 0.1, 0.0]];
    let back = [front[0], front[2], front[1]];
    assert!(keeps(&front));
    assert!(!keeps(&back));
    // Reaching behind the near plane (the eye is at z = 1): kept, however it is wound.
    let through = [[-0.1, -0.1, 0.0], [0.0, -0.1, 1.5], [0.1, 0.1, 0.0]];
    assert!(keeps(&through) && keeps(&[through[0], through[2], through[1]]));
    // Edge-on: the three corners on one line through the image.
    assert!(keeps(&[[-0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]));
    // Back, but by less than a corner's snapping could undo: a sliver a tenth of a pixel wide.
    let w = 0.1 * pixel;
    assert!(keeps(&[[0.0, -0.1, 0.0], [0.0, 0.1, 0.0], [w, 0.0, 0.0]]));
    assert!(!keeps(&[
        [0.0, -0.1, 0.0],
        [0.0, 0.1, 0.0],
        [20.0 * w, 0.0, 0.0]
    ]));
    // Beyond the right side: 3 pixels out is left out, 1 pixel out is within the margin.
    let edge = 50.0 * pixel;
    let right = |gap: f32| {
        let x = edge + gap * pixel;
        [[x, -0.1, 0.0], [x + 0.1, -0.1, 0.0], [x + 0.05, 0.1, 0.0]]
    };
    assert!(!keeps(&right(3.0)));
    assert!(keeps(&right(1.0)));
}

/// Back faces behind what a band's front faces left are skipped: the same frames bit for bit as
/// drawing every one, by boxes and by spans, from the hard views, an orbit of the bunny and views
/// from below the ground (where back faces show, black) and from inside the bunny.
#[test]
fn skipping_hidden_back_faces_draws_the_same_frames_bit_for_bit() {
    let demo = demo();
    let (mesh, radiance) = (demo.mesh(), &demo.radiance);
    let cameras = views_around_the_bunny(demo.camera, 6);
    for (k, camera) in cameras.iter().enumerate() {
        for samples in [Samples::One, Samples::Four] {
            for box_columns in [0, BOX_COLUMNS] {
                let drawn = |skip_hidden_backs| Drawing {
                    box_columns,
                    skip_hidden_backs,
                };
                let every = rasterize_drawn(mesh, radiance, camera, samples, drawn(false));
                let skipped = rasterize_drawn(mesh, radiance, camera, samples, drawn(true));
                assert!(every.alpha.iter().any(|&a| a > 0.0), "camera {k}: covered");
                assert_eq!(
                    skipped.alpha, every.alpha,
                    "camera {k} {samples:?} coverage"
                );
                let differ = (skipped.rgb.iter().zip(&every.rgb))
                    .filter(|(a, b)| a.map(f32::to_bits) != b.map(f32::to_bits))
                    .count();
                assert_eq!(
                    differ, 0,
                    "camera {k} {samples:?} boxes below {box_columns}"
                );
            }
        }
    }
}

/// What hides a back face: every sample of its box on the band's rows holds a surface strictly
/// nearer than the face's nearest corner. One uncovered sample, or one surface behind or level
/// with that corner, and the face is drawn.
#[test]
fn a_back_face_is_hidden_only_behind_every_sample_of_its_box() {
    let width = 20;
    let held = |q: f32| PixelSamples::<4> {
        q: [q; 4],
        weights: [[0.0; 4]; 3],
        tag: [0; 4],
    };
    let mut pixels = vec![held(0.5); width * 2];
    // Row 1, column 13: one sample uncovered.
    pixels[width + 13].q[2] = 0.0;
    // Row 0, column 5: one sample farther, at 1 / depth 0.3.
    pixels[5].q[1] = 0.3;
    // A back face over columns `columns` and rows `rows`, its corners at 1 / depth `q`.
    let nearest = Nearest::of(&pixels, width);
    let hides = |columns, rows, q: [f32; 3]| nearest.hides(&q, columns, rows);
    // Behind everything in columns 8-11 of both rows.
    assert!(hides((8, 11), (0, 1), [0.2, 0.4, 0.45]));
    // Its nearest corner level with what the samples hold: drawn (the margin keeps what might
    // reach it).
    assert!(!hides((8, 11), (0, 1), [0.2, 0.5, 0.45]));
    // The uncovered sample in its box: drawn, on row 1 only.
    assert!(!hides((12, 14), (0, 1), [0.1; 3]));
    assert!(hides((12, 14), (0, 0), [0.1; 3]));
    // The farther sample of column 5: behind 0.5 but before 0.3, drawn; behind both, hidden.
    assert!(!hides((4, 6), (0, 0), [0.4; 3]));
    assert!(hides((4, 6), (0, 0), [0.25; 3]));
}

/// A packed screen triangle unpacks to the one it packed, field for field: unclipped front and
/// back faces (their corners' weights the two unit cases) and clipped pieces (weights kept
/// beside), from the demo's hard views and from a floor that every triangle of is clipped.
#[test]
fn packed_screen_triangles_unpack_to_the_same_triangles() {
    let demo = demo();
    let (floor, on_floor) = standing_on_a_floor();
    let floor_mesh = RasterMesh {
        positions: &floor,
        triangles: &FLOOR,
    };
    let views = hard_views(demo.camera).map(|v| (demo.mesh(), v));
    let (mut unit, mut swapped, mut clipped) = (0, 0, 0);
    for (mesh, camera) in views.into_iter().chain([(floor_mesh, on_floor)]) {
        let triangles = screen_triangles(mesh, &camera);
        assert!(!triangles.is_empty());
        let (mut kept, before) = (vec![], clipped);
        for t in &triangles {
            let packed = PackedTriangle::pack(t, &mut kept);
            assert_eq!(packed.front(), t.front);
            assert_eq!((packed.rows(), packed.columns()), (t.rows, t.columns));
            assert_eq!(&packed.unpack(&kept), t);
            match t.weights {
                [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] => unit += 1,
                [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]] => swapped += 1,
                _ => clipped += 1,
            }
        }
        assert_eq!(
            kept.len(),
            clipped - before,
            "clipped pieces' weights kept beside"
        );
    }
    assert!(
        unit > 0 && swapped > 0 && clipped > 0,
        "{unit} {swapped} {clipped}"
    );
}
