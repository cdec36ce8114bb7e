//! What travels through shared memory, and the rich types it is validated into.
//!
//! The payloads are fixed-size `#[repr(C)]` structs with an explicit length beside every array
//! (`[point; MAX] + len`), so they can live in iceoryx2's shared memory without pointers. They
//! are plain data that a peer fully controls: nothing in them is trusted until it has gone
//! through one of the conversions here, which check it **once** and produce the rich types
//! ([`DeviationEvent`], [`BackupPlan`]) that the rest of the code works with:
//!
//! | direction | raw | rich | check |
//! |---|---|---|---|
//! | client → server | [`DeviationRequest`] | [`DeviationEvent`] | [`DeviationEvent::try_from`] |
//! | client → server | [`RequestHeader`] (iceoryx2 user header) | — | none needed: only routes the wake-up |
//! | server → client | [`PlanResponse`] | [`BackupPlan`] | [`BackupPlan::try_from`] |
//!
//! The type names given to iceoryx2 (`#[type_name]`) carry a version: a client and a server
//! built from different layouts refuse to connect instead of misreading each other.
//!
//! Codes on the wire start at 1; 0 always means "unset", so a zeroed payload never passes for
//! a valid one.

use core::fmt;
use core::time::Duration;

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::clock::{MonoTime, duration_nanos};
pub use tandem_types::{Deviation, ErrorReason, InputError, MAX_PATH_POINTS, PlanStatus, Planner, UnknownCode};
/// Most waypoints of a plan that a response carries.
pub const MAX_WAYPOINTS: usize = 256;

/// A request's id, chosen by the client, unique per client for its lifetime.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct RequestId(pub u64);

impl fmt::Display for RequestId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// Why a payload could not be turned into a rich type (or a rich type into a payload).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// The human path has no point; it must start with the human's current position p_h(0).
    #[error("human path is empty: a deviation needs at least its start point p_h(0)")]
    EmptyPath,
    /// The human path has one point: a deviation needs its start and at least one more.
    #[error("human path has {len} point; a deviation needs its start p_h(0) and at least one more")]
    TooFewPoints {
        /// Points given.
        len: usize,
    },
    /// The human path is shorter than [`tandem_types::MIN_PATH_LENGTH`].
    #[error("human path is {0} m long, shorter than the {min} m a deviation needs", min = tandem_types::MIN_PATH_LENGTH)]
    ZeroLength(f64),
    /// A number is finite but out of the range a deviation may have.
    #[error("`{field}` = {value} is out of range (|value| ≤ {limit})")]
    OutOfRange {
        /// Which value.
        field: String,
        /// What it was.
        value: f64,
        /// The bound on its magnitude.
        limit: f64,
    },
    /// A reserved byte is not zero (a peer built from another layout, or garbage).
    #[error("reserved byte {index} is {value}, must be 0")]
    ReservedNotZero {
        /// Which byte of `reserved`.
        index: usize,
        /// What it held.
        value: u8,
    },
    /// The human path has more points than a request can carry.
    #[error("human path has {len} points, more than the {max} a request can carry")]
    PathTooLong {
        /// Points given.
        len: usize,
        /// [`MAX_PATH_POINTS`].
        max: usize,
    },
    /// A number is NaN or infinite.
    #[error("`{field}` must be finite (got {value})")]
    NonFinite {
        /// Which value, e.g. `human_path[3].x`.
        field: String,
        /// What it was.
        value: f64,
    },
    /// The request carries no deadline (0 ns).
    #[error("the request carries no deadline (0 ns); set an absolute CLOCK_MONOTONIC deadline")]
    MissingDeadline,
    /// A code byte has no meaning in this version of the protocol.
    #[error("unknown {what} code {code} on the wire")]
    UnknownCode {
        /// Which field: `status`, `planner`, `planner preference`, `error reason`.
        what: &'static str,
        /// The byte.
        code: u8,
    },
    /// The plan has more waypoints than a response can carry.
    #[error("plan has {len} waypoints, more than the {max} a response can carry")]
    TooManyWaypoints {
        /// Waypoints given.
        len: usize,
        /// [`MAX_WAYPOINTS`].
        max: usize,
    },
    /// `theta_at_vertices` has more values than a response can carry.
    #[error("plan has {len} values in theta_at_vertices, more than the {max} a response can carry")]
    TooManyVertices {
        /// Values given.
        len: usize,
        /// [`MAX_PATH_POINTS`].
        max: usize,
    },
    /// `robot_path` does not have one point per waypoint.
    #[error("plan has {robot_path} robot positions for {waypoints} waypoints; need one per waypoint")]
    RobotPathMismatch {
        /// Waypoints.
        waypoints: usize,
        /// Robot positions.
        robot_path: usize,
    },
    /// A plan that claims to be usable (`ok`/`fallback`) has no waypoint.
    #[error("a `{status}` plan must have at least one waypoint")]
    MissingWaypoints {
        /// The status it claimed.
        status: PlanStatus,
    },
}

impl WireError {
    /// The reason a server sends back when a request fails this check.
    #[must_use]
    pub fn reason(&self) -> ErrorReason {
        match self {
            Self::EmptyPath => ErrorReason::EmptyPath,
            Self::ZeroLength(_) => ErrorReason::ZeroLength,
            Self::OutOfRange { .. } => ErrorReason::OutOfRange,
            Self::ReservedNotZero { .. } => ErrorReason::ReservedNotZero,
            Self::TooFewPoints { .. } => ErrorReason::TooFewPoints,
            Self::PathTooLong { .. } => ErrorReason::PathTooLong,
            Self::NonFinite { .. } => ErrorReason::NonFinite,
            Self::MissingDeadline => ErrorReason::MissingDeadline,
            Self::UnknownCode { .. } => ErrorReason::UnknownCode,
            Self::TooManyWaypoints { .. }
            | Self::TooManyVertices { .. }
            | Self::RobotPathMismatch { .. }
            | Self::MissingWaypoints { .. } => ErrorReason::Internal,
        }
    }
}

