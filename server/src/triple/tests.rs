use super::*;
use protocol::haar::forward_cubemap;
use protocol::LightingTerm;
use scenes::brdf::Material;

/// A unit sphere at the origin: `rings × segments` vertices, normals outwards.
fn sphere(rings: u32, segments: u32) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let mut p = Vec::new();
    for i in 0..rings {
        let theta = std::f32::consts::PI * (i as f32 + 0.5) / rings as f32;
        for j in 0..segments {
            let phi = 2.0 * std::f32::consts::PI * j as f32 / segments as f32;
            p.push([
                theta.sin() * phi.cos(),
                theta.cos(),
                theta.sin() * phi.sin(),
            ]);
        }
    }
    (p.clone(), p)
}

/// Unoccluded visibility rows of convex geometry: `∫_texel max(n · ω, 0) dω` (`sub²` samples a
/// texel), every coefficient.
fn open_sky_rows(layout: CubemapLayout, normals: &[[f32; 3]], sub: u32) -> VisibilityRows {
    let rows: Vec<Vec<(u32, f32)>> = normals
        .par_iter()
        .map(|&n| {
            let n = Vec3::from(n);
            let texels: Vec<f64> = (0..layout.texel_count())
                .map(|t| {
                    let omega = layout.texel_solid_angle(t);
                    let mut sum = 0.0;
                    for j in 0..sub {
                        for i in 0..sub {
                            let w = layout.texel_direction_at(
                                t,
                                (i as f64 + 0.5) / sub as f64,
                                (j as f64 + 0.5) / sub as f64,
                            );
                            sum += n.dot(w).max(0.0) as f64;
                        }
                    }
                    sum / (sub * sub) as f64 * omega
                })
                .collect();
            forward_cubemap(layout, &texels)
                .iter()
                .enumerate()
                .filter(|(_, &c)| c != 0.0)
                .map(|(i, &c)| (i as u32, c as f32))
                .collect()
        })
        .collect();
    VisibilityRows::from_rows(layout, &rows)
}

fn material(m: &Material, layout: CubemapLayout, grid: u32) -> TripleMaterial {
    let brdf = ReflectionBrdf::new(m);
    let table = LobeTable::build(brdf.shape, layout, CubemapLayout::new(grid).unwrap(), 0.0);
    TripleMaterial {
        brdf: std::sync::Arc::new(brdf),
        table: std::sync::Arc::new(table),
    }
}

/// Lighting with every coefficient: a smooth sky, a warm sun texel, noise.
fn busy_lighting(layout: CubemapLayout) -> SparseLighting {
    let sun = layout.texel_of_direction(Vec3::new(0.4, 0.8, 0.3).normalize());
    let texels: Vec<[f32; 3]> = (0..layout.texel_count())
        .map(|t| {
            let d = layout.texel_direction(t);
            let sky = 0.3 + 0.5 * d.y.max(0.0);
            let wiggle = 0.1 * ((t * 7919) % 13) as f32 / 13.0;
            let s = if t == sun { 50.0 } else { 0.0 };
            [
                sky + wiggle + s,
                sky + s * 0.8,
                sky * 1.2 + wiggle + s * 0.6,
            ]
        })
        .collect();
    let coeffs = forward_cubemap(layout, &texels);
    SparseLighting {
        resolution: layout.resolution(),
        terms: coeffs
            .iter()
            .enumerate()
            .map(|(i, &rgb)| LightingTerm {
                index: i as u32,
                rgb,
            })
            .collect(),
    }
}

/// The lobe selection of a `rings × segments` sphere seen from (0.5, 1, 4), vertex `v` of material
/// `v % materials.len()`.
fn sphere_selection(rings: u32, segments: u32, materials: &[TripleMaterial]) -> Vec<VertexLobe> {
    let (positions, normals) = sphere(rings, segments);
    let material_of: Vec<u16> = (0..positions.len())
        .map(|v| (v % materials.len()) as u16)
        .collect();
    let eye = Vec3::new(0.5, 1.0, 4.0);
    select(&positions, &normals, &material_of, materials, eye)
}

