//! Turning a world-frame query into network inputs, and network outputs back into world θ.
//!
//! Independent of any map type: the caller passes occupancy as a closure.
//!
//! **Egocentric frame.** Origin at the human's start p_h(0); +x' along θ0 (from the human
//! towards the robot), +y' 90° counter-clockwise from it (the human's left when facing the
//! robot). A world point p maps to p' = R(−θ0)·(p − p_h(0)).
//!
//! **Image layout.** Row-major, `side × side`, like a map picture viewed with the robot
//! straight to the right of the centre: column index grows with x' (column 0 is behind),
//! row index grows with *decreasing* y' (row 0 is the far left). The centre of pixel (r, c) is
//! x' = (c + ½ − side/2)·px, y' = (side/2 − r − ½)·px, so p_h(0) sits at the image centre.

use crate::config::{InputConventions, MASK_BINS, MASK_PLANES, Theta0Input};
use std::f64::consts::{PI, TAU};

/// Words of one plane of [`StepMasks`].
pub const MASK_WORDS: usize = MASK_BINS / 64;

/// What the map-prepared network ([`crate::config::Arch::Cspace`]) reads at one path vertex:
/// [`MASK_PLANES`] world-frame orientation masks of [`MASK_BINS`] bits, plane p in words
/// `p·4 .. p·4 + 4`, bit b % 64 of a plane's word b / 64 = the bin centred at −π + (b + ½)·2π/256 (bins
/// tile [−π, π)).
/// The planes, as the service fills them from its prepared map: (0) orientations certainly
/// clear by the prepared "wide" clearance with the human at p_h(t); (1) orientations that may
/// be free there (the rest are certainly blocked); (2) plane 1 intersected over the path from
/// the previous vertex to this one (at the start: plane 1).
pub type StepMasks = [u64; MASK_PLANES * MASK_WORDS];

/// The θ0-relative profile of one vertex's masks: for each plane, `bins` values, value j the
/// fraction of set mask bits among the 256/`bins` centred on θ0 + j·2π/`bins` (the groups are
/// placed to the mask bin holding θ0, ≤ 1.5° off). Relative to θ0 like the egocentric image, so a rotated
/// building gives the same profile. `bins` must divide 256 and be ≥ 4 (checked by
/// [`crate::GuidanceNetConfig::validate`]); `out` holds `MASK_PLANES · bins` values.
pub fn orientation_profile(masks: &StepMasks, theta0: f64, bins: usize, out: &mut [f32]) {
    let group = MASK_BINS / bins.max(1);
    let width = TAU / MASK_BINS as f64;
    // The mask bin holding θ0, then back half a group: relative bin j starts there + j·group.
    let nearest = ((theta0 + PI).rem_euclid(TAU) / width) as usize % MASK_BINS;
    let start = (nearest + MASK_BINS - group / 2) % MASK_BINS;
    let field = if group >= 64 { u64::MAX } else { (1u64 << group) - 1 };
    let scale = 1.0 / group as f32;
    for (plane, values) in masks.chunks_exact(MASK_WORDS).zip(out.chunks_exact_mut(bins)) {
        let rotated = rotate_right(plane, start);
        for (j, v) in values.iter_mut().enumerate() {
            let bit = j * group;
            *v = ((rotated[bit / 64] >> (bit % 64)) & field).count_ones() as f32 * scale;
        }
    }
}

/// Bit i of the result is bit (i + by) mod 256 of `m`.
fn rotate_right(m: &[u64], by: usize) -> [u64; MASK_WORDS] {
    let (w, b) = (by / 64, by % 64);
    std::array::from_fn(|i| {
        let lo = m[(w + i) % MASK_WORDS];
        if b == 0 { lo } else { (lo >> b) | (m[(w + i + 1) % MASK_WORDS] << (64 - b)) }
    })
}

