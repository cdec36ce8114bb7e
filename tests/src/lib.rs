//! Independent checks of Tandem's output.
//!
//! [`reference`] is a slow, obviously correct implementation of SPEC §4 and §6 that shares no
//! code with the planner's fast collision path: it reads cell states from the map and does
//! its own geometry, in the most literal way.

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

/// Bottom-up indices of the map's free cells.
pub fn free_cells(map: &tandem::map::Map) -> Vec<(i64, i64)> {
    (0..map.height() as i64)
        .flat_map(|iy| (0..map.width() as i64).map(move |ix| (ix, iy)))
        .filter(|&(ix, iy)| !map.blocked(ix, iy))
        .collect()
}