/// A Phong lobe of `exponent` (on a 6×`grid`² reflection grid) and a GGX conductor (α 0.3, on
/// 6×8²): materials 0 and 1.
fn phong_and_ggx(layout: CubemapLayout, exponent: f32, grid: u32) -> Vec<TripleMaterial> {
    let ggx = Material::RoughConductor {
        alpha: 0.3,
        specular_reflectance: [0.9, 0.8, 0.6],
        eta: None,
        k: None,
    };
    vec![
        material(&phong(exponent), layout, grid),
        material(&ggx, layout, 8),
    ]
}

fn phong(exponent: f32) -> Material {
    Material::Phong {
        exponent,
        specular_reflectance: [0.7, 0.6, 0.5],
        diffuse_reflectance: [0.2, 0.3, 0.4],
    }
}

fn relative_error(a: &[[f32; 3]], b: &[[f64; 3]]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (0..3).map(|c| (x[c] as f64 - y[c]).powi(2)).sum::<f64>())
        .sum();
    let den: f64 = b.iter().map(|y| y.iter().map(|v| v * v).sum::<f64>()).sum();
    (num / den).sqrt()
}

/// With every coefficient of lighting, visibility and BRDF, the fast product form and the paper's
/// lazy triple product equal the texel-domain triple product.
#[test]
fn fast_and_lazy_triple_products_equal_the_texel_domain_integral() {
    let layout = CubemapLayout::new(8).unwrap();
    let (positions, normals) = sphere(8, 16);
    let visibility = open_sky_rows(layout, &normals, 4);
    let materials = phong_and_ggx(layout, 30.0, 8);
    let material_of: Vec<u16> = (0..positions.len()).map(|v| (v % 2) as u16).collect();
    let lighting = busy_lighting(layout);
    for eye in [Vec3::new(0.0, 0.5, 4.0), Vec3::new(-3.0, 1.0, -2.0)] {
        let selection = select(&positions, &normals, &material_of, &materials, eye);
        let mut products = LightingProducts::new(layout, &lighting);
        products.prepare(&materials, &selection);
        let reference = relight_reference(&visibility, &selection, &materials, &lighting);
        let fast = relight(&visibility, &selection, &products);
        let lazy = relight_lazy(&visibility, &selection, &materials, &lighting);
        let (ef, el) = (
            relative_error(&fast, &reference),
            relative_error(&lazy, &reference),
        );
        assert!(ef < 1e-5, "fast: {ef}");
        assert!(el < 1e-5, "lazy: {el}");
    }
}