/// Samples world-frame occupancy into the egocentric image (see the module docs for layout).
///
/// `occupancy(x, y)` is queried at world points and must return 1.0 for blocked, 0.0 for
/// free (values are clamped to [0, 1]; NaN counts as blocked, because unknown blocks,
/// SPEC §3). Each pixel is the mean over `supersample²` points spread evenly inside it.
pub fn egocentric_image(
    occupancy: &impl Fn(f64, f64) -> f32,
    origin: [f64; 2],
    theta0: f64,
    conv: &InputConventions,
) -> Vec<f32> {
    let side = conv.image_side_px;
    let k = conv.supersample.max(1);
    let px = conv.pixel_size_m;
    let (s, c) = theta0.sin_cos();
    let half = side as f64 / 2.0;
    let inv = 1.0 / (k * k) as f32;
    // Sub-sample offsets inside a pixel, computed once (the hot loop below runs
    // side² · k² times per query and is on the guided planner's clock).
    let offsets: Vec<f64> = (0..k).map(|i| (i as f64 + 0.5) / k as f64).collect();
    let mut image = Vec::with_capacity(side * side);
    for r in 0..side {
        for col in 0..side {
            let mut sum = 0.0f32;
            for &oi in &offsets {
                let yl = (half - r as f64 - oi) * px;
                for &oj in &offsets {
                    let xl = (col as f64 + oj - half) * px;
                    let wx = origin[0] + c * xl - s * yl;
                    let wy = origin[1] + s * xl + c * yl;
                    let v = occupancy(wx, wy);
                    sum += if v.is_nan() { 1.0 } else { v.clamp(0.0, 1.0) };
                }
            }
            image.push(sum * inv);
        }
    }
    image
}

/// Quantises an image to the dataset's u8 storage (0 free … 255 blocked).
pub fn image_to_u8(image: &[f32]) -> Vec<u8> {
    image.iter().map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect()
}

/// Inverse of [`image_to_u8`]: the values the network saw during training.
pub fn image_from_u8(image: &[u8]) -> Vec<f32> {
    image.iter().map(|&v| f32::from(v) / 255.0).collect()
}

/// Expresses a world-frame human path in the egocentric frame of its first vertex,
/// divided by `position_scale_m`. An empty path gives an empty vector.
pub fn encode_path(path: &[[f64; 2]], theta0: f64, conv: &InputConventions) -> Vec<[f32; 2]> {
    let Some(&origin) = path.first() else {
        return Vec::new();
    };
    let (s, c) = theta0.sin_cos();
    let scale = 1.0 / conv.position_scale_m;
    path.iter()
        .map(|p| {
            let dx = p[0] - origin[0];
            let dy = p[1] - origin[1];
            [((c * dx + s * dy) * scale) as f32, ((-s * dx + c * dy) * scale) as f32]
        })
        .collect()
}

/// The θ0 slot of z_t (see [`Theta0Input`]).
pub fn encode_theta0(theta0: f64, conv: &InputConventions) -> [f32; 2] {
    match conv.theta0_input {
        Theta0Input::Egocentric => [1.0, 0.0],
        Theta0Input::World => [theta0.cos() as f32, theta0.sin() as f32],
    }
}

/// Training targets: (cos, sin) of θ(t) − θ0 for world angles `thetas`.
pub fn encode_angles(thetas: &[f64], theta0: f64) -> Vec<[f32; 2]> {
    thetas
        .iter()
        .map(|&t| {
            let d = t - theta0;
            [d.cos() as f32, d.sin() as f32]
        })
        .collect()
}

/// Half-width, in bins, of the window around a binned head's best bin whose softmax-weighted
/// mean is the decoded angle (below a bin's resolution; the window keeps a second mode out).
const BIN_DECODE_HALF_WIDTH: usize = 2;

/// Decodes one step of a binned head ([`crate::GuidanceNetConfig::output_bins`]): the scores
/// of the K bins of θ(t) − θ0 (bin j centred at j·2π/K) → (cos, sin) of the angle, the
/// softmax-weighted mean offset around the best bin. All-equal or non-finite scores decode
/// as bin 0 (no rotation).
pub fn decode_bins(scores: &[f32]) -> [f32; 2] {
    let k = scores.len();
    if k == 0 {
        return [1.0, 0.0];
    }
    let best = scores
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(j, _)| j);
    let half = BIN_DECODE_HALF_WIDTH.min((k - 1) / 2) as isize;
    let (mut weight, mut offset) = (0.0f64, 0.0f64);
    for d in -half..=half {
        let j = (best as isize + d).rem_euclid(k as isize) as usize;
        let w = f64::from(scores[j] - scores[best]).exp();
        if w.is_finite() {
            weight += w;
            offset += w * d as f64;
        }
    }
    let delta = (best as f64 + if weight > 0.0 { offset / weight } else { 0.0 }) * TAU / k as f64;
    [delta.cos() as f32, delta.sin() as f32]
}

