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
//! - [`services`]: opening the planner's iceoryx2 services whoever created them first, and
//!   [`ServiceConflict`], the one refusal where their settings make that impossible.
//! - [`liveness`]: [`PlannerGone`], why the planner counts as gone, for clients and monitors
//!   alike.
//! - [`clock`]: [`MonoTime`], absolute `CLOCK_MONOTONIC` time shared by all processes on a
//!   machine.
//! - [`realtime`]: [`Scheduling`], `SCHED_FIFO` for the threads that must be on time under load.

#![warn(missing_docs)]

pub mod client;
pub mod clock;
pub mod liveness;
pub mod monitor;
pub mod realtime;
pub mod services;
pub mod wire;

pub use clock::MonoTime;
pub use wire::{
    BackupPlan, Deviation, DeviationEvent, DeviationRequest, ErrorReason, MAX_PATH_POINTS, PlanResponse, PlanStats,
    PlanStatus, Planner, RequestHeader, RequestId, WireError, WireType,
};
pub mod transport;

pub use client::{Client, ClientBuilder, ClientError};
pub use liveness::PlannerGone;
pub use monitor::{DeadlineMonitor, MonitorBuilder, MonitorError, PlanVerdict, StopReason};
pub use realtime::Scheduling;
pub use services::ServiceConflict;
pub use transport::{
    HeartbeatPublisher, IncomingRequest, ServerEndpoint, ServerEndpointBuilder, ServerError, ServiceNames,
    TransportError,
};