/// A glossy sphere under one bright texel: the brightest vertex is where the normal halves the
/// angle between the light and the camera, and it follows the camera.
#[test]
fn highlight_sits_at_the_mirror_direction_and_follows_the_camera() {
    let layout = CubemapLayout::new(32).unwrap();
    let (positions, normals) = sphere(90, 180);
    let visibility = open_sky_rows(layout, &normals, 1);
    let materials = vec![material(
        &Material::Phong {
            exponent: 400.0,
            specular_reflectance: [1.0; 3],
            diffuse_reflectance: [0.0; 3],
        },
        layout,
        32,
    )];
    let material_of = vec![0u16; positions.len()];
    let light = Vec3::new(0.3, 0.7, 0.5).normalize();
    let texel = layout.texel_of_direction(light);
    let light = layout.texel_direction(texel);
    let mut texels = vec![[0.0f32; 3]; layout.texel_count()];
    texels[texel] = [1.0; 3];
    let coeffs = forward_cubemap(layout, &texels);
    let lighting = SparseLighting {
        resolution: 32,
        terms: coeffs
            .iter()
            .enumerate()
            .filter(|(_, c)| c[0] != 0.0)
            .map(|(i, &rgb)| LightingTerm {
                index: i as u32,
                rgb,
            })
            .collect(),
    };
    let mut products = LightingProducts::new(layout, &lighting);
    let mut previous: Option<Vec3> = None;
    for eye in [
        Vec3::new(0.0, 0.0, 50.0),
        Vec3::new(40.0, 10.0, 20.0),
        Vec3::new(-20.0, 45.0, 5.0),
    ] {
        let selection = select(&positions, &normals, &material_of, &materials, eye);
        let before = products.len();
        let made = products.prepare(&materials, &selection);
        // New rows are added; past the cap, rows this view does not read are dropped first (the
        // relighting below reads every row the view needs).
        assert!((made..=before + made).contains(&products.len()));
        let radiance = relight(&visibility, &selection, &products);
        let brightest = (0..radiance.len())
            .max_by(|&a, &b| radiance[a][1].total_cmp(&radiance[b][1]))
            .unwrap();
        let n = Vec3::from(normals[brightest]);
        let expected = ((eye - n).normalize() + light).normalize();
        let degrees = n.dot(expected).clamp(-1.0, 1.0).acos().to_degrees();
        // The sphere's vertices are 1 degree apart, the light texel about 2.8 degrees wide.
        assert!(
            degrees < 2.0,
            "eye {eye}: highlight {degrees} degrees from the half vector"
        );
        if let Some(p) = previous {
            assert!(
                p.dot(n) < 0.99,
                "the highlight did not move with the camera"
            );
        }
        previous = Some(n);
    }
}

/// The diffuse limit: a Lambertian material reflects the dot product of lighting and visibility
/// times its albedo over π, which is what the wavelet mode evaluates: at every vertex, those the
/// camera sees from behind included (their BRDF is read at the horizon, `view_above_horizon`).
#[test]
fn lambertian_material_is_the_double_product() {
    let layout = CubemapLayout::new(8).unwrap();
    let (positions, normals) = sphere(6, 12);
    let visibility = open_sky_rows(layout, &normals, 4);
    let albedo = [0.8f32, 0.5, 0.2];
    let materials = vec![material(&Material::Lambertian { albedo }, layout, 8)];
    let material_of = vec![0u16; positions.len()];
    let lighting = busy_lighting(layout);
    let selection = select(
        &positions,
        &normals,
        &material_of,
        &materials,
        Vec3::new(0.0, 0.0, 5.0),
    );
    let mut products = LightingProducts::new(layout, &lighting);
    products.prepare(&materials, &selection);
    assert_eq!(
        products.len(),
        0,
        "a Lambertian material has no lobe to multiply"
    );
    let fast = relight(&visibility, &selection, &products);
    let dense = &products.coefficients;
    for (v, out) in fast.iter().enumerate() {
        for c in 0..3 {
            let dot: f64 = visibility
                .row(v)
                .entries()
                .map(|(i, x)| x as f64 * dense[i as usize][c] as f64)
                .sum();
            let expected = dot * albedo[c] as f64 / std::f64::consts::PI;
            assert!(
                (out[c] as f64 - expected).abs() <= 1e-5 * expected.abs().max(1e-3),
                "vertex {v} channel {c}: {} vs {expected}",
                out[c]
            );
        }
    }
}