/// The training target of a binned head for a relative angle with (cos, sin) `target`: a
/// von Mises spread over the K bins, concentration `kappa`, summing to 1.
pub fn bin_targets(target: [f32; 2], k: usize, kappa: f64, out: &mut [f32]) {
    let phi = f64::from(target[1]).atan2(f64::from(target[0]));
    let mut sum = 0.0;
    for (j, o) in out.iter_mut().enumerate().take(k) {
        let w = (kappa * ((phi - j as f64 * TAU / k as f64).cos() - 1.0)).exp();
        *o = w as f32;
        sum += w;
    }
    for o in out.iter_mut().take(k) {
        *o = (f64::from(*o) / sum) as f32;
    }
}

/// Wraps an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

/// Unwraps a sequence of angles so that consecutive values differ by at most π (SPEC §2).
/// The first value is kept as is.
pub fn unwrap_angles(angles: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(angles.len());
    for &a in angles {
        match out.last() {
            None => out.push(a),
            Some(&prev) => out.push(prev + wrap_angle(a - prev)),
        }
    }
    out
}

/// Decodes per-step (cos, sin) of θ(t) − θ0 into world θ, unwrapped (SPEC §2).
///
/// The first value is θ0 exactly (a plan must start there, SPEC §6); each later value
/// differs from the previous one by the smallest rotation between the two predictions.
/// A (0, 0) output decodes as Δ = 0.
pub fn decode_angles(outputs: &[[f32; 2]], theta0: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(outputs.len());
    let mut prev_delta = 0.0f64;
    for (t, o) in outputs.iter().enumerate() {
        let delta = f64::from(o[1]).atan2(f64::from(o[0]));
        if t == 0 {
            out.push(theta0);
        } else {
            let step = wrap_angle(delta - prev_delta);
            let last = out.last().copied().unwrap_or(theta0);
            out.push(last + step);
        }
        prev_delta = if t == 0 { 0.0 } else { delta };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_profile_is_relative_to_theta0() {
        let bins = 32;
        let group = MASK_BINS / bins;
        let mut masks: StepMasks = [0; MASK_PLANES * MASK_WORDS];
        // Plane 1: the mask bins of world angle 1.0 + π/2 ± half a group.
        let centre = ((1.0 + PI / 2.0 + PI) / (TAU / MASK_BINS as f64)) as usize;
        for b in centre - group / 2..centre + group / 2 {
            masks[MASK_WORDS + b / 64] |= 1 << (b % 64);
        }
        let mut out = vec![0f32; MASK_PLANES * bins];
        orientation_profile(&masks, 1.0, bins, &mut out);
        assert!(out[..bins].iter().all(|&v| v == 0.0));
        assert!(out[2 * bins..].iter().all(|&v| v == 0.0));
        let plane1 = &out[bins..2 * bins];
        assert!(plane1[bins / 4] >= 0.75, "{plane1:?}");
        assert!((plane1.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        // The same masks seen from θ0 + 2π, and from θ0 − π/2 (shifted by a quarter turn).
        let mut again = vec![0f32; MASK_PLANES * bins];
        orientation_profile(&masks, 1.0 + TAU, bins, &mut again);
        assert_eq!(out, again);
        orientation_profile(&masks, 1.0 + PI / 2.0, bins, &mut again);
        assert!(again[bins] >= 0.75, "{again:?}");
    }

    #[test]
    fn binned_outputs_decode_to_their_best_bin_and_targets_peak_at_the_label() {
        let k = 64;
        let mut t = vec![0f32; k];
        let angle = 1.0f64;
        bin_targets([angle.cos() as f32, angle.sin() as f32], k, 100.0, &mut t);
        assert!((t.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let best = t.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(j, _)| j).unwrap();
        assert_eq!(best, (angle / (TAU / k as f64)).round() as usize);
        // Scores = log of the targets: the decode lands near the label, within a bin.
        let scores: Vec<f32> = t.iter().map(|v| v.max(1e-30).ln()).collect();
        let [c, s] = decode_bins(&scores);
        assert!((f64::from(s).atan2(f64::from(c)) - angle).abs() < TAU / k as f64, "{c} {s}");
        // Two modes: one is picked, not their mean.
        let mut two = vec![-10f32; k];
        two[8] = 5.0;
        two[56] = 4.9;
        let [c, s] = decode_bins(&two);
        assert!((f64::from(s).atan2(f64::from(c)) - 8.0 * TAU / k as f64).abs() < 1e-3);
        assert_eq!(decode_bins(&[f32::NAN; 8]), [1.0, 0.0]);
    }

    #[test]
    fn wrap_is_half_open() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!(wrap_angle(0.1).abs() - 0.1 < 1e-12);
    }
}
