use super::*;
use crate::cubemap::{CubemapLayout, HaarCubemap};

/// A small deterministic generator (xorshift) for test values in [−1, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

fn eval(order: u32, d: [f64; 3]) -> Vec<f64> {
    let mut y = vec![0.0; terms(order)];
    evaluate(order, d, &mut y);
    y
}

/// A rotation from an axis (any non-zero vector) and an angle.
fn axis_angle(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let len = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let [x, y, z] = axis.map(|v| v / len);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

fn mul_t(r: &[[f64; 3]; 3], d: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|j| (0..3).map(|i| r[i][j] * d[i]).sum())
}

#[test]
fn indices_and_bands() {
    assert_eq!(terms(2), 9);
    assert_eq!(terms(MAX_ORDER), 961);
    assert_eq!(index(0, 0), 0);
    assert_eq!(index(1, -1), 1);
    assert_eq!(index(2, 2), 8);
    for l in 0..=MAX_ORDER {
        for m in -(l as i32)..=l as i32 {
            assert_eq!(band(index(l, m)), l);
        }
    }
}

#[test]
fn first_bands_are_the_closed_forms() {
    use std::f64::consts::PI;
    let mut rng = Rng(7);
    for _ in 0..50 {
        let d = [rng.next(), rng.next(), rng.next()];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let [x, y, z] = d.map(|v| v / len);
        let c1 = (3.0 / (4.0 * PI)).sqrt();
        let expect = [
            0.5 / PI.sqrt(),
            c1 * y,
            c1 * z,
            c1 * x,
            0.5 * (15.0 / PI).sqrt() * x * y,
            0.5 * (15.0 / PI).sqrt() * y * z,
            0.25 * (5.0 / PI).sqrt() * (3.0 * z * z - 1.0),
            0.5 * (15.0 / PI).sqrt() * x * z,
            0.25 * (15.0 / PI).sqrt() * (x * x - y * y),
        ];
        let got = eval(2, d);
        for (g, e) in got.iter().zip(expect) {
            assert!((g - e).abs() < 1e-14, "{got:?} vs {expect:?}");
        }
    }
}

#[test]
fn functions_are_orthonormal_to_order_30() {
    // The quadrature is exact for products of two order-30 functions, so this checks the
    // recurrence's normalization and stability at every (l, m).
    let order = MAX_ORDER;
    for j in [0, 1, 5, 100, 480, 899, 900, 930, 960] {
        let got = project_function(order, |d| {
            let y = eval(order, d)[j];
            [y, 0.0, 0.0]
        });
        for (i, g) in got.iter().enumerate() {
            let expect = if i == j { 1.0 } else { 0.0 };
            assert!((g[0] - expect).abs() < 1e-10, "<Y{i}, Y{j}> = {}", g[0]);
        }
    }
}

#[test]
fn poles_are_finite_and_zonal() {
    let y = eval(MAX_ORDER, [0.0, 0.0, 1.0]);
    for l in 0..=MAX_ORDER {
        for m in -(l as i32)..=l as i32 {
            let v = y[index(l, m)];
            if m == 0 {
                let expect = ((2 * l + 1) as f64 / (4.0 * std::f64::consts::PI)).sqrt();
                assert!(
                    (v - expect).abs() < 1e-12 * expect,
                    "Y{l},0 at the pole: {v}"
                );
            } else {
                assert_eq!(v, 0.0);
            }
        }
    }
}

#[test]
fn projection_of_a_band_limited_function_is_exact() {
    let order = 12;
    let mut rng = Rng(3);
    let c: Vec<[f64; 3]> = (0..terms(order))
        .map(|_| [rng.next(), rng.next(), rng.next()])
        .collect();
    let f = |d: [f64; 3]| {
        let y = eval(order, d);
        let mut v = [0.0; 3];
        for (c, y) in c.iter().zip(&y) {
            for k in 0..3 {
                v[k] += c[k] * y;
            }
        }
        v
    };
    let got = project_function(order, f);
    for (g, e) in got.iter().zip(&c) {
        for k in 0..3 {
            assert!((g[k] - e[k]).abs() < 1e-12, "{g:?} vs {e:?}");
        }
    }
}

/// Random coefficients of `order` (f32, in [−1, 1)).
fn random_lighting(order: u32, seed: u64) -> ShLighting {
    let mut rng = Rng(seed);
    ShLighting {
        order,
        coefficients: (0..terms(order))
            .map(|_| [rng.next() as f32, rng.next() as f32, rng.next() as f32])
            .collect(),
    }
}

fn reconstruct(l: &ShLighting, d: [f64; 3]) -> [f64; 3] {
    l.radiance(d).map(|v| v as f64)
}

