//! The brute-force reference: the rendering integral as a full texel sum with untruncated,
//! untransformed transport. Slow and simple on purpose; tests compare the fast paths against it.

use protocol::HaarCubemap;
use scenes::bake::TexelTransport;

/// `out_r = tint_r ⊙ Σ_t T_rt L_t + Σ_t B_rt ⊙ L_t` over every texel (`B` the bounced light off
/// coloured surfaces, per channel, when the bake has it), in f64.
pub fn brute_force(transport: &TexelTransport, lighting: &HaarCubemap) -> Vec<[f32; 3]> {
    assert_eq!(transport.layout, lighting.layout);
    let texels = transport.layout.texel_count();
    (0..transport.receivers())
        .map(|r| {
            let mut acc = [0f64; 3];
            for (t, &v) in transport.row(r).iter().enumerate() {
                if v != 0.0 {
                    for c in 0..3 {
                        acc[c] += v as f64 * lighting.texels[t][c] as f64;
                    }
                }
            }
            let tint = transport.tints[r];
            std::array::from_fn(|c| {
                let bounced = transport.indirect.as_ref().map_or(0.0, |b| {
                    let row = &b[(r * 3 + c) * texels..(r * 3 + c + 1) * texels];
                    row.iter()
                        .zip(&lighting.texels)
                        .map(|(&v, l)| v as f64 * l[c] as f64)
                        .sum::<f64>()
                });
                (acc[c] * tint[c] as f64 + bounced) as f32
            })
        })
        .collect()
}

/// Relative L2 error `‖a − b‖ / ‖b‖` over all RGB values.
pub fn relative_l2(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let mut num = 0f64;
    let mut den = 0f64;
    for (x, y) in a.iter().zip(b) {
        for c in 0..3 {
            num += (x[c] as f64 - y[c] as f64).powi(2);
            den += (y[c] as f64).powi(2);
        }
    }
    if den == 0.0 {
        num.sqrt()
    } else {
        (num / den).sqrt()
    }
}
