//! The vocabulary that Tandem's planning core, its service and every client share, defined
//! once so that the wire accepts exactly what the planners accept:
//!
//! - [`deviation`]: [`Deviation`], a deviation event (SPEC §5) validated once, and
//!   [`MAX_PATH_POINTS`];
//! - [`vocabulary`]: [`PlanStatus`], [`ErrorReason`] and [`Planner`], with the byte codes they
//!   travel as and the names plan JSON uses (SPEC §10);
//! - [`stats`]: the one definition of a quantile that every table and summary uses.
//!
//! It depends on nothing heavier than nalgebra, so that the client a robot links stays light.

#![warn(missing_docs)]

pub mod deviation;
pub mod stats;
pub mod vocabulary;

pub use deviation::{Deviation, HumanPath, InputError, MAX_COORDINATE, MAX_PATH_POINTS, MAX_THETA0, MIN_PATH_LENGTH};
pub use vocabulary::{ErrorReason, PlanStatus, Planner, UnknownCode, UnknownName};