impl From<InputError> for WireError {
    /// The core's verdict on a deviation, in the wire's words.
    fn from(e: InputError) -> Self {
        match e {
            InputError::NotFinite { field, value, .. } => Self::NonFinite { field, value },
            InputError::TooFewPoints(0) => Self::EmptyPath,
            InputError::TooFewPoints(len) => Self::TooFewPoints { len },
            InputError::TooManyPoints(len) => Self::PathTooLong { len, max: MAX_PATH_POINTS },
            InputError::ZeroLength(s) => Self::ZeroLength(s),
            InputError::OutOfRange { field, value, limit } => Self::OutOfRange { field, value, limit },
        }
    }
}

impl From<UnknownCode> for WireError {
    fn from(UnknownCode { what, code }: UnknownCode) -> Self {
        Self::UnknownCode { what, code }
    }
}

/// A payload of the wire protocol, with the versioned name iceoryx2 knows it by.
///
/// The name is spelled twice, in `#[type_name]` for iceoryx2 and here, because reading it back
/// from iceoryx2 is `unsafe`. The tests in `client/tests/layout.rs` keep the two in step and tie
/// each name to one exact layout (field names, types, offsets, sizes): iceoryx2 itself compares
/// only name, size and alignment, so a layout change that kept the name would open silently.
pub trait WireType: Copy {
    /// The iceoryx2 type name, version included (`tandem::DeviationRequest.v1`).
    const TYPE_NAME: &'static str;
}

impl WireType for DeviationRequest {
    const TYPE_NAME: &'static str = "tandem::DeviationRequest.v1";
}

impl WireType for RequestHeader {
    const TYPE_NAME: &'static str = "tandem::RequestHeader.v1";
}

impl WireType for PlanResponse {
    const TYPE_NAME: &'static str = "tandem::PlanResponse.v2";
}

/// The planner-preference byte: 1 = the service's choice (`auto`), otherwise 1 + the
/// [`Planner::code`] asked for (2 = rrt, 3 = guided, 4 = lattice).
#[must_use]
pub const fn preference_code(planner: Option<Planner>) -> u8 {
    match planner {
        None => 1,
        Some(p) => 1 + p.code(),
    }
}

/// The planner a preference byte asks for (`None` = the service's choice).
///
/// # Errors
/// [`WireError::UnknownCode`] for a byte with no meaning.
pub const fn preference_from_code(code: u8) -> Result<Option<Planner>, WireError> {
    const WHAT: &str = "planner preference";
    match code {
        1 => Ok(None),
        2..=u8::MAX => match Planner::from_code(code - 1) {
            Ok(p) => Ok(Some(p)),
            Err(_) => Err(WireError::UnknownCode { what: WHAT, code }),
        },
        0 => Err(WireError::UnknownCode { what: WHAT, code }),
    }
}

/// A deviation event (SPEC §5) as it travels from client to server.
///
/// `deadline_ns` and `sent_at_ns` are absolute `CLOCK_MONOTONIC` nanoseconds (see
/// [`crate::clock`]): comparable between processes on one machine, meaningless across machines.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("tandem::DeviationRequest.v1")]
pub struct DeviationRequest {
    /// The client's id for this request.
    pub request_id: u64,
    /// When the client sent it (monotonic ns).
    pub sent_at_ns: u64,
    /// When the answer must be back (absolute monotonic ns); 0 is invalid.
    pub deadline_ns: u64,
    /// Seed for the planner's randomness.
    pub seed: u64,
    /// The planner's time budget hint in ns; 0 = service default.
    pub budget_ns: u64,
    /// θ0, the orientation at the start, in radians.
    pub theta0: f64,
    /// The human's path p_h(0..T) in metres, world frame; only the first `path_len` are used.
    pub path: [[f64; 2]; MAX_PATH_POINTS],
    /// How many points of `path` are used; 1..=[`MAX_PATH_POINTS`].
    pub path_len: u32,
    /// [`preference_code`]: 1 = auto, else 1 + [`Planner::code`].
    pub planner: u8,
    /// Explicit padding, always zero.
    pub reserved: [u8; 3],
}

impl DeviationRequest {
    /// An all-zero request (invalid until filled in).
    pub const ZEROED: Self = Self {
        request_id: 0,
        sent_at_ns: 0,
        deadline_ns: 0,
        seed: 0,
        budget_ns: 0,
        theta0: 0.0,
        path: [[0.0; 2]; MAX_PATH_POINTS],
        path_len: 0,
        planner: 0,
        reserved: [0; 3],
    };
}

impl Default for DeviationRequest {
    fn default() -> Self {
        Self::ZEROED
    }
}

/// The iceoryx2 user header of every request: whom the server wakes when the answer is sent.
///
/// `wake_listener` is the [`UniqueListenerId`](iceoryx2::port::listener::Listener::id) value
/// of the client's listener on `tandem/<name>/wake/client`; the server notifies that listener
/// alone. An id that matches no listener (0, or a client that is gone) wakes nobody: the
/// answer is still sent, and a client that polls still finds it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tandem::RequestHeader.v1")]
pub struct RequestHeader {
    /// The requesting client's wake-up listener id; 0 = none.
    pub wake_listener: u128,
}

