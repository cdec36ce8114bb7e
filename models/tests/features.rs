//! Input encoding: the egocentric frame, the image layout, and angle encode/decode/unwrap.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use std::f64::consts::PI;
use tandem_models::InputConventions;
use tandem_models::features::{decode_angles, egocentric_image, encode_angles, encode_path, unwrap_angles, wrap_angle};

#[test]
fn image_is_egocentric_ahead_right_left_top() {
    let conv = InputConventions::default();
    let side = conv.image_side_px;
    // θ0 = π/2: "ahead" is world +y, "left" is world −x.
    let origin = [100.0, 50.0];
    let ahead = |_x: f64, y: f64| if y > origin[1] + 0.01 { 1.0 } else { 0.0 };
    let img = egocentric_image(&ahead, origin, PI / 2.0, &conv);
    for r in 0..side {
        for c in 0..side {
            let want = if c >= side / 2 { 1.0 } else { 0.0 };
            assert!((img[r * side + c] - want).abs() < 1e-6, "ahead: pixel ({r}, {c}) = {}", img[r * side + c]);
        }
    }
    let left = |x: f64, _y: f64| if x < origin[0] - 0.01 { 1.0 } else { 0.0 };
    let img = egocentric_image(&left, origin, PI / 2.0, &conv);
    for r in 0..side {
        let want = if r < side / 2 { 1.0 } else { 0.0 };
        assert!((img[r * side] - want).abs() < 1e-6, "left: row {r}");
    }
    // Unknown (NaN) blocks; thin walls show as a partial pixel.
    let nan = |_x: f64, _y: f64| f32::NAN;
    assert!(egocentric_image(&nan, origin, 0.0, &conv).iter().all(|&v| v == 1.0));
    let wall = |x: f64, _y: f64| if (x - 105.6).abs() < 0.1 { 1.0 } else { 0.0 };
    let img = egocentric_image(&wall, origin, 0.0, &conv);
    assert!(img.iter().any(|&v| v > 0.0 && v < 1.0), "a 0.2 m wall shows");
}

#[test]
fn path_is_rotated_and_scaled() {
    let conv = InputConventions::default();
    let th = 0.9f64;
    let p0 = [3.0, -4.0];
    let path = [p0, [p0[0] + 5.0 * th.cos(), p0[1] + 5.0 * th.sin()], [p0[0] - 5.0 * th.sin(), p0[1] + 5.0 * th.cos()]];
    let enc = encode_path(&path, th, &conv);
    let want = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
    for (e, w) in enc.iter().zip(want) {
        assert!((e[0] - w[0]).abs() < 1e-6 && (e[1] - w[1]).abs() < 1e-6, "{e:?} vs {w:?}");
    }
}

#[test]
fn encode_decode_round_trip_keeps_unwrapped_angles() {
    // A plan that turns past ±π in world terms and more than π relative to θ0.
    let theta0 = 3.0;
    let thetas: Vec<f64> = (0..12).map(|i| theta0 + 0.45 * i as f64).collect();
    let enc = encode_angles(&thetas, theta0);
    let dec = decode_angles(&enc, theta0);
    assert_eq!(dec[0], theta0);
    for (d, t) in dec.iter().zip(&thetas) {
        assert!((d - t).abs() < 1e-5, "{d} vs {t}");
    }
    // Turning the other way, from a negative θ0.
    let thetas: Vec<f64> = (0..10).map(|i| -2.9 - 0.7 * i as f64).collect();
    let dec = decode_angles(&encode_angles(&thetas, -2.9), -2.9);
    for (d, t) in dec.iter().zip(&thetas) {
        assert!((d - t).abs() < 1e-5, "{d} vs {t}");
    }
}

#[test]
fn unwrap_removes_jumps() {
    let wrapped: Vec<f64> = (0..20).map(|i| wrap_angle(2.5 + 0.4 * i as f64)).collect();
    let un = unwrap_angles(&wrapped);
    for (i, u) in un.iter().enumerate() {
        assert!((u - (2.5 + 0.4 * i as f64)).abs() < 1e-9);
    }
    for w in un.windows(2) {
        assert!((w[1] - w[0]).abs() <= PI);
    }
}