/// The products as `prepare` makes them (face by face, skipping faces a row has no coefficient on,
/// into buffers a previous lighting left) equal the whole-cubemap product of the lighting's and the
/// row's texels, `forward(inverse(L) ⊙ inverse(ρ_row))`, exactly: a narrow Phong lobe's rows touch
/// one to three faces, a GGX lobe's nearly all six.
#[test]
fn products_equal_the_whole_cubemap_product_after_a_lighting_change() {
    let layout = CubemapLayout::new(8).unwrap();
    let materials = phong_and_ggx(layout, 200.0, 16);
    let selection = sphere_selection(8, 16, &materials);
    let first = busy_lighting(layout);
    let mut second = first.clone();
    for t in &mut second.terms {
        t.rgb = [t.rgb[2] * 0.5, t.rgb[0], -t.rgb[1]];
    }
    let mut products = LightingProducts::new(layout, &first);
    products.prepare(&materials, &selection);
    products.set_lighting(&second);
    assert!(products.is_empty(), "a new lighting drops every product");
    let made = products.prepare(&materials, &selection);
    assert_eq!(made, rows_read(&selection, None).len());
    let mut coefficients = vec![[0.0f32; 3]; layout.texel_count()];
    for t in &second.terms {
        coefficients[t.index as usize] = t.rgb;
    }
    let light = inverse_cubemap(layout, &coefficients);
    let per_face = layout.texel_count() / 6;
    let mut faces_skipped = [0usize; 2];
    for &(m, row) in rows_read(&selection, None).iter() {
        let table = &materials[m as usize].table;
        let (indices, values) = table.row(row as usize);
        let mut dense = vec![0.0f32; layout.texel_count()];
        for (&i, &v) in indices.iter().zip(values) {
            dense[i as usize] = v;
        }
        let lobe = inverse_cubemap(layout, &dense);
        let texels: Vec<[f32; 4]> = light
            .iter()
            .zip(&lobe)
            .map(|(l, &p)| [l[0] * p, l[1] * p, l[2] * p, 0.0])
            .collect();
        let expected = forward_cubemap(layout, &texels);
        assert_eq!(
            products.product((m, row)).unwrap(),
            expected.as_slice(),
            "material {m} row {row}"
        );
        faces_skipped[m as usize] += (0..6)
            .filter(|f| !indices.iter().any(|&i| i as usize / per_face == *f))
            .count();
    }
    assert!(faces_skipped[0] > 0, "no Phong row skipped a face");
}

/// The selection, the gather and the products for a subset of vertices (what a frame's view
/// reads): the radiance there equals the whole mesh's, bit for bit, the others are zero, and only
/// the rows the subset reads are made.
#[test]
fn a_subset_of_vertices_reads_its_own_rows_only() {
    let layout = CubemapLayout::new(8).unwrap();
    let (positions, normals) = sphere(8, 16);
    let visibility = open_sky_rows(layout, &normals, 2);
    let materials = vec![material(&phong(200.0), layout, 16)];
    let material_of = vec![0u16; positions.len()];
    let selection = select(
        &positions,
        &normals,
        &material_of,
        &materials,
        Vec3::new(0.5, 1.0, 4.0),
    );
    let lighting = busy_lighting(layout);
    let mut all = LightingProducts::new(layout, &lighting);
    all.prepare(&materials, &selection);
    let whole = relight(&visibility, &selection, &all);
    // The vertices facing +Z, as a camera there would see them.
    let read: Vec<bool> = normals.iter().map(|n| n[2] > 0.2).collect();
    let selected = select_for(
        &positions,
        &normals,
        &material_of,
        &materials,
        Vec3::new(0.5, 1.0, 4.0),
        Some(&read),
    );
    for (v, &r) in read.iter().enumerate() {
        if r {
            assert_eq!(selected[v], selection[v], "vertex {v}");
        } else {
            assert_eq!(
                (selected[v].weights, selected[v].lobe_scale),
                ([0.0; 4], [0.0; 3])
            );
        }
    }
    for selection in [&selection, &selected] {
        let mut some = LightingProducts::new(layout, &lighting);
        let made = some.prepare_for(&materials, selection, Some(&read));
        assert!(made > 0 && made < all.len(), "{made} of {} rows", all.len());
        let part = relight_for(&visibility, selection, &some, Some(&read));
        for (v, (&r, (a, b))) in read.iter().zip(whole.iter().zip(&part)).enumerate() {
            assert_eq!(*b, if r { *a } else { [0.0; 3] }, "vertex {v}");
        }
        // In mesh order, the same radiance bit for bit.
        let in_mesh_order = relight_in_order(
            &visibility,
            selection,
            &some,
            Some(&read),
            GatherOrder::Mesh,
        );
        assert_eq!(in_mesh_order, part);
    }
}

