//! Criterion benchmarks of Tandem's hot paths live in `benches/`; run them with
//! `cargo bench -p tandem-benches`. This library holds what they share.

#![warn(missing_docs)]

use tandem_core::map::Map;

/// The map a benchmark runs on: `TANDEM_BENCH_MAP` if set, else `default` (a path relative
/// to the workspace root, e.g. `../shared/maps/...`), else the built-in floor plan when that
/// file cannot be loaded. Says which on stderr.
pub fn bench_map(default: &str) -> Map {
    let path =
        std::env::var("TANDEM_BENCH_MAP").unwrap_or_else(|_| format!("{}/../{default}", env!("CARGO_MANIFEST_DIR")));
    match tandem_core::map::ros::load(std::path::Path::new(&path)) {
        Ok(map) => {
            eprintln!("benchmark map: {path}");
            map
        }
        Err(e) => {
            eprintln!("benchmark map: built-in floor plan ({e})");
            tandem_core::map::generate::default_map()
        }
    }
}
