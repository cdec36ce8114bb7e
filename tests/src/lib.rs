//! Independent checks of Tandem's output.
//!
//! [`reference`](mod@reference) is a slow, obviously correct implementation of SPEC §4 and §6 that shares no
//! code with the planner's fast collision path: it reads cell states from the map and does
//! its own geometry, in the most literal way.

#![warn(missing_docs)]

pub mod reference;

use std::path::PathBuf;

/// Every map YAML under `../shared/maps`, or `None` (with the reason printed) when that
/// folder is absent — a user's machine; CI has it.
pub fn shared_maps() -> Option<Vec<PathBuf>> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/maps");
    let Ok(buildings) = std::fs::read_dir(&dir) else {
        eprintln!("skipping: {} is absent (it is present in CI)", dir.display());
        return None;
    };
    let mut maps: Vec<PathBuf> = buildings
        .flatten()
        .filter_map(|b| std::fs::read_dir(b.path()).ok())
        .flat_map(|files| files.flatten().map(|f| f.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    maps.sort();
    Some(maps)
}

/// The `tandem` binary of this build. `cargo test` of the workspace builds it (for the
/// service's own CLI tests) before any test runs; run alone (`-p tandem-tests`), this builds
/// it when it is missing — and uses an existing one as it is, so rebuild after editing the
/// service. (Building it from here on every run would resolve features for `-p tandem` only
/// and rebuild half the dependency tree.)
#[allow(clippy::expect_used)] // test infrastructure: without the binary there is no test
pub fn tandem_binary() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            // target/<profile>/deps/<test binary> → target/<profile>/tandem
            let exe = std::env::current_exe().expect("test binary path");
            let profile_dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>");
            let binary = profile_dir.join("tandem");
            if !binary.exists() {
                let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
                let mut build = std::process::Command::new(cargo);
                build.args(["build", "-q", "-p", "tandem", "--bin", "tandem"]);
                if profile_dir.ends_with("release") {
                    build.arg("--release");
                }
                let status = build.status().expect("cargo runs");
                assert!(status.success(), "building the tandem binary failed");
            }
            binary
        })
        .clone()
}

/// A service name no other test (or test run) uses.
pub fn unique_service(test: &str) -> String {
    static COUNTER: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    format!("test-{test}-{}-{n}-{nanos}", std::process::id())
}