/// The rows a selection reads, listed from a dense marking, equal the sorted and deduplicated list
/// of every read vertex's weighted rows (the definition), for every vertex and for a subset, over
/// two materials with reflection grids of different sizes.
#[test]
fn rows_read_lists_the_weighted_rows_of_the_vertices_read() {
    let layout = CubemapLayout::new(8).unwrap();
    let (positions, normals) = sphere(8, 16);
    let materials = phong_and_ggx(layout, 30.0, 16);
    let material_of: Vec<u16> = (0..positions.len()).map(|v| (v % 3 % 2) as u16).collect();
    let selection = select(
        &positions,
        &normals,
        &material_of,
        &materials,
        Vec3::new(-1.0, 2.0, 3.0),
    );
    let half: Vec<bool> = normals.iter().map(|n| n[0] > 0.0).collect();
    for read in [None, Some(half.as_slice())] {
        let mut expected: Vec<RowKey> = selection
            .iter()
            .enumerate()
            .filter(|&(v, lobe)| read.is_none_or(|r| r[v]) && has_lobe(lobe))
            .flat_map(|(_, lobe)| {
                (0..4)
                    .filter(|&k| lobe.weights[k] != 0.0)
                    .map(|k| (lobe.material, lobe.rows[k]))
                    .collect::<Vec<_>>()
            })
            .collect();
        expected.sort_unstable();
        expected.dedup();
        assert!(expected.iter().any(|k| k.0 == 1), "both materials read");
        assert_eq!(rows_read(&selection, read), expected);
    }
    assert!(rows_read(&[], None).is_empty());
}

/// The gather's order lists every vertex read once, grouped by its lobe's first row (the cell of
/// the reflection grid) in key order, the vertices of a group in mesh order, and those without a
/// lobe last.
#[test]
fn the_gather_visits_each_vertex_read_once_grouped_by_its_reflection_cell() {
    let layout = CubemapLayout::new(8).unwrap();
    let mut materials = phong_and_ggx(layout, 30.0, 8);
    materials.push(material(
        &Material::Lambertian {
            albedo: [0.5, 0.5, 0.5],
        },
        layout,
        8,
    ));
    let selection = sphere_selection(12, 24, &materials);
    assert!(
        selection.iter().any(|l| !has_lobe(l)),
        "a vertex without a lobe"
    );
    let space = RowSpace::of(&selection);
    let key = |v: u32| space.cell(&selection[v as usize]);
    let some: Vec<bool> = (0..selection.len()).map(|v| v % 5 != 2).collect();
    for read in [None, Some(some.as_slice())] {
        let order = gather_order(&space, &selection, read);
        let mut listed = order.clone();
        listed.sort_unstable();
        let expected: Vec<u32> = (0..selection.len() as u32)
            .filter(|&v| read.is_none_or(|r| r[v as usize]))
            .collect();
        assert_eq!(listed, expected, "each vertex read, once");
        for w in order.windows(2) {
            assert!(
                (key(w[0]), w[0]) < (key(w[1]), w[1]),
                "vertices {} then {}",
                w[0],
                w[1]
            );
        }
        let groups = order.windows(2).filter(|w| key(w[0]) != key(w[1])).count() + 1;
        assert!(groups > 10 && groups < order.len() / 2, "{groups} groups");
    }
}

/// Streamed copies equal plain ones, into aligned and unaligned targets.
#[test]
fn streamed_copies_equal_plain_ones() {
    let src: Vec<[f32; 4]> = (0..1000)
        .map(|i| [i as f32, -(i as f32), 0.5 * i as f32, f32::MIN_POSITIVE])
        .collect();
    let mut buffer = vec![0.0f32; 4 * src.len() + 4];
    for offset in 0..4 {
        let dst: &mut [[f32; 4]] = buffer[offset..offset + 4 * src.len()].as_chunks_mut().0;
        stream_copy(dst, &src);
        assert_eq!(dst, src.as_slice(), "offset {offset}");
        dst.fill([0.0; 4]);
    }
}

