//! Collision checking: a fast check of single configurations and of continuous motions.
//!
//! The reference checker that tests compare against lives in the `tandem-tests` crate and
//! shares no code with this one.

mod checker;
mod distance;
mod motion;

pub(crate) use checker::Fnv;
pub use checker::{CheckerError, CheckerOptions, CollisionChecker};
pub use distance::squared_distance_transform;
pub use motion::{MotionChecker, State};