#[test]
fn rotating_then_projecting_equals_projecting_then_rotating() {
    for (order, axis, angle) in [
        (1, [0.0, 0.0, 1.0], 0.7),
        (3, [1.0, 2.0, -0.5], 2.1),
        (8, [-0.3, 0.1, 0.9], -1.2),
        (MAX_ORDER, [0.4, -1.0, 0.2], 0.9),
        (MAX_ORDER, [0.0, 1.0, 0.0], 3.0),
    ] {
        let c = random_lighting(order, 11 + order as u64);
        let r = axis_angle(axis, angle);
        // The function turned by r: f(Rᵀ d).
        let turned = project_function(order, |d| reconstruct(&c, mul_t(&r, d)));
        let rotated = ShRotation::new(order, r).apply(&c);
        let scale = c
            .coefficients
            .iter()
            .flatten()
            .fold(0f32, |m, v| m.max(v.abs()));
        for (i, (t, g)) in turned.iter().zip(&rotated.coefficients).enumerate() {
            for k in 0..3 {
                assert!(
                    (t[k] - g[k] as f64).abs() < 1e-5 * scale as f64,
                    "order {order}, coefficient {i}: projected {} vs rotated {}",
                    t[k],
                    g[k]
                );
            }
        }
    }
}

#[test]
fn rotations_compose_and_invert() {
    let order = 10;
    let c = random_lighting(order, 5);
    let a = axis_angle([1.0, 0.5, 0.2], 0.8);
    let back = ShRotation::new(order, a).apply(&ShRotation::new(order, transpose(a)).apply(&c));
    for (x, y) in back
        .coefficients
        .iter()
        .flatten()
        .zip(c.coefficients.iter().flatten())
    {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
}

fn transpose(r: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| r[j][i]))
}

#[test]
fn about_y_turns_as_the_environment_mapping_does() {
    use crate::environment::LatLongImage;
    use glam::Vec3;
    let order = 6;
    let c = random_lighting(order, 9);
    for rot in [30.0f32, -75.0, 180.0] {
        // The environment at `rot` shows at d what the unturned one shows at the same (u, v).
        let turned = project_function(order, |d| {
            let (u, v) = LatLongImage::direction_to_uv(
                Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32),
                rot,
            );
            let dl = LatLongImage::uv_to_direction(u, v, 0.0);
            reconstruct(&c, [dl.x as f64, dl.y as f64, dl.z as f64])
        });
        let rotated = ShRotation::about_y(order, rot).apply(&c);
        for (t, g) in turned.iter().zip(&rotated.coefficients) {
            for k in 0..3 {
                // f32 directions through the lat-long mapping: 1e-5 of the values' scale.
                assert!((t[k] - g[k] as f64).abs() < 2e-5, "{t:?} vs {g:?}");
            }
        }
    }
}

#[test]
fn cosine_lobe_matches_its_integral() {
    // Â_l = 2π ∫₀¹ z P_l(z) dz · √(4π/(2l+1)) · √((2l+1)/(4π)) = 2π ∫₀¹ z P_l(z) dz.
    for l in 0..=12u32 {
        let steps = 200_000;
        let mut sum = 0.0;
        for s in 0..steps {
            let z = (s as f64 + 0.5) / steps as f64;
            let (mut p0, mut p1) = (1.0, z);
            let p = match l {
                0 => 1.0,
                _ => {
                    for k in 2..=l {
                        let k = k as f64;
                        let p2 = ((2.0 * k - 1.0) * z * p1 - (k - 1.0) * p0) / k;
                        p0 = p1;
                        p1 = p2;
                    }
                    p1
                }
            };
            sum += z * p / steps as f64;
        }
        let expect = 2.0 * std::f64::consts::PI * sum;
        assert!(
            (cosine_lobe(l) - expect).abs() < 1e-8,
            "Â{l}: {} vs {expect}",
            cosine_lobe(l)
        );
    }
}

#[test]
fn irradiance_of_a_constant_environment_is_exact() {
    let layout = CubemapLayout::new(16).unwrap();
    let sh = CubemapSh::new(layout, IRRADIANCE_ORDER);
    let lighting = sh.project(&HaarCubemap::constant(layout, [1.0, 2.0, 0.5]));
    let expect = [1.0, 2.0, 0.5].map(|c: f32| c * std::f32::consts::PI);
    let mut rng = Rng(1);
    for _ in 0..20 {
        let n = [rng.next(), rng.next(), rng.next()];
        let e = irradiance(&lighting, IRRADIANCE_ORDER, n);
        for k in 0..3 {
            assert!(
                (e[k] - expect[k]).abs() < 1e-5 * expect[k],
                "{e:?} vs {expect:?}"
            );
        }
    }
}