/// Within chunks (the GPU's), the gather's order keeps each chunk's vertices in its own segment,
/// grouped by reflection cell there as the whole mesh's order is.
#[test]
fn the_gather_order_within_chunks_keeps_each_chunk_in_its_segment() {
    let layout = CubemapLayout::new(8).unwrap();
    let materials = phong_and_ggx(layout, 30.0, 8);
    let selection = sphere_selection(12, 24, &materials);
    let space = RowSpace::of(&selection);
    let n = selection.len();
    let whole = std::iter::once(0..n).collect::<Vec<_>>();
    let chunkings: [&[std::ops::Range<usize>]; 3] =
        [&whole, &[0..100, 100..101, 101..n], &[0..0, 0..n]];
    for ranges in chunkings {
        let order = gather_order_within(&space, &selection, ranges);
        let mut at = 0;
        for range in ranges {
            let segment = &order[at..at + range.len()];
            let mut sorted: Vec<u32> = (range.start as u32..range.end as u32).collect();
            sorted.sort_by_key(|&v| (space.cell(&selection[v as usize]), v));
            assert_eq!(segment, sorted.as_slice(), "chunk {range:?}");
            at += range.len();
        }
        assert_eq!(at, order.len());
    }
}

/// Numbers in [−1, 1) from a fixed seed (the tests' own, no crate needed).
fn noise(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 23) as f32) - 1.0
        })
        .collect()
}

/// The copies of the products and the gather that this CPU runs (AVX2 where it has it) give the
/// bits of the portable ones, at the service's resolutions.
#[test]
fn the_products_and_gathers_this_cpu_runs_equal_the_portable_ones_bit_for_bit() {
    for resolution in [8, 32, 64] {
        let layout = CubemapLayout::new(resolution).unwrap();
        let n = layout.texel_count();
        let texels: Vec<[f32; 3]> = noise(1, 3 * n).as_chunks().0.to_vec();
        // A sparse row over five faces, as a GGX row is.
        let values = noise(2, n / 3);
        let indices: Vec<u32> = (0..n / 3).map(|k| (3 * k + k % 2) as u32).collect();
        let (mut fastest, mut portable) = (vec![[0.0f32; 4]; n], vec![[0.0f32; 4]; n]);
        let mut scratch = ProductScratch::new(layout);
        lighting_times_row(
            layout,
            &texels,
            (&indices, &values),
            &mut fastest,
            &mut scratch,
        );
        lighting_times_row_portable(
            layout,
            &texels,
            (&indices, &values),
            &mut portable,
            &mut scratch,
        );
        assert!(fastest.iter().any(|p| p[0] != 0.0));
        assert_eq!(fastest, portable, "products at 6×{resolution}²");

        let entries = 700;
        let indices: Vec<u16> = (0..entries).map(|k| (k * 31 % n) as u16).collect();
        let codes: Vec<i16> = noise(3, entries)
            .iter()
            .map(|x| (x * 32767.0) as i16)
            .collect();
        let products: Vec<Vec<[f32; 4]>> = (0..5)
            .map(|k| noise(4 + k, 4 * n).as_chunks().0.to_vec())
            .collect();
        let rows = [0, 1, 2, 3].map(|k| products[k + 1].as_slice());
        let inputs = (
            indices.as_slice(),
            codes.as_slice(),
            products[0].as_slice(),
            rows,
            [0.1, 0.2, 0.3, 0.4],
        );
        let bits = |(a, b): ([f32; 4], [f32; 4])| (a.map(f32::to_bits), b.map(f32::to_bits));
        assert_eq!(
            bits(gather_fastest::<true, true>(inputs)),
            bits(gather::<true, true>(inputs))
        );
        assert_eq!(
            bits(gather_fastest::<true, false>(inputs)),
            bits(gather::<true, false>(inputs))
        );
        assert_eq!(
            bits(gather_fastest::<false, true>(inputs)),
            bits(gather::<false, true>(inputs))
        );
    }
}
