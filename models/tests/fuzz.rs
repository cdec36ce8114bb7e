//! Fuzzing the model loader: `model.json` with one field mutated at a time or bytes flipped,
//! and `model.safetensors` with its header length, header JSON or data corrupted. Every input
//! loads or gives a typed [`ModelError`]; none panics or allocates without bound.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use proptest::prelude::*;
use std::path::Path;
use std::sync::OnceLock;
use tandem_models::GuidanceModel;
use tandem_models::params::init_params;

/// A small valid model's `model.json` and `model.safetensors`.
fn files() -> &'static (Vec<u8>, Vec<u8>) {
    static FILES: OnceLock<(Vec<u8>, Vec<u8>)> = OnceLock::new();
    FILES.get_or_init(|| {
        let cfg = common::small_config();
        let dir = tempfile::tempdir().unwrap();
        tandem_models::TrainedModel { card: common::card_for(&cfg), weights: init_params(&cfg, 3), history: vec![] }
            .save(dir.path())
            .unwrap();
        let read = |f: &str| std::fs::read(dir.path().join(f)).unwrap();
        (read(tandem_models::model_dir::CARD_FILE), read(tandem_models::model_dir::WEIGHTS_FILE))
    })
}

fn load(card: &[u8], weights: &[u8]) {
    // Ok or a typed error: both are fine, a panic fails the test.
    let _ = GuidanceModel::from_bytes(card, weights, Path::new("fuzz"));
}

/// JSON values to put in a field.
fn json_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::json;
    prop_oneof![
        Just(json!(null)),
        Just(json!(0)),
        Just(json!(1)),
        Just(json!(-1)),
        Just(json!(u64::MAX)),
        Just(json!(usize::MAX / 2)),
        Just(json!(1u64 << 32)),
        Just(json!(1e300)),
        Just(json!(-0.0)),
        Just(json!("")),
        Just(json!([])),
        Just(json!({})),
        (0u64..100_000).prop_map(|v| json!(v)),
        any::<i64>().prop_map(|v| json!(v)),
        any::<f64>().prop_map(|v| json!(v)),
        "[a-z_]{0,10}".prop_map(|s| json!(s)),
    ]
}

/// Every leaf of the card, as a JSON pointer.
fn leaves(v: &serde_json::Value, at: String, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) => m.iter().for_each(|(k, v)| leaves(v, format!("{at}/{k}"), out)),
        serde_json::Value::Array(a) => a.iter().enumerate().for_each(|(i, v)| leaves(v, format!("{at}/{i}"), out)),
        _ => out.push(at),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// One field of `model.json` set to another value (or removed), the weights valid.
    #[test]
    fn a_mutated_card_field_loads_or_is_refused(which in any::<prop::sample::Index>(), value in json_value(), remove in any::<bool>()) {
        let (card, weights) = files();
        let mut doc: serde_json::Value = serde_json::from_slice(card).unwrap();
        let mut all = Vec::new();
        leaves(&doc, String::new(), &mut all);
        let pointer = which.get(&all).clone();
        if remove {
            let (parent, key) = pointer.rsplit_once('/').unwrap();
            if let Some(serde_json::Value::Object(m)) = doc.pointer_mut(parent) {
                m.remove(key);
            }
        } else if let Some(slot) = doc.pointer_mut(&pointer) {
            *slot = value;
        }
        load(&serde_json::to_vec(&doc).unwrap(), weights);
    }

    /// Bytes of `model.json` flipped or cut.
    #[test]
    fn corrupted_card_bytes_are_refused(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6), cut in any::<usize>()) {
        let (card, weights) = files();
        let mut bytes = card.clone();
        for (at, b) in edits {
            let i = at % bytes.len();
            bytes[i] = b;
        }
        bytes.truncate(cut % (bytes.len() + 1));
        load(&bytes, weights);
    }

    /// The safetensors header length set to anything, then the rest as it was.
    #[test]
    fn any_header_length_is_refused_or_loads(len in prop_oneof![any::<u64>(), 0u64..4096, Just(u64::MAX)]) {
        let (card, weights) = files();
        let mut bytes = weights.clone();
        bytes[..8].copy_from_slice(&len.to_le_bytes());
        load(card, &bytes);
    }

    /// Bytes flipped in the safetensors header JSON (names, dtypes, shapes, offsets) or
    /// anywhere in the file, and cuts.
    #[test]
    fn corrupted_weights_are_refused_or_load(
        in_header in any::<bool>(),
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        cut in proptest::option::of(any::<usize>()),
    ) {
        let (card, weights) = files();
        let mut bytes = weights.clone();
        let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        for (at, b) in edits {
            let i = if in_header { 8 + at % (header_end - 8) } else { at % bytes.len() };
            bytes[i] = b;
        }
        if let Some(cut) = cut {
            bytes.truncate(cut % (bytes.len() + 1));
        }
        load(card, &bytes);
    }

    /// Numbers in the header JSON (shapes and offsets) replaced by others.
    #[test]
    fn header_numbers_replaced_are_refused_or_load(which in any::<prop::sample::Index>(), value in prop_oneof![any::<u64>(), 0u64..100, Just(u64::MAX)]) {
        let (card, weights) = files();
        let header_len = u64::from_le_bytes(weights[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&weights[8..8 + header_len]).unwrap();
        let numbers: Vec<(usize, usize)> = {
            let b = header.as_bytes();
            let mut spans = Vec::new();
            let mut i = 0;
            while i < b.len() {
                if b[i].is_ascii_digit() {
                    let start = i;
                    while i < b.len() && b[i].is_ascii_digit() { i += 1; }
                    spans.push((start, i));
                } else { i += 1; }
            }
            spans
        };
        let (a, b) = *which.get(&numbers);
        let new_header = format!("{}{value}{}", &header[..a], &header[b..]);
        let mut bytes = (new_header.len() as u64).to_le_bytes().to_vec();
        bytes.extend_from_slice(new_header.as_bytes());
        bytes.extend_from_slice(&weights[8 + header_len..]);
        load(card, &bytes);
    }
}

#[test]
fn the_unmutated_model_loads() {
    let (card, weights) = files();
    GuidanceModel::from_bytes(card, weights, Path::new("fuzz")).unwrap();
}