/// A plan (SPEC §6, §10) as it travels from server to client.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("tandem::PlanResponse.v2")]
pub struct PlanResponse {
    /// The id of the request this answers.
    pub request_id: u64,
    /// When the server read the request (monotonic ns).
    pub received_at_ns: u64,
    /// When the server sent this response (monotonic ns).
    pub sent_at_ns: u64,
    /// Planning time in ms, inference included (SPEC §7).
    pub time_ms: f64,
    /// Of which network inference, in ms.
    pub inference_ms: f64,
    /// Planner iterations.
    pub iterations: u64,
    /// Collision checks.
    pub collision_checks: u64,
    /// With `infeasible` (or `no_plan`): the largest s the system certainly reaches (m);
    /// valid when [`response_flags::REACH_S`] is set.
    pub reach_s: f64,
    /// A lower bound on the plan's smallest clearance (m); valid with
    /// [`response_flags::MIN_CLEARANCE`].
    pub min_clearance: f64,
    /// Σ|Δθ| of the plan (rad); valid with [`response_flags::TOTAL_ROTATION`].
    pub total_rotation: f64,
    /// Waypoints `[s, θ]`; only the first `waypoint_len` are used.
    pub waypoints: [[f64; 2]; MAX_WAYPOINTS],
    /// The robot's pivot `[x, y]` at each waypoint; the first `waypoint_len` are used.
    pub robot_path: [[f64; 2]; MAX_WAYPOINTS],
    /// θ at each human path vertex; the first `vertex_len` are used.
    pub theta_at_vertices: [f64; MAX_PATH_POINTS],
    /// Used length of `waypoints` and `robot_path`.
    pub waypoint_len: u32,
    /// Used length of `theta_at_vertices`.
    pub vertex_len: u32,
    /// [`PlanStatus::code`].
    pub status: u8,
    /// [`Planner::code`], 0 = none.
    pub planner: u8,
    /// [`ErrorReason::code`], 0 = none.
    pub reason: u8,
    /// Which optional values are set, and `below_margin` ([`response_flags`]).
    pub flags: u8,
    /// Explicit padding, always zero.
    pub reserved: [u8; 4],
}

/// Bits of [`PlanResponse::flags`].
pub mod response_flags {
    /// `reach_s` holds a value.
    pub const REACH_S: u8 = 1;
    /// `min_clearance` holds a value.
    pub const MIN_CLEARANCE: u8 = 2;
    /// The plan could not keep the service's safety margin (it is valid, closer than asked).
    pub const BELOW_MARGIN: u8 = 4;
    /// `total_rotation` holds a value.
    pub const TOTAL_ROTATION: u8 = 8;
}

impl PlanResponse {
    /// An all-zero response (invalid until filled in: status 0 is no status).
    pub const ZEROED: Self = Self {
        request_id: 0,
        received_at_ns: 0,
        sent_at_ns: 0,
        time_ms: 0.0,
        inference_ms: 0.0,
        iterations: 0,
        collision_checks: 0,
        reach_s: 0.0,
        min_clearance: 0.0,
        total_rotation: 0.0,
        waypoints: [[0.0; 2]; MAX_WAYPOINTS],
        robot_path: [[0.0; 2]; MAX_WAYPOINTS],
        theta_at_vertices: [0.0; MAX_PATH_POINTS],
        waypoint_len: 0,
        vertex_len: 0,
        status: 0,
        planner: 0,
        reason: 0,
        flags: 0,
        reserved: [0; 4],
    };

    /// A `bad_request` answer to `request_id` with its reason.
    #[must_use]
    pub fn rejected(request_id: RequestId, reason: ErrorReason) -> Self {
        Self { request_id: request_id.0, status: PlanStatus::BadRequest.code(), reason: reason.code(), ..Self::ZEROED }
    }

    /// The wire form of `plan` as the answer to `request_id`.
    ///
    /// # Errors
    /// When the plan does not fit ([`WireError::TooManyWaypoints`],
    /// [`WireError::TooManyVertices`]), is inconsistent ([`WireError::RobotPathMismatch`],
    /// [`WireError::MissingWaypoints`]) or holds a non-finite number.
    pub fn from_plan(request_id: RequestId, plan: &BackupPlan) -> Result<Self, WireError> {
        plan.validate()?;
        let mut out = Self {
            request_id: request_id.0,
            received_at_ns: plan.stats.received_at_ns,
            sent_at_ns: plan.stats.sent_at_ns,
            time_ms: plan.stats.time_ms,
            inference_ms: plan.stats.inference_ms,
            iterations: plan.stats.iterations,
            collision_checks: plan.stats.collision_checks,
            status: plan.status.code(),
            planner: plan.planner.map_or(0, Planner::code),
            reason: plan.reason.map_or(0, ErrorReason::code),
            reach_s: plan.reach_s.unwrap_or(0.0),
            min_clearance: plan.stats.min_clearance.unwrap_or(0.0),
            total_rotation: plan.stats.total_rotation.unwrap_or(0.0),
            flags: flag(plan.reach_s.is_some(), response_flags::REACH_S)
                | flag(plan.stats.min_clearance.is_some(), response_flags::MIN_CLEARANCE)
                | flag(plan.stats.below_margin, response_flags::BELOW_MARGIN)
                | flag(plan.stats.total_rotation.is_some(), response_flags::TOTAL_ROTATION),
            ..Self::ZEROED
        };
        for (slot, &(s, theta)) in out.waypoints.iter_mut().zip(&plan.waypoints) {
            *slot = [s, theta];
        }
        for (slot, &p) in out.robot_path.iter_mut().zip(&plan.robot_path) {
            *slot = p;
        }
        for (slot, &t) in out.theta_at_vertices.iter_mut().zip(&plan.theta_at_vertices) {
            *slot = t;
        }
        // validate() bounded both lengths by the capacities, which fit in u32.
        out.waypoint_len = u32::try_from(plan.waypoints.len()).unwrap_or(0);
        out.vertex_len = u32::try_from(plan.theta_at_vertices.len()).unwrap_or(0);
        Ok(out)
    }
}

