//! Tandem client: what a robot's controller links to talk to the Tandem planner daemon over
//! iceoryx2 shared memory.
//!
//! - [`wire`]: the fixed-size payloads and the validated types they become.
//! - [`transport`]: service names and the server side, [`ServerEndpoint`], that the daemon uses
//!   (all iceoryx2 types live in this crate, so both sides always agree on them).
//! - [`client`]: [`Client`], blocking [`Client::plan`] and non-blocking
//!   [`Client::submit`]/[`Client::poll`].
//! - [`monitor`]: [`DeadlineMonitor`], the fail-safe that stops the robot when no valid plan
//!   arrives in time or the planner dies.
//! - [`clock`]: [`MonoTime`], absolute `CLOCK_MONOTONIC` time shared by all processes on a
//!   machine.

#![warn(missing_docs)]

pub mod client;
pub mod clock;
pub mod monitor;
pub mod wire;

pub use clock::MonoTime;
pub use wire::{
    BackupPlan, DeviationEvent, DeviationRequest, ErrorReason, PlanResponse, PlanStats, PlanStatus,
    Planner, PlannerPreference, RequestId, WireError,
};
pub mod transport;

pub use transport::{
    HeartbeatPublisher, IncomingRequest, ServerEndpoint, ServerEndpointBuilder, ServerError, ServiceNames,
    TransportError,
};
pub use client::{Client, ClientBuilder, ClientError, GoneReason};
pub use monitor::{DeadlineMonitor, MonitorBuilder, MonitorError, PlanVerdict, PlannerDown, StopReason};
