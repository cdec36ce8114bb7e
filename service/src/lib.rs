//! The Tandem service: what runs around the planning core (`tandem-core`) — the planner
//! daemon behind `tandem serve`, GuidanceNet's seam to the planner, the training data, the
//! paper's evaluation and its figures, and plan pictures. The `tandem` binary is built on it.

#![warn(missing_docs)]

pub mod cspace;
pub mod daemon;
pub mod dataset;
pub mod eval;
pub mod fuzz;
pub mod guidance;
pub mod log_budget;
pub mod plot;
pub mod render;
pub mod soak;