const fn flag(on: bool, bit: u8) -> u8 {
    if on { bit } else { 0 }
}

impl Default for PlanResponse {
    fn default() -> Self {
        Self::ZEROED
    }
}

fn finite(field: impl FnOnce() -> String, value: f64) -> Result<f64, WireError> {
    if value.is_finite() { Ok(value) } else { Err(WireError::NonFinite { field: field(), value }) }
}

fn finite_points(name: &str, points: &[[f64; 2]]) -> Result<(), WireError> {
    for (i, p) in points.iter().enumerate() {
        finite(|| format!("{name}[{i}].x"), p[0])?;
        finite(|| format!("{name}[{i}].y"), p[1])?;
    }
    Ok(())
}

/// A validated deviation event (SPEC §5): a [`Deviation`] — θ0 and the human's path, checked
/// by the one validation the planners use — and a deadline, plus the client's wishes for the
/// planner.
///
/// Every value of this type has passed the checks, whichever side built it: construct it with
/// [`DeviationEvent::new`] (client) or [`DeviationEvent::try_from`] a [`DeviationRequest`]
/// (server). The server plans its [`DeviationEvent::deviation`] without checking it again.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeviationEvent {
    #[serde(flatten)]
    deviation: Deviation,
    deadline: MonoTime,
    planner: Option<Planner>,
    seed: u64,
    budget: Option<Duration>,
}

impl DeviationEvent {
    /// A deviation starting at `human_path[0]` with orientation `theta0`, to be answered by
    /// `deadline`; the service's planner, seed 0, no budget hint.
    ///
    /// # Errors
    /// [`WireError::EmptyPath`], [`WireError::TooFewPoints`], [`WireError::PathTooLong`],
    /// [`WireError::NonFinite`], [`WireError::ZeroLength`], [`WireError::MissingDeadline`]
    /// (a deadline of 0 ns).
    pub fn new(theta0: f64, human_path: Vec<[f64; 2]>, deadline: MonoTime) -> Result<Self, WireError> {
        let deviation = Deviation::from_pairs(theta0, &human_path)?;
        if deadline.as_nanos() == 0 {
            return Err(WireError::MissingDeadline);
        }
        Ok(Self { deviation, deadline, planner: None, seed: 0, budget: None })
    }

    /// The same event, asking for `planner`.
    #[must_use]
    pub fn with_planner(mut self, planner: Planner) -> Self {
        self.planner = Some(planner);
        self
    }

    /// The same event, leaving the planner to the service (`auto`).
    #[must_use]
    pub fn with_service_planner(mut self) -> Self {
        self.planner = None;
        self
    }

    /// The same event with the planner's seed.
    #[must_use]
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// The same event with a planning-time budget hint (zero = none).
    #[must_use]
    pub fn with_budget(mut self, budget: Duration) -> Self {
        self.budget = (!budget.is_zero()).then_some(budget);
        self
    }

    /// The same event with another deadline.
    ///
    /// # Errors
    /// [`WireError::MissingDeadline`] for 0 ns.
    pub fn with_deadline(mut self, deadline: MonoTime) -> Result<Self, WireError> {
        if deadline.as_nanos() == 0 {
            return Err(WireError::MissingDeadline);
        }
        self.deadline = deadline;
        Ok(self)
    }

    /// The validated deviation: what the planners take.
    #[must_use]
    pub fn deviation(&self) -> &Deviation {
        &self.deviation
    }

    /// θ0 in radians.
    #[must_use]
    pub fn theta0(&self) -> f64 {
        self.deviation.theta0()
    }

    /// The human's path p_h(0..T), 2..=64 points, world frame, metres.
    #[must_use]
    pub fn human_path(&self) -> &[nalgebra::Point2<f64>] {
        self.deviation.path().points()
    }

    /// When the answer must be back.
    #[must_use]
    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    /// The planner asked for; `None` leaves the choice to the service (`auto`).
    #[must_use]
    pub fn planner(&self) -> Option<Planner> {
        self.planner
    }

    /// The planner's seed.
    #[must_use]
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The planning-time budget hint, if any.
    #[must_use]
    pub fn budget(&self) -> Option<Duration> {
        self.budget
    }

    /// The wire form, stamped with `request_id` and the send time `sent_at`.
    #[must_use]
    pub fn to_request(&self, request_id: RequestId, sent_at: MonoTime) -> DeviationRequest {
        let mut out = DeviationRequest {
            request_id: request_id.0,
            sent_at_ns: sent_at.as_nanos(),
            deadline_ns: self.deadline.as_nanos(),
            seed: self.seed,
            budget_ns: self.budget.map_or(0, duration_nanos),
            theta0: self.theta0(),
            planner: preference_code(self.planner),
            ..DeviationRequest::ZEROED
        };
        let points = self.human_path();
        for (slot, p) in out.path.iter_mut().zip(points) {
            *slot = [p.x, p.y];
        }
        // Deviation bounded the length by MAX_PATH_POINTS.
        out.path_len = u32::try_from(points.len()).unwrap_or(0);
        out
    }
}

impl TryFrom<&DeviationRequest> for DeviationEvent {
    type Error = WireError;

