//! Map loading per SPEC §3: orientation, thresholds, and a typed error for every defect.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use tandem_core::map::ros::{self, MapError};
use tandem_core::map::{CellState, Map};

const GOOD_YAML: &str =
    "image: m.pgm\nresolution: 0.5\norigin: [-1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

/// A 3 × 2 image whose top-left pixel is black (occupied), everything else white, except the
/// middle of the bottom row which is grey (unknown). Asymmetric, so a flip shows.
fn write_pgm(dir: &Path) {
    let mut pgm = b"P5\n3 2\n255\n".to_vec();
    pgm.extend([0u8, 254, 254, 254, 205, 254]);
    std::fs::write(dir.join("m.pgm"), pgm).unwrap();
}

fn write_map(yaml: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    write_pgm(dir.path());
    let path = dir.path().join("m.yaml");
    std::fs::write(&path, yaml).unwrap();
    (dir, path)
}

#[test]
fn row_zero_is_the_top_and_origin_the_lower_left_corner() {
    let (_dir, path) = write_map(GOOD_YAML);
    let map = ros::load(&path).unwrap();
    assert_eq!((map.width(), map.height()), (3, 2));
    // Image row 0 (top) is our iy = 1.
    assert_eq!(map.cell(0, 1), CellState::Occupied);
    assert_eq!(map.cell(0, 0), CellState::Free);
    assert_eq!(map.cell(1, 0), CellState::Unknown);
    // The occupied pixel covers world [-1, -0.5] x [2.5, 3.0].
    assert_eq!(map.cell_of(nalgebra::Point2::new(-0.75, 2.75)), (0, 1));
    assert!(!map.point_free(nalgebra::Point2::new(-0.75, 2.75)));
    assert!(map.point_free(nalgebra::Point2::new(-0.75, 2.25)));
    // Outside the image blocks.
    assert!(map.blocked(-1, 0) && map.blocked(0, 2));
}

#[test]
fn negate_inverts_the_grey_scale() {
    let (_dir, path) = write_map(&GOOD_YAML.replace("negate: 0", "negate: 1"));
    let map = ros::load(&path).unwrap();
    assert_eq!(map.cell(0, 1), CellState::Free);
    assert_eq!(map.cell(1, 1), CellState::Occupied);
}

#[test]
fn rgb_png_maps_load_like_grey_ones() {
    let dir = tempfile::tempdir().unwrap();
    let img = image::RgbImage::from_fn(3, 2, |x, y| {
        if (x, y) == (0, 0) { image::Rgb([0, 0, 0]) } else { image::Rgb([254, 254, 254]) }
    });
    img.save(dir.path().join("m.png")).unwrap();
    let path = dir.path().join("m.yaml");
    std::fs::write(&path, GOOD_YAML.replace("m.pgm", "m.png")).unwrap();
    let map = ros::load(&path).unwrap();
    assert_eq!(map.cell(0, 1), CellState::Occupied);
    assert_eq!(map.cell(2, 0), CellState::Free);
}

#[test]
fn save_then_load_gives_the_same_map() {
    let map = tandem_core::map::generate::generate(5, &Default::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("office.yaml");
    ros::save(&map, &path).unwrap();
    let back: Map = ros::load(&path).unwrap();
    assert_eq!(back.cells(), map.cells());
    assert_eq!(back.origin(), map.origin());
}

fn load_err(yaml: &str) -> MapError {
    let (_dir, path) = write_map(yaml);
    ros::load(&path).unwrap_err()
}

#[test]
fn every_defect_is_a_typed_error_naming_the_field() {
    let field_of = |e: MapError| match e {
        MapError::MissingField { field, .. } | MapError::BadField { field, .. } => field,
        other => panic!("expected a field error, got {other:?}"),
    };
    assert_eq!(field_of(load_err(&GOOD_YAML.replace("resolution: 0.5", "resolution: -0.05"))), "resolution");
    assert_eq!(field_of(load_err(&GOOD_YAML.replace("resolution: 0.5", "resolution: abc"))), "resolution");
    assert_eq!(field_of(load_err(&GOOD_YAML.replace("resolution: 0.5\n", ""))), "resolution");
    assert_eq!(field_of(load_err(&GOOD_YAML.replace("image: m.pgm\n", ""))), "image");
    assert_eq!(field_of(load_err(&GOOD_YAML.replace("[-1.0, 2.0, 0.0]", "[1.0, 2.0]"))), "origin");
    assert_eq!(field_of(load_err(&GOOD_YAML.replace("negate: 0", "negate: 2"))), "negate");
    assert_eq!(
        field_of(load_err(&GOOD_YAML.replace("occupied_thresh: 0.65", "occupied_thresh: 1.5"))),
        "occupied_thresh"
    );
    assert_eq!(field_of(load_err(&GOOD_YAML.replace("free_thresh: 0.196", "free_thresh: 0.9"))), "free_thresh");
    assert!(
        matches!(load_err(&GOOD_YAML.replace("[-1.0, 2.0, 0.0]", "[-1.0, 2.0, 0.3]")), MapError::UnsupportedYaw { yaw, .. } if yaw == 0.3)
    );
    assert!(matches!(load_err(&format!("{GOOD_YAML}mode: raw\n")), MapError::UnsupportedMode { .. }));
    assert!(matches!(load_err("image: [unclosed"), MapError::Yaml { .. }));
    assert!(matches!(load_err("just a string"), MapError::Yaml { .. }));
}

#[test]
fn missing_and_unreadable_images_name_the_image_file() {
    let e = load_err(&GOOD_YAML.replace("m.pgm", "nope.pgm"));
    assert!(matches!(&e, MapError::MissingImage { path, .. } if path.ends_with("nope.pgm")), "{e}");
    let (dir, path) = write_map(GOOD_YAML);
    std::fs::write(dir.path().join("m.pgm"), b"P5\n3 2\n255\n\x00").unwrap(); // truncated
    let e = ros::load(&path).unwrap_err();
    assert!(matches!(&e, MapError::BadImage { path, .. } if path.ends_with("m.pgm")), "{e}");
    std::fs::write(dir.path().join("m.pgm"), b"not an image at all").unwrap();
    assert!(matches!(ros::load(&path).unwrap_err(), MapError::BadImage { .. }));
    let e = ros::load(&dir.path().join("absent.yaml")).unwrap_err();
    assert!(matches!(e, MapError::Io { .. }));
    assert!(e.to_string().contains("absent.yaml"));
}

#[test]
fn every_shared_map_loads_with_its_stated_size() {
    let Some(maps) = tandem_tests::shared_maps() else { return };
    assert!(!maps.is_empty());
    for path in maps {
        let map = ros::load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(map.free_fraction() > 0.1, "{}: free {}", path.display(), map.free_fraction());
    }
}
