//! Tandem's planning core: maps, the human–table–robot footprint, collision checking,
//! deviation events and the planners, as plain library code (no transport, no runtime).
//!
//! ```no_run
//! use tandem::{collision::*, deviation::Deviation, map, planner, system::SystemParams};
//! let map = map::generate::default_map();
//! let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default())?;
//! let deviation = Deviation::from_pairs(0.0, &[[10.0, 20.0], [14.0, 20.0]])?;
//! let result = planner::plan(&checker, &deviation, &planner::PlanningSettings::default());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod cases;
pub mod collision;
pub mod daemon;
pub mod dataset;
pub mod deviation;
pub mod eval;
pub mod guidance;
pub mod map;
pub mod plan;
pub mod planner;
pub mod plot;
pub mod record;
pub mod render;
pub mod system;
