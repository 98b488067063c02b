//! Structural similarity (Wang, Bovik, Sheikh and Simoncelli 2004) of two 8-bit grey images of one
//! size, as scikit-image's `structural_similarity` computes it by default: a 7 x 7 uniform window,
//! K1 = 0.01, K2 = 0.03, dynamic range 255, sample (co)variances (N - 1), the mean of the SSIM map
//! over the windows that lie wholly inside the image. Sums over windows come from summed-area tables,
//! so a frame costs a few passes over its pixels.

/// Window side (px).
pub const WINDOW_PX: usize = 7;

const K1: f64 = 0.01;
const K2: f64 = 0.03;
const RANGE: f64 = 255.0;

/// Summed-area table of `f(pixel)` with a zero first row and column: `(width + 1) x (height + 1)`.
fn table(width: usize, height: usize, f: impl Fn(usize) -> f64) -> Vec<f64> {
    let w1 = width + 1;
    let mut t = vec![0.0; w1 * (height + 1)];
    for v in 0..height {
        let mut row = 0.0;
        for u in 0..width {
            row += f(v * width + u);
            t[(v + 1) * w1 + u + 1] = t[v * w1 + u + 1] + row;
        }
    }
    t
}

/// Sum of a table over the window whose top-left pixel is `(u, v)`.
fn window_sum(t: &[f64], w1: usize, u: usize, v: usize) -> f64 {
    let n = WINDOW_PX;
    t[(v + n) * w1 + u + n] - t[v * w1 + u + n] - t[(v + n) * w1 + u] + t[v * w1 + u]
}

/// SSIM of `a` and `b` (`width x height`, row-major); `None` when the sizes disagree or the image is
/// smaller than one window. 1 for identical images; near 0 for unrelated ones.
pub fn ssim(a: &[u8], b: &[u8], width: usize, height: usize) -> Option<f64> {
    let n_px = width.checked_mul(height)?;
    if a.len() != n_px || b.len() != n_px || width < WINDOW_PX || height < WINDOW_PX {
        return None;
    }
    let x = |i: usize| f64::from(a[i]);
    let y = |i: usize| f64::from(b[i]);
    let sx = table(width, height, x);
    let sy = table(width, height, y);
    let sxx = table(width, height, |i| x(i) * x(i));
    let syy = table(width, height, |i| y(i) * y(i));
    let sxy = table(width, height, |i| x(i) * y(i));
    let w1 = width + 1;
    let n = (WINDOW_PX * WINDOW_PX) as f64;
    let (c1, c2) = ((K1 * RANGE).powi(2), (K2 * RANGE).powi(2));
    let mut total = 0.0;
    let mut windows = 0usize;
    for v in 0..=height - WINDOW_PX {
        for u in 0..=width - WINDOW_PX {
            let (mx, my) = (window_sum(&sx, w1, u, v) / n, window_sum(&sy, w1, u, v) / n);
            let cov =
                |t: &[f64], m1: f64, m2: f64| (window_sum(t, w1, u, v) - n * m1 * m2) / (n - 1.0);
            let (vx, vy, vxy) = (cov(&sxx, mx, mx), cov(&syy, my, my), cov(&sxy, mx, my));
            total += ((2.0 * mx * my + c1) * (2.0 * vxy + c2))
                / ((mx * mx + my * my + c1) * (vx + vy + c2));
            windows += 1;
        }
    }
    Some(total / windows as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(width: usize, height: usize, seed: u32) -> Vec<u8> {
        (0..width * height)
            .map(|i| {
                let h = (i as u32 ^ seed).wrapping_mul(2_654_435_761);
                (h >> 24) as u8
            })
            .collect()
    }

    #[test]
    fn identical_images_score_one_and_unrelated_noise_near_zero() {
        let a = pattern(40, 30, 1);
        assert!((ssim(&a, &a, 40, 30).unwrap() - 1.0).abs() < 1e-12);
        let b = pattern(40, 30, 99);
        let s = ssim(&a, &b, 40, 30).unwrap();
        assert!(s.abs() < 0.1, "{s}");
        assert!(
            (ssim(&b, &a, 40, 30).unwrap() - s).abs() < 1e-12,
            "symmetric"
        );
    }

    #[test]
    fn a_worked_example_of_one_window() {
        // One 7 x 7 window: x = 0..48 in raster order, y = 2 x. Means 24 and 48; sample variance of
        // x 2 (1^2 + ... + 24^2) / 48 = 9800 / 48, of y four times that, covariance twice that.
        let x: Vec<u8> = (0..49).collect();
        let y: Vec<u8> = x.iter().map(|v| 2 * v).collect();
        let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
        let vx = 9800.0 / 48.0;
        let expected = ((2.0 * 24.0 * 48.0 + c1) * (2.0 * 2.0 * vx + c2))
            / ((24.0f64.powi(2) + 48.0f64.powi(2) + c1) * (vx + 4.0 * vx + c2));
        let s = ssim(&x, &y, 7, 7).unwrap();
        assert!((s - expected).abs() < 1e-12, "{s} vs {expected}");
    }

    #[test]
    fn sizes_that_disagree_or_fit_no_window_give_none() {
        let a = pattern(10, 10, 1);
        assert_eq!(ssim(&a, &a[..50], 10, 10), None);
        assert_eq!(ssim(&a[..36], &a[..36], 6, 6), None);
    }
}
