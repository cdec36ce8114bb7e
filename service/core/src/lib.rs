//! Tandem's planning core: maps, the human–table–robot footprint, collision checking and the
//! planners, as plain library code — no transport, no network, no CLI — so that the reference
//! checker, the benches and anyone who embeds the planner link only this.
//!
//! ```no_run
//! use tandem_core::collision::{CheckerOptions, CollisionChecker};
//! use tandem_core::deviation::Deviation;
//! use tandem_core::planner::{Rrt, Search};
//! use tandem_core::{map, system::SystemParams};
//! let map = map::generate::default_map();
//! let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default())?;
//! let deviation = Deviation::from_pairs(0.0, &[[10.0, 20.0], [14.0, 20.0]])?;
//! let mut rrt = Rrt::new(&checker, Default::default());
//! let result = rrt.solve(&deviation, &Search::within(std::time::Duration::from_millis(10)));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod cases;
pub mod collision;
pub mod map;
pub mod plan;
pub mod planner;
pub mod prepared;
pub mod record;
pub mod system;

pub use tandem_types::{ErrorReason, PlanStatus, Planner};
pub use tandem_types::{deviation, stats, vocabulary};
