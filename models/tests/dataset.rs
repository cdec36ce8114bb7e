//! The dataset format: write → read round trip, and typed errors that name the file.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use std::collections::BTreeMap;
use tandem_models::dataset::{DatasetError, DatasetInfo, MANIFEST_FILE, SampleError, read_manifest};
use tandem_models::{InputConventions, ShardWriter, read_dataset};

fn info(side: usize) -> DatasetInfo {
    DatasetInfo {
        maps: vec!["generated:office-1".into()],
        counts: BTreeMap::from([("crops".to_string(), 2)]),
        seed: 42,
        footprint: serde_json::json!({"pivot_distance": 2.2}),
        label_planner: "rrt".into(),
        input_conventions: InputConventions { image_side_px: side, ..Default::default() },
        max_steps: 64,
        command: None,
    }
}

#[test]
fn write_read_round_trip_over_several_shards() {
    let dir = tempfile::tempdir().unwrap();
    let samples = common::synthetic_samples(23, 14, &[1, 3, 7, 64], 3);
    let mut w = ShardWriter::create(dir.path(), info(14), 10).unwrap();
    for s in &samples {
        w.push(s.clone()).unwrap();
    }
    let manifest = w.finish().unwrap();
    assert_eq!(manifest.shards.len(), 3);
    assert_eq!(manifest.num_samples, 23);
    let (m2, back) = read_dataset(dir.path()).unwrap();
    assert_eq!(m2, manifest);
    assert_eq!(back, samples);
    assert_eq!(read_manifest(dir.path()).unwrap().shards[2].file, "shard-00002.safetensors");
}

#[test]
fn step_masks_round_trip_and_all_or_none_per_shard() {
    let dir = tempfile::tempdir().unwrap();
    let mut samples = common::synthetic_mask_samples(13, 14, &[1, 3, 7], 5);
    samples[4].step_masks[0][7] = 0x0123_4567_89ab_cdef; // every word's bytes matter
    let mut w = ShardWriter::create(dir.path(), info(14), 5).unwrap();
    for s in &samples {
        w.push(s.clone()).unwrap();
    }
    w.finish().unwrap();
    let (_, back) = read_dataset(dir.path()).unwrap();
    assert_eq!(back, samples);
    // One mask per vertex, or none.
    let mut short = samples.iter().find(|s| s.path.len() > 1).unwrap().clone();
    short.step_masks.pop();
    let dir2 = tempfile::tempdir().unwrap();
    let mut w = ShardWriter::create(dir2.path(), info(14), 5).unwrap();
    let err = w.push(short).unwrap_err();
    assert!(matches!(err, DatasetError::Sample { source: SampleError::MaskCount { .. }, .. }), "{err}");
    // A shard mixing samples with and without masks is refused when written.
    let bare = common::synthetic_samples(1, 14, &[3], 3).remove(0);
    w.push(samples[0].clone()).unwrap();
    w.push(bare).unwrap();
    let err = w.finish().unwrap_err();
    assert!(matches!(err, DatasetError::Tensor { name: "step_masks", .. }), "{err}");
}

#[test]
fn invalid_sample_is_refused_on_write() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = ShardWriter::create(dir.path(), info(14), 10).unwrap();
    let mut s = common::synthetic_samples(1, 14, &[3], 3).remove(0);
    s.labels.pop();
    let err = w.push(s).unwrap_err();
    assert!(matches!(err, DatasetError::Sample { source: SampleError::LabelCount { .. }, .. }), "{err}");
}

#[test]
fn corrupt_shard_and_bad_manifest_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = ShardWriter::create(dir.path(), info(14), 10).unwrap();
    for s in common::synthetic_samples(5, 14, &[3], 3) {
        w.push(s).unwrap();
    }
    w.finish().unwrap();
    let shard = dir.path().join("shard-00000.safetensors");
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() - 3]).unwrap();
    let err = read_dataset(dir.path()).unwrap_err();
    assert!(matches!(&err, DatasetError::Corrupt { path, .. } if path == &shard), "{err}");
    assert!(err.to_string().contains("shard-00000.safetensors"));
    std::fs::write(dir.path().join(MANIFEST_FILE), "{").unwrap();
    let err = read_dataset(dir.path()).unwrap_err();
    assert!(matches!(err, DatasetError::Manifest { .. }), "{err}");
    assert!(err.to_string().contains(MANIFEST_FILE));
}

/// Shards written by separate runs (`write_shard` with their own numbers) read together
/// exactly like one run; datasets that do not belong together are refused.
#[test]
fn numbered_shards_from_several_writers_read_as_one_dataset() {
    let root = tempfile::tempdir().unwrap();
    let samples: Vec<_> = common::synthetic_samples(12, 14, &[2, 5], 4)
        .into_iter()
        .enumerate()
        .map(|(i, s)| s.with_map_index((i % 3) as u32))
        .collect();
    let blocks: Vec<Vec<_>> = samples.chunks(4).map(<[_]>::to_vec).collect();
    let write = |name: &str, which: &[usize], info: DatasetInfo| {
        let dir = root.path().join(name);
        let mut w = ShardWriter::create(&dir, info, usize::MAX).unwrap();
        for &k in which {
            w.write_shard(k, blocks[k].clone()).unwrap();
        }
        w.finish().unwrap();
        dir
    };
    let full = write("full", &[0, 1, 2], info(14));
    let even = write("even", &[0, 2], info(14));
    let odd = write("odd", &[1], info(14));
    let (_, one) = read_dataset(&full).unwrap();
    assert_eq!(one, samples, "map indices survive the round trip");
    let (_, parts) = tandem_models::read_datasets(&[odd.clone(), even.clone()]).unwrap();
    assert_eq!(parts, one);
    let twice = tandem_models::read_datasets(&[even.clone(), even]);
    assert!(matches!(twice, Err(DatasetError::Mismatch { .. })));
    let mut other = info(14);
    other.maps = vec!["elsewhere".into()];
    let foreign = write("foreign", &[1], other);
    let err = tandem_models::read_datasets(&[full, foreign]).unwrap_err();
    assert!(err.to_string().contains("maps differ"), "{err}");
}