#[test]
fn a_constant_cubemap_projects_to_its_dc_term() {
    let layout = CubemapLayout::new(8).unwrap();
    let sh = CubemapSh::new(layout, 6);
    let l = sh.project(&HaarCubemap::constant(layout, [1.0; 3]));
    let dc = (4.0 * std::f32::consts::PI).sqrt();
    assert!((l.coefficients[0][0] - dc).abs() < 1e-5 * dc);
    for c in &l.coefficients[1..] {
        assert!(c[0].abs() < 1e-5, "{c:?}");
    }
}

#[test]
fn transfer_of_an_unshadowed_row_is_the_cosine_convolution() {
    // A white Lambertian receiver with no visibility: its texel row ∫_t cos/π dω projects to the
    // analytic transfer Â_l Y_lm(n)/π, up to the texel integration (N = 32).
    let layout = CubemapLayout::new(32).unwrap();
    let order = 8;
    let sh = CubemapSh::new(layout, order);
    let n = [0.3f64, 0.8, -0.52];
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    let n = n.map(|v| v / len);
    let k = 8;
    let row: Vec<f32> = (0..layout.texel_count())
        .map(|t| {
            // A k×k midpoint rule of ∫_t max(n·ω, 0)/π dω.
            let (face, s, tt) = layout.texel_coords(t);
            let mut sum = 0.0;
            for j in 0..k {
                for i in 0..k {
                    let (a, b) = layout.face_coords(
                        s,
                        tt,
                        (i as f64 + 0.5) / k as f64,
                        (j as f64 + 0.5) / k as f64,
                    );
                    let d = face.direction(a, b);
                    let dl = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    let cos = (d[0] * n[0] + d[1] * n[1] + d[2] * n[2]) / dl;
                    sum += cos.max(0.0) * CubemapLayout::solid_angle_density(a, b);
                }
            }
            let area = (2.0 / 32.0f64 / k as f64).powi(2);
            (sum * area / std::f64::consts::PI) as f32
        })
        .collect();
    let mut got = vec![0f32; terms(order)];
    sh.transfer(&row, &mut got);
    let mut expect = vec![0f32; terms(order)];
    unshadowed_transfer(order, n, &mut expect);
    for (i, (g, e)) in got.iter().zip(&expect).enumerate() {
        assert!((g - e).abs() < 2e-4, "T{i}: {g} vs {e}");
    }
}

#[test]
fn validation_names_each_fault() {
    let mut l = ShLighting::zero(3);
    assert_eq!(l.validate(), Ok(()));
    assert_eq!(
        l.validate_for(4),
        Err(ShError::OrderMismatch {
            expected: 4,
            got: 3
        })
    );
    l.coefficients[10][1] = f32::NAN;
    assert_eq!(l.validate(), Err(ShError::NotFinite { index: 10, l: 3 }));
    l.coefficients.pop();
    assert_eq!(
        l.validate(),
        Err(ShError::WrongLength {
            order: 3,
            expected: 16,
            got: 15
        })
    );
    assert_eq!(
        ShLighting::zero(31).validate(),
        Err(ShError::UnsupportedOrder(31))
    );
}

#[test]
fn zonal_coefficients_follow_funk_hecke() {
    // The clamped cosine's are Â_l; a band-limited lobe's reproduce its projection.
    let clamped = zonal_coefficients(12, 32, |z| z.max(0.0));
    for (l, c) in clamped.iter().enumerate() {
        assert!((c - cosine_lobe(l as u32)).abs() < 1e-12, "l = {l}: {c}");
    }
    // h(z) = z² is P₀/3 + 2P₂/3: λ₀ = 4π/3, λ₂ = 8π/15 (2π · 2/3 · 2/5), others 0.
    let square = zonal_coefficients(4, 8, |z| z * z);
    let pi = std::f64::consts::PI;
    for (l, expect) in [4.0 * pi / 3.0, 0.0, 8.0 * pi / 15.0, 0.0, 0.0]
        .iter()
        .enumerate()
    {
        assert!((square[l] - expect).abs() < 1e-12, "l = {l}: {}", square[l]);
    }
    // Funk–Hecke itself: the integral of Y_lm against a lobe about an axis, by the exact
    // quadrature, is λ_l Y_lm(axis).
    let axis = [0.3f64, -0.5, 0.81];
    let len = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let axis = axis.map(|v| v / len);
    let lambda = zonal_coefficients(6, 16, |z| ((z + 1.0) * 0.5).powi(6));
    let projected = project_function(6, |d| {
        let z = d[0] * axis[0] + d[1] * axis[1] + d[2] * axis[2];
        [((z + 1.0) * 0.5).powi(6), 0.0, 0.0]
    });
    let y = eval(6, axis);
    for (i, p) in projected.iter().enumerate() {
        let expect = lambda[band(i) as usize] * y[i];
        assert!(
            (p[0] - expect).abs() < 1e-10,
            "coefficient {i}: {} vs {expect}",
            p[0]
        );
    }
}