    fn try_from(raw: &DeviationRequest) -> Result<Self, WireError> {
        if let Some((index, &value)) = raw.reserved.iter().enumerate().find(|(_, b)| **b != 0) {
            return Err(WireError::ReservedNotZero { index, value });
        }
        let len = usize::try_from(raw.path_len).unwrap_or(usize::MAX);
        if len == 0 {
            return Err(WireError::EmptyPath);
        }
        let points = raw.path.get(..len).ok_or(WireError::PathTooLong { len, max: MAX_PATH_POINTS })?;
        let planner = preference_from_code(raw.planner)?;
        let event = Self::new(raw.theta0, points.to_vec(), MonoTime::from_nanos(raw.deadline_ns))?;
        let event = Self { planner, ..event }.with_seed(raw.seed).with_budget(Duration::from_nanos(raw.budget_ns));
        Ok(event)
    }
}

/// The planner's effort and the IPC time stamps of one plan (SPEC §10 `stats`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PlanStats {
    /// Planning time in ms, inference included.
    pub time_ms: f64,
    /// Network inference in ms.
    pub inference_ms: f64,
    /// Planner iterations.
    pub iterations: u64,
    /// Collision checks.
    pub collision_checks: u64,
    /// When the server read the request (monotonic ns; 0 = unknown).
    #[serde(default)]
    pub received_at_ns: u64,
    /// When the server sent the response (monotonic ns; 0 = unknown).
    #[serde(default)]
    pub sent_at_ns: u64,
    /// A lower bound on the plan's smallest clearance (m), where the planner knows it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_clearance: Option<f64>,
    /// The plan is valid but could not keep the safety margin (SPEC §6).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub below_margin: bool,
    /// Σ|Δθ| of the plan (rad), where the planner knows it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_rotation: Option<f64>,
}

/// A backup plan (SPEC §6) with the fields of the interchange format (SPEC §10).
///
/// The fields are public because the planner builds it; [`PlanResponse::from_plan`] checks it
/// before it goes on the wire and [`BackupPlan::try_from`] checks what comes off it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackupPlan {
    /// Outcome; only `ok`/`fallback` plans may be followed.
    pub status: PlanStatus,
    /// The planner that produced it, if any did.
    pub planner: Option<Planner>,
    /// Waypoints (s, θ): s from 0 to S, θ unwrapped.
    pub waypoints: Vec<(f64, f64)>,
    /// The robot's pivot at each waypoint.
    pub robot_path: Vec<[f64; 2]>,
    /// θ at each human path vertex.
    pub theta_at_vertices: Vec<f64>,
    /// Effort and time stamps.
    pub stats: PlanStats,
    /// Why the request failed, for `bad_request`, or why no plan exists, for `infeasible`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<ErrorReason>,
    /// With `infeasible`/`no_plan`: the largest s the system certainly reaches (m), i.e. how
    /// far the robot may follow before it must stop.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reach_s: Option<f64>,
}

impl BackupPlan {
    /// A plan-less answer with `status` (e.g. `no_plan`, `infeasible`).
    #[must_use]
    pub fn without_path(status: PlanStatus, reason: Option<ErrorReason>) -> Self {
        Self {
            status,
            planner: None,
            waypoints: Vec::new(),
            robot_path: Vec::new(),
            theta_at_vertices: Vec::new(),
            stats: PlanStats::default(),
            reason,
            reach_s: None,
        }
    }

    /// Whether the robot may follow this plan (`ok` or `fallback`).
    #[must_use]
    pub fn is_usable(&self) -> bool {
        self.status.is_usable()
    }

    /// Checks that the plan fits on the wire and is consistent.
    ///
    /// # Errors
    /// See [`PlanResponse::from_plan`].
    pub fn validate(&self) -> Result<(), WireError> {
        if self.waypoints.len() > MAX_WAYPOINTS {
            return Err(WireError::TooManyWaypoints { len: self.waypoints.len(), max: MAX_WAYPOINTS });
        }
        if self.theta_at_vertices.len() > MAX_PATH_POINTS {
            return Err(WireError::TooManyVertices { len: self.theta_at_vertices.len(), max: MAX_PATH_POINTS });
        }
        if self.robot_path.len() != self.waypoints.len() {
            return Err(WireError::RobotPathMismatch {
                waypoints: self.waypoints.len(),
                robot_path: self.robot_path.len(),
            });
        }
        if self.status.is_usable() && self.waypoints.is_empty() {
            return Err(WireError::MissingWaypoints { status: self.status });
        }
        for (i, &(s, theta)) in self.waypoints.iter().enumerate() {
            finite(|| format!("waypoints[{i}].s"), s)?;
            finite(|| format!("waypoints[{i}].theta"), theta)?;
        }
        finite_points("robot_path", &self.robot_path)?;
        for (i, &t) in self.theta_at_vertices.iter().enumerate() {
            finite(|| format!("theta_at_vertices[{i}]"), t)?;
        }
        finite(|| "stats.time_ms".to_owned(), self.stats.time_ms)?;
        finite(|| "stats.inference_ms".to_owned(), self.stats.inference_ms)?;
        for (field, value) in [
            ("reach_s", self.reach_s),
            ("stats.min_clearance", self.stats.min_clearance),
            ("stats.total_rotation", self.stats.total_rotation),
        ] {
            if let Some(v) = value {
                finite(|| field.to_owned(), v)?;
            }
        }
        Ok(())
    }
}

impl TryFrom<&PlanResponse> for BackupPlan {
    type Error = WireError;

