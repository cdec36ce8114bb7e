//! Criterion benchmarks of Tandem's hot paths live in `benches/`; run them with
//! `cargo bench -p tandem-benches`.
