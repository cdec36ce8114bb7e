//! Fuzzing the ROS map loader: YAML fields mutated one at a time and random YAML text, beside
//! PGM/PNG images with corrupted headers, truncated or random bytes. Every input loads or is
//! refused with a [`MapError`]; none panics.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use proptest::prelude::*;
use std::path::Path;
use tandem_core::map::ros::{self, MapError};

const GOOD_YAML: &str = "image: map.pgm\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

/// A small valid 8-bit PGM.
fn pgm(width: usize, height: usize) -> Vec<u8> {
    let mut bytes = format!("P5\n{width} {height}\n255\n").into_bytes();
    bytes.extend((0..width * height).map(|i| if i % 7 == 0 { 0 } else { 254 }));
    bytes
}

fn png(width: u32, height: u32) -> Vec<u8> {
    let img = image::GrayImage::from_fn(width, height, |x, y| image::Luma([if (x + y) % 5 == 0 { 0 } else { 254 }]));
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).unwrap();
    bytes
}

/// Writes the pair and loads it; a panic fails the test, any `MapError` is a typed answer.
fn load(yaml: &str, image_name: &str, image: &[u8]) -> Result<tandem_core::map::Map, MapError> {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join(image_name), image).unwrap();
    let yaml_path = dir.path().join("map.yaml");
    std::fs::write(&yaml_path, yaml).unwrap();
    let result = ros::load(&yaml_path);
    if let Ok(map) = &result {
        assert!(map.width() > 0 && map.height() > 0);
    }
    result
}

/// YAML values to put in a field: wrong types, non-finite and huge numbers, odd strings.
fn yaml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("null".to_owned()),
        Just(".nan".to_owned()),
        Just(".inf".to_owned()),
        Just("-.inf".to_owned()),
        Just("1e308".to_owned()),
        Just("-1e308".to_owned()),
        Just("5e-324".to_owned()),
        Just("-0.0".to_owned()),
        Just("0".to_owned()),
        Just("[]".to_owned()),
        Just("[1, 2]".to_owned()),
        Just("[.nan, 0, 0]".to_owned()),
        Just("[1e308, 1e308, 0]".to_owned()),
        Just("{a: 1}".to_owned()),
        Just("\"\"".to_owned()),
        Just("/dev/null".to_owned()),
        Just("../../etc/passwd".to_owned()),
        Just("true".to_owned()),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:e}")),
        "[ -~]{0,12}".prop_map(|s| format!("{s:?}")),
    ]
}

const FIELDS: [&str; 7] = ["image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"];

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// One field replaced (or dropped), the image valid.
    #[test]
    fn a_mutated_yaml_field_loads_or_is_refused(field in 0..FIELDS.len(), value in yaml_value(), drop in any::<bool>()) {
        let name = FIELDS[field];
        let mut lines: Vec<String> =
            GOOD_YAML.lines().filter(|l| !l.starts_with(&format!("{name}:"))).map(str::to_owned).collect();
        if !drop {
            lines.push(format!("{name}: {value}"));
        }
        let _ = load(&lines.join("\n"), "map.pgm", &pgm(8, 6));
    }

    /// Arbitrary text as the YAML.
    #[test]
    fn random_yaml_text_is_refused_cleanly(text in "\\PC{0,200}") {
        let _ = ros::parse_metadata(Path::new("fuzz.yaml"), &text);
        let _ = load(&text, "map.pgm", &pgm(4, 4));
    }

    /// A PGM whose header says anything: sizes 0 to huge, maxval 0 to 65535, then some bytes.
    #[test]
    fn a_pgm_with_any_header_loads_or_is_refused(
        magic in prop_oneof![Just("P5"), Just("P2"), Just("P6"), Just("P1"), Just("P4"), Just("PX")],
        width in prop_oneof![0u64..16, Just(u32::MAX as u64), Just(1 << 20), any::<u64>()],
        height in prop_oneof![0u64..16, Just(u32::MAX as u64), Just(1 << 20), any::<u64>()],
        maxval in prop_oneof![Just(255u32), Just(0), Just(1), Just(65535), Just(65536), any::<u32>()],
        body in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut bytes = format!("{magic}\n{width} {height}\n{maxval}\n").into_bytes();
        bytes.extend(body);
        let _ = load(GOOD_YAML, "map.pgm", &bytes);
    }

    /// A valid PGM or PNG with bytes flipped, cut or inserted, named .pgm or .png.
    #[test]
    fn a_corrupted_image_loads_or_is_refused(
        as_png in any::<bool>(),
        named_png in any::<bool>(),
        edits in proptest::collection::vec((any::<usize>(), any::<u8>(), 0u8..3), 1..8),
        cut in proptest::option::of(any::<usize>()),
    ) {
        let mut bytes = if as_png { png(9, 7) } else { pgm(9, 7) };
        for (at, byte, op) in edits {
            let i = at % bytes.len().max(1);
            match op {
                0 => if let Some(b) = bytes.get_mut(i) { *b = byte },
                1 => bytes.insert(i, byte),
                _ => { if i < bytes.len() { bytes.remove(i); } }
            }
        }
        if let Some(cut) = cut {
            bytes.truncate(cut % (bytes.len() + 1));
        }
        let name = if named_png { "map.png" } else { "map.pgm" };
        let _ = load(&GOOD_YAML.replace("map.pgm", name), name, &bytes);
    }

    /// Random bytes as the image.
    #[test]
    fn random_bytes_as_an_image_are_refused(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = load(GOOD_YAML, "map.pgm", &bytes);
    }
}

#[test]
fn the_unmutated_pair_loads() {
    let map = load(GOOD_YAML, "map.pgm", &pgm(8, 6)).unwrap();
    assert_eq!((map.width(), map.height()), (8, 6));
    let map = load(&GOOD_YAML.replace("map.pgm", "map.png"), "map.png", &png(5, 3)).unwrap();
    assert_eq!((map.width(), map.height()), (5, 3));
}