    fn try_from(raw: &PlanResponse) -> Result<Self, WireError> {
        let status = PlanStatus::from_code(raw.status)?;
        let planner = match raw.planner {
            0 => None,
            code => Some(Planner::from_code(code)?),
        };
        let reason = match raw.reason {
            0 => None,
            code => Some(ErrorReason::from_code(code)?),
        };
        let n = usize::try_from(raw.waypoint_len).unwrap_or(usize::MAX);
        let waypoints = raw.waypoints.get(..n).ok_or(WireError::TooManyWaypoints { len: n, max: MAX_WAYPOINTS })?;
        let robot_path = raw.robot_path.get(..n).ok_or(WireError::TooManyWaypoints { len: n, max: MAX_WAYPOINTS })?;
        let nv = usize::try_from(raw.vertex_len).unwrap_or(usize::MAX);
        let thetas =
            raw.theta_at_vertices.get(..nv).ok_or(WireError::TooManyVertices { len: nv, max: MAX_PATH_POINTS })?;
        let plan = Self {
            status,
            planner,
            waypoints: waypoints.iter().map(|w| (w[0], w[1])).collect(),
            robot_path: robot_path.to_vec(),
            theta_at_vertices: thetas.to_vec(),
            stats: PlanStats {
                time_ms: raw.time_ms,
                inference_ms: raw.inference_ms,
                iterations: raw.iterations,
                collision_checks: raw.collision_checks,
                received_at_ns: raw.received_at_ns,
                sent_at_ns: raw.sent_at_ns,
                min_clearance: (raw.flags & response_flags::MIN_CLEARANCE != 0).then_some(raw.min_clearance),
                below_margin: raw.flags & response_flags::BELOW_MARGIN != 0,
                total_rotation: (raw.flags & response_flags::TOTAL_ROTATION != 0).then_some(raw.total_rotation),
            },
            reason,
            reach_s: (raw.flags & response_flags::REACH_S != 0).then_some(raw.reach_s),
        };
        plan.validate()?;
        Ok(plan)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deadline() -> MonoTime {
        MonoTime::after(Duration::from_millis(5))
    }

    fn straight_path(n: usize) -> Vec<[f64; 2]> {
        (0..n).map(|i| [i as f64, 0.5]).collect()
    }

    fn sample_plan() -> BackupPlan {
        BackupPlan {
            status: PlanStatus::Fallback,
            planner: Some(Planner::Rrt),
            waypoints: vec![(0.0, 1.25), (0.25, 1.62), (3.0, 1.9)],
            robot_path: vec![[0.0, 2.2], [0.3, 2.1], [2.5, 2.0]],
            theta_at_vertices: vec![1.25, 1.7, 1.8, 1.9],
            stats: PlanStats {
                time_ms: 0.8,
                inference_ms: 0.3,
                iterations: 120,
                collision_checks: 900,
                received_at_ns: 11,
                sent_at_ns: 22,
                min_clearance: Some(0.12),
                below_margin: false,
                total_rotation: Some(0.65),
            },
            reason: None,
            reach_s: None,
        }
    }

    #[test]
    fn infeasible_answers_carry_their_reason_and_reach() {
        let mut plan = BackupPlan::without_path(PlanStatus::Infeasible, Some(ErrorReason::NoPassage));
        plan.reach_s = Some(1.75);
        plan.stats.below_margin = true;
        let raw = PlanResponse::from_plan(RequestId(3), &plan).unwrap();
        assert_eq!(BackupPlan::try_from(&raw).unwrap(), plan);
        plan.reach_s = Some(f64::NAN);
        assert!(matches!(PlanResponse::from_plan(RequestId(3), &plan), Err(WireError::NonFinite { .. })));
    }

    #[test]
    fn deviation_round_trips_through_the_wire() {
        let event = DeviationEvent::new(1.25, straight_path(7), deadline())
            .unwrap()
            .with_planner(Planner::Guided)
            .with_seed(42)
            .with_budget(Duration::from_micros(1500));
        let raw = event.to_request(RequestId(9), MonoTime::from_nanos(77));
        assert_eq!(raw.request_id, 9);
        assert_eq!(raw.sent_at_ns, 77);
        assert_eq!(raw.path_len, 7);
        let back = DeviationEvent::try_from(&raw).unwrap();
        assert_eq!(back, event);
    }

    #[test]
    fn full_path_of_64_points_is_accepted() {
        let event = DeviationEvent::new(0.0, straight_path(MAX_PATH_POINTS), deadline()).unwrap();
        let raw = event.to_request(RequestId(1), MonoTime::now());
        assert_eq!(DeviationEvent::try_from(&raw).unwrap().human_path().len(), MAX_PATH_POINTS);
    }

    #[test]
    fn rich_event_rejects_every_invalid_input() {
        assert_eq!(DeviationEvent::new(0.0, vec![], deadline()), Err(WireError::EmptyPath));
        assert_eq!(
            DeviationEvent::new(0.0, straight_path(65), deadline()),
            Err(WireError::PathTooLong { len: 65, max: 64 })
        );
        assert!(matches!(
            DeviationEvent::new(f64::NAN, straight_path(2), deadline()),
            Err(WireError::NonFinite { ref field, .. }) if field == "theta0"
        ));
        let mut path = straight_path(4);
        path[2][1] = f64::INFINITY;
        assert!(matches!(
            DeviationEvent::new(0.0, path, deadline()),
            Err(WireError::NonFinite { ref field, .. }) if field == "human_path[2].y"
        ));
        assert_eq!(
            DeviationEvent::new(0.0, straight_path(2), MonoTime::from_nanos(0)),
            Err(WireError::MissingDeadline)
        );
    }

    /// The byte layout docs/PROTOCOL.md publishes. A change here must change the type names'
    /// versions (iceoryx2 compares only name, size and alignment) and that document;
    /// `client/tests/layout.rs` fails on any layout change that keeps a name.
    #[test]
    fn layouts_are_the_published_ones() {
        use core::mem::{align_of, offset_of, size_of};
        assert_eq!((size_of::<RequestHeader>(), align_of::<RequestHeader>()), (16, 16));
        assert_eq!((size_of::<DeviationRequest>(), align_of::<DeviationRequest>()), (1080, 8));
        let r = [
            offset_of!(DeviationRequest, request_id),
            offset_of!(DeviationRequest, sent_at_ns),
            offset_of!(DeviationRequest, deadline_ns),
            offset_of!(DeviationRequest, seed),
            offset_of!(DeviationRequest, budget_ns),
            offset_of!(DeviationRequest, theta0),
            offset_of!(DeviationRequest, path),
            offset_of!(DeviationRequest, path_len),
            offset_of!(DeviationRequest, planner),
            offset_of!(DeviationRequest, reserved),
        ];
        assert_eq!(r, [0, 8, 16, 24, 32, 40, 48, 1072, 1076, 1077]);
        assert_eq!((size_of::<PlanResponse>(), align_of::<PlanResponse>()), (8800, 8));
        let p = [
            offset_of!(PlanResponse, request_id),
            offset_of!(PlanResponse, received_at_ns),
            offset_of!(PlanResponse, sent_at_ns),
            offset_of!(PlanResponse, time_ms),
            offset_of!(PlanResponse, inference_ms),
            offset_of!(PlanResponse, iterations),
            offset_of!(PlanResponse, collision_checks),
            offset_of!(PlanResponse, reach_s),
            offset_of!(PlanResponse, min_clearance),
            offset_of!(PlanResponse, total_rotation),
            offset_of!(PlanResponse, waypoints),
            offset_of!(PlanResponse, robot_path),
            offset_of!(PlanResponse, theta_at_vertices),
            offset_of!(PlanResponse, waypoint_len),
            offset_of!(PlanResponse, vertex_len),
            offset_of!(PlanResponse, status),
            offset_of!(PlanResponse, planner),
            offset_of!(PlanResponse, reason),
            offset_of!(PlanResponse, flags),
            offset_of!(PlanResponse, reserved),
        ];
        assert_eq!(p, [0, 8, 16, 24, 32, 40, 48, 56, 64, 72, 80, 4176, 8272, 8784, 8788, 8792, 8793, 8794, 8795, 8796]);
    }

    /// Regression: a 1-point path used to pass the wire and come back `empty_path` from the
    /// planner; the wire now accepts exactly what the planners accept.
    #[test]
    fn a_one_point_path_is_refused_at_the_client_and_at_the_server() {
        assert_eq!(DeviationEvent::new(0.0, straight_path(1), deadline()), Err(WireError::TooFewPoints { len: 1 }));
        let mut raw =
            DeviationEvent::new(0.0, straight_path(3), deadline()).unwrap().to_request(RequestId(1), MonoTime::now());
        raw.path_len = 1;
        let err = DeviationEvent::try_from(&raw).unwrap_err();
        assert_eq!(err, WireError::TooFewPoints { len: 1 });
        assert_eq!(err.reason(), ErrorReason::TooFewPoints);
        // A path of equal points has no length: refused the same way on both sides.
        assert_eq!(DeviationEvent::new(0.0, vec![[1.0, 1.0]; 3], deadline()), Err(WireError::ZeroLength(0.0)));
    }

    #[test]
    fn raw_request_rejects_every_invalid_input() {
        let good =
            DeviationEvent::new(0.5, straight_path(3), deadline()).unwrap().to_request(RequestId(1), MonoTime::now());

        let mut raw = good;
        raw.path_len = 0;
        assert_eq!(DeviationEvent::try_from(&raw), Err(WireError::EmptyPath));

        for len in [65, 1000, u32::MAX] {
            let mut raw = good;
            raw.path_len = len;
            assert!(matches!(DeviationEvent::try_from(&raw), Err(WireError::PathTooLong { .. })));
        }

        let mut raw = good;
        raw.theta0 = f64::NEG_INFINITY;
        assert!(matches!(DeviationEvent::try_from(&raw), Err(WireError::NonFinite { .. })));

        let mut raw = good;
        raw.path[1][0] = f64::NAN;
        assert!(matches!(DeviationEvent::try_from(&raw), Err(WireError::NonFinite { .. })));

        // A NaN beyond path_len is not part of the path and is ignored.
        let mut raw = good;
        raw.path[10][0] = f64::NAN;
        assert!(DeviationEvent::try_from(&raw).is_ok());

        let mut raw = good;
        raw.deadline_ns = 0;
        assert_eq!(DeviationEvent::try_from(&raw), Err(WireError::MissingDeadline));

        let mut raw = good;
        raw.reserved[2] = 7;
        assert_eq!(DeviationEvent::try_from(&raw), Err(WireError::ReservedNotZero { index: 2, value: 7 }));

        let mut raw = good;
        raw.path[1] = [1e15, 1e15];
        let err = DeviationEvent::try_from(&raw).unwrap_err();
        assert!(matches!(err, WireError::OutOfRange { .. }) && err.reason() == ErrorReason::OutOfRange, "{err}");

        for code in [0, 6, 255] {
            let mut raw = good;
            raw.planner = code;
            assert_eq!(
                DeviationEvent::try_from(&raw),
                Err(WireError::UnknownCode { what: "planner preference", code })
            );
        }

        assert!(DeviationEvent::try_from(&DeviationRequest::ZEROED).is_err());
    }

    #[test]
    fn plan_round_trips_through_the_wire() {
        let plan = sample_plan();
        let raw = PlanResponse::from_plan(RequestId(5), &plan).unwrap();
        assert_eq!(raw.request_id, 5);
        assert_eq!(raw.waypoint_len, 3);
        assert_eq!(raw.vertex_len, 4);
        assert_eq!(BackupPlan::try_from(&raw).unwrap(), plan);
    }

    #[test]
    fn plan_of_full_capacity_round_trips() {
        let n = MAX_WAYPOINTS;
        let plan = BackupPlan {
            waypoints: (0..n).map(|i| (i as f64 * 0.01, 0.1)).collect(),
            robot_path: (0..n).map(|i| [i as f64, 1.0]).collect(),
            theta_at_vertices: vec![0.1; MAX_PATH_POINTS],
            ..sample_plan()
        };
        let raw = PlanResponse::from_plan(RequestId(1), &plan).unwrap();
        assert_eq!(BackupPlan::try_from(&raw).unwrap(), plan);
    }

    #[test]
    fn rejected_response_carries_its_reason() {
        let raw = PlanResponse::rejected(RequestId(3), ErrorReason::PathTooLong);
        let plan = BackupPlan::try_from(&raw).unwrap();
        assert_eq!(plan.status, PlanStatus::BadRequest);
        assert_eq!(plan.reason, Some(ErrorReason::PathTooLong));
        assert!(!plan.is_usable());
        assert!(plan.waypoints.is_empty());
    }

    #[test]
    fn plan_conversion_rejects_every_invalid_plan() {
        let too_many = BackupPlan {
            waypoints: vec![(0.0, 0.0); MAX_WAYPOINTS + 1],
            robot_path: vec![[0.0, 0.0]; MAX_WAYPOINTS + 1],
            ..sample_plan()
        };
        assert_eq!(
            PlanResponse::from_plan(RequestId(1), &too_many).unwrap_err(),
            WireError::TooManyWaypoints { len: 257, max: 256 }
        );
        let too_many_vertices = BackupPlan { theta_at_vertices: vec![0.0; 65], ..sample_plan() };
        assert_eq!(
            PlanResponse::from_plan(RequestId(1), &too_many_vertices).unwrap_err(),
            WireError::TooManyVertices { len: 65, max: 64 }
        );
        let mismatch = BackupPlan { robot_path: vec![[0.0, 0.0]], ..sample_plan() };
        assert_eq!(
            PlanResponse::from_plan(RequestId(1), &mismatch).unwrap_err(),
            WireError::RobotPathMismatch { waypoints: 3, robot_path: 1 }
        );
        let empty_ok = BackupPlan::without_path(PlanStatus::Ok, None);
        assert_eq!(
            PlanResponse::from_plan(RequestId(1), &empty_ok).unwrap_err(),
            WireError::MissingWaypoints { status: PlanStatus::Ok }
        );
        let mut nan = sample_plan();
        nan.waypoints[1].1 = f64::NAN;
        assert!(matches!(
            PlanResponse::from_plan(RequestId(1), &nan),
            Err(WireError::NonFinite { ref field, .. }) if field == "waypoints[1].theta"
        ));
        // A plan-less failure is fine.
        assert!(PlanResponse::from_plan(RequestId(1), &BackupPlan::without_path(PlanStatus::NoPlan, None)).is_ok());
    }

    #[test]
    fn raw_response_rejects_every_invalid_payload() {
        let good = PlanResponse::from_plan(RequestId(5), &sample_plan()).unwrap();

        assert_eq!(
            BackupPlan::try_from(&PlanResponse::ZEROED),
            Err(WireError::UnknownCode { what: "status", code: 0 })
        );
        let mut raw = good;
        raw.status = 6;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::UnknownCode { what: "status", .. })));
        let mut raw = good;
        raw.planner = 9;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::UnknownCode { what: "planner", .. })));
        let mut raw = good;
        raw.reason = 200;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::UnknownCode { what: "error reason", .. })));
        let mut raw = good;
        raw.waypoint_len = 257;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::TooManyWaypoints { .. })));
        let mut raw = good;
        raw.vertex_len = u32::MAX;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::TooManyVertices { .. })));
        let mut raw = good;
        raw.waypoint_len = 0;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::MissingWaypoints { .. })));
        let mut raw = good;
        raw.robot_path[2][0] = f64::NAN;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::NonFinite { .. })));
        let mut raw = good;
        raw.time_ms = f64::INFINITY;
        assert!(matches!(BackupPlan::try_from(&raw), Err(WireError::NonFinite { .. })));
    }

    #[test]
    fn statuses_use_the_spec_names() {
        let names: Vec<String> =
            [PlanStatus::Ok, PlanStatus::Fallback, PlanStatus::Infeasible, PlanStatus::NoPlan, PlanStatus::BadRequest]
                .iter()
                .map(|s| serde_json::to_string(s).unwrap())
                .collect();
        assert_eq!(names, [r#""ok""#, r#""fallback""#, r#""infeasible""#, r#""no_plan""#, r#""bad_request""#]);
        assert_eq!(PlanStatus::NoPlan.to_string(), "no_plan");
        assert_eq!(serde_json::to_string(&Planner::Guided).unwrap(), r#""guided""#);
        for code in 1..=5 {
            assert_eq!(PlanStatus::from_code(code).unwrap().code(), code);
        }
    }

    #[test]
    fn plan_json_has_the_interchange_fields() {
        let json = serde_json::to_value(sample_plan()).unwrap();
        assert_eq!(json["status"], "fallback");
        assert_eq!(json["planner"], "rrt");
        assert_eq!(json["waypoints"][1][0], 0.25);
        assert_eq!(json["robot_path"][0][1], 2.2);
        assert_eq!(json["stats"]["collision_checks"], 900);
        let back: BackupPlan = serde_json::from_value(json).unwrap();
        assert_eq!(back, sample_plan());
    }
}
