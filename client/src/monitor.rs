//! The fail-safe: for every deviation in flight, either a valid plan arrives before the
//! deadline or the robot is told to stop — exactly once, at the deadline.
//!
//! The [`DeadlineMonitor`] does not trust the planner, the transport or the client code: it
//! has its own thread that sleeps (parked, never spinning) until the earliest deadline it
//! watches and fires the stop action for every deadline that passes without
//! [`DeadlineMonitor::plan_arrived`] having seen a usable plan. It therefore fires whether the
//! planner answered too late, crashed, hangs, or never existed.
//!
//! That thread runs under `SCHED_FIFO` where the system allows it and takes no lock on its way
//! to a firing: the deviations live in a table of atomic slots allocated at start, and "fired"
//! versus "settled by a plan" is decided by one compare-and-swap, so a caller preempted while
//! it registers a deviation cannot make a stop late (no priority inversion).
//!
//! Optionally ([`MonitorBuilder::watch_planner`]) a second thread listens to the planner's
//! heartbeat and reports a dead planner ([`PlannerGone`]) as soon as it is silent for the
//! heartbeat timeout — before any deviation happens, so the robot can refuse to rely on it.
//! That thread sleeps in an iceoryx2 `WaitSet` with the heartbeat listener attached as a
//! deadline (`WaitSet::attach_deadline`, as in iceoryx2's `health_monitoring` example): every
//! beat restarts the deadline, and a missed one wakes the thread to report the planner.
//!
//! The callbacks run on the monitor's threads: keep them short (set a flag, send a command)
//! and do not call back into the monitor from them. A panicking callback is caught and logged;
//! the monitor keeps watching.

use core::time::Duration;
use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::{CallbackProgression, Node, SignalHandlingMode, WaitSetBuilder};
use tracing::{debug, error, info, warn};

use crate::clock::MonoTime;
use crate::liveness::{Liveness, PlannerGone};
use crate::realtime::{MONITOR_PRIORITY, Scheduling, make_current_thread_realtime};
use crate::transport::{
    DEFAULT_HEARTBEAT_TIMEOUT, Ipc, ServiceNames, TransportError, cleanup_dead_nodes, create_node, event,
    event_service, listener, notifier, notify_listener, wait_events,
};
use crate::wire::{BackupPlan, DeviationEvent, PlanStatus, RequestId};

/// Why the stop action fired.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// No usable plan arrived by the deadline.
    DeadlineMissed {
        /// The deviation.
        request_id: RequestId,
        /// Its deadline.
        deadline: MonoTime,
        /// When the monitor fired (≥ `deadline`).
        fired_at: MonoTime,
    },
    /// An answer arrived in time but carries no usable plan (`infeasible`, `no_plan`,
    /// `bad_request`): stopping at once beats waiting for the deadline.
    NoValidPlan {
        /// The deviation.
        request_id: RequestId,
        /// The answer's status.
        status: PlanStatus,
    },
    /// The request failed before any answer ([`DeadlineMonitor::request_failed`]).
    RequestFailed {
        /// The deviation.
        request_id: RequestId,
        /// What the caller reported.
        error: String,
    },
    /// The monitor was dropped while this deviation was still in flight.
    MonitorShutdown {
        /// The deviation.
        request_id: RequestId,
    },
}

impl StopReason {
    /// The deviation the stop is about.
    #[must_use]
    pub fn request_id(&self) -> RequestId {
        match self {
            Self::DeadlineMissed { request_id, .. }
            | Self::NoValidPlan { request_id, .. }
            | Self::RequestFailed { request_id, .. }
            | Self::MonitorShutdown { request_id } => *request_id,
        }
    }
}

/// What [`DeadlineMonitor::plan_arrived`] made of an answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanVerdict {
    /// A usable plan in time: the deviation is no longer watched, nothing fires.
    Accepted,
    /// The answer carries no usable plan: the stop action fires now ([`StopReason::NoValidPlan`]).
    Stopping,
    /// Too late: the stop action has fired or is firing for this deviation.
    TooLate,
    /// The monitor does not watch this request (never watched, or already settled).
    NotWatched,
}

/// What can go wrong when starting or using the monitor.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    /// The monitor's thread could not be started.
    #[error("cannot start the deadline monitor thread: {0}")]
    Spawn(#[source] std::io::Error),
    /// The heartbeat watcher could not connect.
    #[error("cannot watch the planner's heartbeat: {0}")]
    Transport(#[from] TransportError),
    /// This request id is already watched.
    #[error("request {id} is already watched")]
    DuplicateRequest {
        /// The request.
        id: RequestId,
    },
    /// As many deviations as the monitor's capacity are in flight.
    #[error("the deadline monitor already watches {capacity} deviations (its capacity)")]
    Full {
        /// [`MonitorBuilder::capacity`].
        capacity: usize,
    },
}

type StopFn = Box<dyn Fn(StopReason) + Send + 'static>;
type DeadFn = Box<dyn Fn(PlannerGone) + Send + 'static>;
type AliveFn = Box<dyn Fn() + Send + 'static>;
type SetupFn = Box<dyn FnOnce() + Send + 'static>;

/// Builds a [`DeadlineMonitor`]; see [`DeadlineMonitor::builder`].
pub struct MonitorBuilder {
    stop_action: StopFn,
    on_dead: Option<DeadFn>,
    on_alive: Option<AliveFn>,
    planner: Option<(String, Duration)>,
    thread_setup: Option<SetupFn>,
    realtime: Option<u8>,
    capacity: usize,
}

impl core::fmt::Debug for MonitorBuilder {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("MonitorBuilder").field("planner", &self.planner).finish_non_exhaustive()
    }
}

impl MonitorBuilder {
    /// Also watch the heartbeat of the planner called `name`, calling it dead after `timeout`
    /// of silence (use [`DEFAULT_HEARTBEAT_TIMEOUT`] unless the daemon beats slower).
    #[must_use]
    pub fn watch_planner(mut self, name: impl Into<String>, timeout: Duration) -> Self {
        self.planner = Some((name.into(), timeout));
        self
    }

    /// Also watch the heartbeat of the planner called `name` with the default timeout.
    #[must_use]
    pub fn watch_planner_default(self, name: impl Into<String>) -> Self {
        self.watch_planner(name, DEFAULT_HEARTBEAT_TIMEOUT)
    }

    /// Called once each time the planner goes from alive (or unknown) to dead.
    #[must_use]
    pub fn on_planner_dead(mut self, f: impl Fn(PlannerGone) + Send + 'static) -> Self {
        self.on_dead = Some(Box::new(f));
        self
    }

    /// Called once each time the planner goes from dead (or unknown) to alive.
    #[must_use]
    pub fn on_planner_alive(mut self, f: impl Fn() + Send + 'static) -> Self {
        self.on_alive = Some(Box::new(f));
        self
    }

    /// The deadline thread's `SCHED_FIFO` priority, or `None` for the normal scheduler.
    /// Default [`MONITOR_PRIORITY`]: on a machine whose cores are all busy, real-time
    /// scheduling is what keeps the firing within a millisecond of the deadline. Where the
    /// system refuses it the monitor runs normally and logs a warning
    /// ([`DeadlineMonitor::scheduling`] says which).
    #[must_use]
    pub fn realtime(mut self, priority: Option<u8>) -> Self {
        self.realtime = priority;
        self
    }

    /// How many deviations may be in flight at once (default [`DEFAULT_CAPACITY`]); more is
    /// refused with [`MonitorError::Full`]. The table is allocated once, at start, so that
    /// the deadline thread never allocates to fire.
    #[must_use]
    pub fn capacity(mut self, capacity: usize) -> Self {
        self.capacity = capacity.max(1);
        self
    }

    /// Runs `f` first thing on the deadline thread (after its scheduling is set), e.g. to pin
    /// it to a core.
    #[must_use]
    pub fn on_deadline_thread_start(mut self, f: impl FnOnce() + Send + 'static) -> Self {
        self.thread_setup = Some(Box::new(f));
        self
    }

    /// Starts the monitor's thread(s).
    ///
    /// # Errors
    /// [`MonitorError::Spawn`] when a thread cannot start; [`MonitorError::Transport`] when
    /// the heartbeat service cannot be opened.
    pub fn start(self) -> Result<DeadlineMonitor, MonitorError> {
        let (immediate, immediate_stops) = mpsc::channel();
        let shared = Arc::new(Shared {
            slots: (0..self.capacity).map(|_| Slot::default()).collect(),
            callers: Mutex::new(Callers::default()),
            immediate,
            stopping: AtomicBool::new(false),
            planner: AtomicU8::new(PLANNER_UNKNOWN),
        });
        let heartbeat = match self.planner {
            Some((name, timeout)) => Some(HeartbeatWatcher::start(
                ServiceNames::new(&name)?,
                timeout,
                self.on_dead,
                self.on_alive,
                Arc::clone(&shared),
            )?),
            None => None,
        };
        let thread_shared = Arc::clone(&shared);
        let stop_action = self.stop_action;
        let setup = self.thread_setup;
        let realtime = self.realtime;
        let (scheduled, scheduling) = mpsc::sync_channel(1);
        let deadline_thread = std::thread::Builder::new()
            .name("tandem-deadline-monitor".to_owned())
            .spawn(move || {
                let _ = scheduled.send(realtime.map_or(Scheduling::Normal, make_current_thread_realtime));
                if let Some(setup) = setup {
                    run_callback("thread setup", setup);
                }
                deadline_loop(&thread_shared, &immediate_stops, &stop_action);
            })
            .map_err(MonitorError::Spawn)?;
        let scheduling = scheduling.recv().unwrap_or(Scheduling::Normal);
        if let Some(warning) = scheduling.warning() {
            warn!("deadline monitor: {warning}");
        }
        Ok(DeadlineMonitor { shared, deadline_thread: Some(deadline_thread), heartbeat, scheduling })
    }
}

const PLANNER_UNKNOWN: u8 = 0;
const PLANNER_ALIVE: u8 = 1;
const PLANNER_DEAD: u8 = 2;

/// Deviations one monitor watches at once unless [`MonitorBuilder::capacity`] says otherwise:
/// a robot has a handful in flight; the deadline thread scans them all on each wake-up
/// (256 atomic loads, well under a microsecond).
pub const DEFAULT_CAPACITY: usize = 256;

/// One watched deviation. The deadline thread only reads slots and moves them from
/// `WATCHING` to `FIRED` by compare-and-swap; it takes no lock a caller can hold, so a caller
/// preempted by a CPU hog in the middle of [`DeadlineMonitor::watch`] cannot delay a firing.
#[derive(Debug, Default)]
struct Slot {
    /// `generation << 8 | tag`. The generation changes each time the slot is freed, so a
    /// compare-and-swap against an earlier incarnation fails.
    word: AtomicU64,
    request_id: AtomicU64,
    deadline_ns: AtomicU64,
}

const FREE: u64 = 0;
const WATCHING: u64 = 1;
/// The deadline thread fired it (deadline passed, or the monitor shut down).
const FIRED: u64 = 2;
/// A caller settled it with a stop (unusable answer, failed request).
const STOPPED: u64 = 3;

fn tag(word: u64) -> u64 {
    word & 0xff
}

fn retagged(word: u64, tag: u64) -> u64 {
    (word & !0xff) | tag
}

fn freed(word: u64) -> u64 {
    (word & !0xff).wrapping_add(0x100) | FREE
}

#[derive(Debug)]
struct Shared {
    slots: Box<[Slot]>,
    /// Serialises the callers (slot allocation, lookups); the deadline thread never takes it.
    callers: Mutex<Callers>,
    /// Stops decided on a caller's thread, for the deadline thread to run.
    immediate: mpsc::Sender<StopReason>,
    stopping: AtomicBool,
    planner: AtomicU8,
}

/// What only callers touch.
#[derive(Debug, Default)]
struct Callers {
    /// Deviations whose stop fired and whose slot was reused (most recent last, bounded), to
    /// tell "too late" from "never watched".
    fired: VecDeque<RequestId>,
}

const FIRED_MEMORY: usize = 256;

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Callers> {
        // Callers keep the slots consistent across a panic (no callback runs under the lock).
        self.callers.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The slot watching or remembering `id`, with its word. Call with the callers' lock.
    fn find(&self, id: RequestId) -> Option<(&Slot, u64)> {
        self.slots.iter().find_map(|slot| {
            let word = slot.word.load(Ordering::Acquire);
            (tag(word) != FREE && slot.request_id.load(Ordering::Relaxed) == id.0).then_some((slot, word))
        })
    }

    /// Frees the slots whose stop has fired, remembering their ids. Call with the callers' lock.
    fn reclaim(&self, callers: &mut Callers) {
        for slot in &self.slots {
            let word = slot.word.load(Ordering::Acquire);
            if matches!(tag(word), FIRED | STOPPED) {
                if callers.fired.len() >= FIRED_MEMORY {
                    callers.fired.pop_front();
                }
                callers.fired.push_back(RequestId(slot.request_id.load(Ordering::Relaxed)));
                // Only callers move a slot out of FIRED/STOPPED.
                slot.word.store(freed(word), Ordering::Release);
            }
        }
    }

    /// Moves `slot` from `word` (watching) to `next`; fails when the deadline thread fired it first.
    fn settle(slot: &Slot, word: u64, next: u64) -> bool {
        slot.word.compare_exchange(word, next, Ordering::AcqRel, Ordering::Acquire).is_ok()
    }
}

fn run_callback(what: &str, f: impl FnOnce()) {
    if catch_unwind(AssertUnwindSafe(f)).is_err() {
        error!("the deadline monitor's {what} panicked; the monitor keeps watching");
    }
}

/// Stops first, logs after: the log takes the output stream's lock, which another thread may hold.
fn fire(stop_action: &StopFn, reason: StopReason) {
    let logged = reason.clone();
    run_callback("stop action", || stop_action(reason));
    warn!(reason = ?logged, "fail-safe: stopped the robot");
}

fn deadline_loop(shared: &Shared, immediate: &mpsc::Receiver<StopReason>, stop_action: &StopFn) {
    // Wake up on time: the default 50 µs timer slack would add up to 50 µs to every firing.
    let _ = rustix::thread::set_current_timer_slack(core::num::NonZeroU64::new(1));
    loop {
        let now = MonoTime::now();
        let stopping = shared.stopping.load(Ordering::Acquire);
        let mut earliest: Option<u64> = None;
        for slot in &shared.slots {
            let word = slot.word.load(Ordering::Acquire);
            if tag(word) != WATCHING {
                continue;
            }
            let deadline = MonoTime::from_nanos(slot.deadline_ns.load(Ordering::Relaxed));
            let request_id = RequestId(slot.request_id.load(Ordering::Relaxed));
            if deadline > now && !stopping {
                earliest = Some(earliest.map_or(deadline.as_nanos(), |e| e.min(deadline.as_nanos())));
            } else if Shared::settle(slot, word, retagged(word, FIRED)) {
                // Exactly once: a caller settling this slot at the same time fails its swap.
                let reason = if deadline <= now {
                    StopReason::DeadlineMissed { request_id, deadline, fired_at: now }
                } else {
                    StopReason::MonitorShutdown { request_id }
                };
                fire(stop_action, reason);
            }
        }
        while let Ok(reason) = immediate.try_recv() {
            fire(stop_action, reason);
        }
        if stopping {
            return;
        }
        // Callers unpark this thread after every change; a wake-up before the park is kept.
        match earliest {
            Some(deadline) => std::thread::park_timeout(MonoTime::from_nanos(deadline).remaining()),
            None => std::thread::park(),
        }
    }
}

/// The fail-safe deadline monitor; see the [module docs](self).
///
/// ```no_run
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// use tandem_client::{DeadlineMonitor, MonoTime, RequestId};
/// use std::time::Duration;
/// let monitor = DeadlineMonitor::builder(|reason| eprintln!("STOP: {reason:?}"))
///     .watch_planner_default("tandem")
///     .on_planner_dead(|why| eprintln!("planner dead: {why:?}"))
///     .start()?;
/// monitor.watch(RequestId(1), MonoTime::after(Duration::from_millis(5)))?;
/// // ... when the answer comes: monitor.plan_arrived(RequestId(1), &plan);
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct DeadlineMonitor {
    shared: Arc<Shared>,
    deadline_thread: Option<JoinHandle<()>>,
    heartbeat: Option<HeartbeatWatcher>,
    scheduling: Scheduling,
}

impl DeadlineMonitor {
    /// A monitor that calls `stop_action` for every missed deadline (no heartbeat watching).
    ///
    /// # Errors
    /// [`MonitorError::Spawn`] when its thread cannot start.
    pub fn new(stop_action: impl Fn(StopReason) + Send + 'static) -> Result<Self, MonitorError> {
        Self::builder(stop_action).start()
    }

    /// A builder, to add heartbeat watching.
    #[must_use]
    pub fn builder(stop_action: impl Fn(StopReason) + Send + 'static) -> MonitorBuilder {
        MonitorBuilder {
            stop_action: Box::new(stop_action),
            on_dead: None,
            on_alive: None,
            planner: None,
            thread_setup: None,
            realtime: Some(MONITOR_PRIORITY),
            capacity: DEFAULT_CAPACITY,
        }
    }

    /// How the deadline thread is scheduled (real-time unless refused or not asked for).
    pub fn scheduling(&self) -> &Scheduling {
        &self.scheduling
    }

    fn wake_deadline_thread(&self) {
        if let Some(thread) = &self.deadline_thread {
            thread.thread().unpark();
        }
    }

    /// Starts watching deviation `request_id`: unless a usable plan arrives first, the stop
    /// action fires once at `deadline` (at once if it has passed).
    ///
    /// # Errors
    /// [`MonitorError::DuplicateRequest`] when the id is already watched;
    /// [`MonitorError::Full`] when as many deviations as the capacity are in flight.
    pub fn watch(&self, request_id: RequestId, deadline: MonoTime) -> Result<(), MonitorError> {
        let mut callers = self.shared.lock();
        self.shared.reclaim(&mut callers);
        if self.shared.find(request_id).is_some() {
            return Err(MonitorError::DuplicateRequest { id: request_id });
        }
        callers.fired.retain(|&id| id != request_id);
        let free = self.shared.slots.iter().find_map(|slot| {
            let word = slot.word.load(Ordering::Acquire);
            (tag(word) == FREE).then_some((slot, word))
        });
        let Some((slot, word)) = free else {
            return Err(MonitorError::Full { capacity: self.shared.slots.len() });
        };
        slot.request_id.store(request_id.0, Ordering::Relaxed);
        slot.deadline_ns.store(deadline.as_nanos(), Ordering::Relaxed);
        slot.word.store(retagged(word, WATCHING), Ordering::Release);
        drop(callers);
        self.wake_deadline_thread();
        Ok(())
    }

    /// Watches `event` under `request_id` until its deadline.
    ///
    /// # Errors
    /// As [`DeadlineMonitor::watch`].
    pub fn watch_event(&self, request_id: RequestId, event: &DeviationEvent) -> Result<(), MonitorError> {
        self.watch(request_id, event.deadline())
    }

    /// Reports the answer to `request_id`. A usable plan (`ok`/`fallback`) strictly before the
    /// deadline settles the deviation; any other answer makes the stop action fire now.
    pub fn plan_arrived(&self, request_id: RequestId, plan: &BackupPlan) -> PlanVerdict {
        let now = MonoTime::now();
        let callers = self.shared.lock();
        let Some((slot, word)) = self.shared.find(request_id) else {
            return if callers.fired.contains(&request_id) { PlanVerdict::TooLate } else { PlanVerdict::NotWatched };
        };
        if tag(word) != WATCHING || now.as_nanos() >= slot.deadline_ns.load(Ordering::Relaxed) {
            // Fired, or the deadline thread fires it (it may be waking up right now).
            return PlanVerdict::TooLate;
        }
        if plan.status.is_usable() {
            return if Shared::settle(slot, word, freed(word)) { PlanVerdict::Accepted } else { PlanVerdict::TooLate };
        }
        if !Shared::settle(slot, word, retagged(word, STOPPED)) {
            return PlanVerdict::TooLate;
        }
        let _ = self.shared.immediate.send(StopReason::NoValidPlan { request_id, status: plan.status });
        drop(callers);
        self.wake_deadline_thread();
        PlanVerdict::Stopping
    }

    /// Reports that `request_id` failed without an answer (e.g. the client returned an
    /// error): the stop action fires now instead of at the deadline. Returns `false` when the
    /// request was not watched (already settled or fired).
    pub fn request_failed(&self, request_id: RequestId, error: impl core::fmt::Display) -> bool {
        let callers = self.shared.lock();
        let Some((slot, word)) = self.shared.find(request_id) else { return false };
        if tag(word) != WATCHING || !Shared::settle(slot, word, retagged(word, STOPPED)) {
            return false;
        }
        let _ = self.shared.immediate.send(StopReason::RequestFailed { request_id, error: error.to_string() });
        drop(callers);
        self.wake_deadline_thread();
        true
    }

    /// How many deviations are watched.
    #[must_use]
    pub fn in_flight(&self) -> usize {
        self.shared.slots.iter().filter(|slot| tag(slot.word.load(Ordering::Acquire)) == WATCHING).count()
    }

    /// The planner's state from its heartbeat: `Some(true)` alive, `Some(false)` dead, `None`
    /// not known yet (or heartbeats not watched).
    #[must_use]
    pub fn planner_alive(&self) -> Option<bool> {
        match self.shared.planner.load(Ordering::Acquire) {
            PLANNER_ALIVE => Some(true),
            PLANNER_DEAD => Some(false),
            _ => None,
        }
    }
}

impl Drop for DeadlineMonitor {
    /// Stops the threads. Deviations still in flight get [`StopReason::MonitorShutdown`]: a
    /// fail-safe that goes away must not leave the robot moving on a promise.
    fn drop(&mut self) {
        self.shared.stopping.store(true, Ordering::Release);
        self.wake_deadline_thread();
        if let Some(thread) = self.deadline_thread.take() {
            let _ = thread.join();
        }
        if let Some(heartbeat) = self.heartbeat.take() {
            heartbeat.stop();
        }
    }
}

#[derive(Debug)]
struct HeartbeatWatcher {
    stop: Arc<AtomicBool>,
    /// Wakes the watcher's own listener, and no other, to stop it.
    stop_notifier: Notifier<Ipc>,
    watcher_listener: u128,
    names: ServiceNames,
    thread: JoinHandle<()>,
}

impl HeartbeatWatcher {
    fn start(
        names: ServiceNames,
        timeout: Duration,
        on_dead: Option<DeadFn>,
        on_alive: Option<AliveFn>,
        shared: Arc<Shared>,
    ) -> Result<Self, MonitorError> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread_stop = Arc::clone(&stop);
        let thread_names = names.clone();
        let thread = std::thread::Builder::new()
            .name("tandem-heartbeat-watch".to_owned())
            .spawn(move || {
                let setup = (|| {
                    let node = create_node("tandem-monitor", false)?;
                    let service = event_service(&node, &thread_names.heartbeat)?;
                    let listener = listener(&service, &thread_names.heartbeat)?;
                    let stop_notifier = notifier(&service, &thread_names.heartbeat)?;
                    Ok::<_, TransportError>((node, listener, stop_notifier))
                })();
                let (node, listener) = match setup {
                    Ok((node, listener, stop_notifier)) => {
                        if ready_tx.send(Ok((stop_notifier, listener.id().value()))).is_err() {
                            return;
                        }
                        (node, listener)
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let watch = Watch { names: &thread_names, timeout, on_dead, on_alive, shared: &shared };
                watch.run(&node, &listener, &thread_stop);
            })
            .map_err(MonitorError::Spawn)?;
        match ready_rx.recv() {
            Ok(Ok((stop_notifier, watcher_listener))) => {
                Ok(Self { stop, stop_notifier, watcher_listener, names, thread })
            }
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e.into())
            }
            Err(_) => {
                let _ = thread.join();
                Err(MonitorError::Spawn(std::io::Error::other("the heartbeat watcher thread ended during setup")))
            }
        }
    }

    fn stop(self) {
        self.stop.store(true, Ordering::Release);
        match notify_listener(&self.stop_notifier, self.watcher_listener, event::MONITOR_STOP, &self.names.heartbeat) {
            Ok(true) => {}
            Ok(false) => warn!("the heartbeat watcher's listener is not connected; it stops at its next wake-up"),
            Err(e) => {
                warn!(error = %e, "cannot wake the heartbeat watcher; it stops at its next wake-up")
            }
        }
        let _ = self.thread.join();
    }
}

struct Watch<'a> {
    names: &'a ServiceNames,
    timeout: Duration,
    on_dead: Option<DeadFn>,
    on_alive: Option<AliveFn>,
    shared: &'a Shared,
}

impl Watch<'_> {
    fn run(&self, node: &Node<Ipc>, listener: &Listener<Ipc>, stop: &AtomicBool) {
        // The robot owns its signals: the WaitSet installs no handler.
        let waitset = match WaitSetBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>() {
            Ok(waitset) => waitset,
            Err(e) => {
                error!(error = ?e, "cannot create the heartbeat WaitSet; the planner is not watched");
                return;
            }
        };
        // Every event on the listener restarts the deadline; a missed beat wakes us.
        let guard = match waitset.attach_deadline(listener, self.timeout) {
            Ok(guard) => guard,
            Err(e) => {
                error!(error = ?e, "cannot attach the heartbeat to the WaitSet; the planner is not watched");
                return;
            }
        };
        let mut liveness = Liveness::new(Some(self.timeout), false);
        while !stop.load(Ordering::Acquire) {
            // Drain, judge, wait: a beat that lands after the drain wakes the wait at once.
            match wait_events(listener, Duration::ZERO, &self.names.heartbeat) {
                Ok(seen) => liveness.observe(seen),
                Err(e) => error!(error = %e, "reading the heartbeat failed"),
            }
            if stop.load(Ordering::Acquire) {
                break;
            }
            match liveness.verdict() {
                Some(why) => self.dead(node, why),
                None if liveness.seen_alive() => self.alive(),
                None => {}
            }
            // The WaitSet's deadline wakes us when a beat is overdue. It restarts on any event,
            // also one that is no beat (a cleaned-up peer's PEER_DEAD), so the silence's own end
            // bounds the wait too; once the planner is dead, look again every timeout.
            let wait = match liveness.silence_ends().map(MonoTime::remaining) {
                Some(left) if !left.is_zero() => left,
                _ => self.timeout,
            };
            let mut missed = false;
            let result = waitset.wait_and_process_once_with_timeout(
                |id| {
                    missed |= id.has_missed_deadline(&guard);
                    CallbackProgression::Continue
                },
                wait,
            );
            match result {
                Ok(_) if missed => debug!(planner = self.names.name(), "heartbeat deadline missed"),
                Ok(_) => {}
                Err(e) => {
                    error!(error = ?e, "heartbeat wait failed; retrying after the timeout");
                    std::thread::sleep(self.timeout);
                }
            }
        }
    }

    fn state(&self) -> u8 {
        self.shared.planner.load(Ordering::Acquire)
    }

    fn alive(&self) {
        if self.state() == PLANNER_ALIVE {
            return;
        }
        self.shared.planner.store(PLANNER_ALIVE, Ordering::Release);
        info!(planner = self.names.name(), "planner heartbeat seen");
        if let Some(f) = &self.on_alive {
            run_callback("planner-alive callback", f);
        }
    }

    fn dead(&self, node: &Node<Ipc>, why: PlannerGone) {
        if self.state() == PLANNER_DEAD {
            return;
        }
        if why != PlannerGone::ShutDown {
            // Free what a killed planner left behind, so clients see the disconnect.
            cleanup_dead_nodes(node);
        }
        self.shared.planner.store(PLANNER_DEAD, Ordering::Release);
        error!(planner = self.names.name(), ?why, "planner is dead");
        if let Some(f) = &self.on_dead {
            run_callback("planner-dead callback", || f(why));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::{Receiver, channel};

    fn monitor() -> (DeadlineMonitor, Receiver<(StopReason, MonoTime)>) {
        let (tx, rx) = channel();
        let m = DeadlineMonitor::new(move |r| {
            let _ = tx.send((r, MonoTime::now()));
        })
        .unwrap();
        (m, rx)
    }

    fn usable() -> BackupPlan {
        BackupPlan {
            waypoints: vec![(0.0, 0.0)],
            robot_path: vec![[2.2, 0.0]],
            ..BackupPlan::without_path(PlanStatus::Ok, None)
        }
    }

    #[test]
    fn fires_exactly_once_at_or_after_the_deadline_without_a_plan() {
        let (m, rx) = monitor();
        let deadline = MonoTime::after(Duration::from_millis(20));
        m.watch(RequestId(1), deadline).unwrap();
        let (reason, at) = rx.recv().unwrap();
        assert!(at >= deadline);
        match reason {
            StopReason::DeadlineMissed { request_id, deadline: d, fired_at } => {
                assert_eq!(request_id, RequestId(1));
                assert_eq!(d, deadline);
                assert!(fired_at >= deadline);
            }
            other => panic!("unexpected {other:?}"),
        }
        // A late plan does not undo the stop, and nothing fires again.
        assert_eq!(m.plan_arrived(RequestId(1), &usable()), PlanVerdict::TooLate);
        assert!(rx.recv_timeout(Duration::from_millis(50)).is_err());
        drop(m);
        assert!(rx.try_recv().is_err());
    }

    #[test]
    fn never_fires_when_a_usable_plan_arrives_in_time() {
        let (m, rx) = monitor();
        m.watch(RequestId(7), MonoTime::after(Duration::from_millis(200))).unwrap();
        assert_eq!(m.plan_arrived(RequestId(7), &usable()), PlanVerdict::Accepted);
        assert_eq!(m.in_flight(), 0);
        assert!(rx.recv_timeout(Duration::from_millis(300)).is_err());
        drop(m);
        assert!(rx.try_recv().is_err());
    }

    #[test]
    fn unusable_answer_stops_at_once() {
        let (m, rx) = monitor();
        m.watch(RequestId(2), MonoTime::after(Duration::from_secs(60))).unwrap();
        let verdict = m.plan_arrived(RequestId(2), &BackupPlan::without_path(PlanStatus::NoPlan, None));
        assert_eq!(verdict, PlanVerdict::Stopping);
        let (reason, _) = rx.recv().unwrap();
        assert_eq!(reason, StopReason::NoValidPlan { request_id: RequestId(2), status: PlanStatus::NoPlan });
        assert!(rx.recv_timeout(Duration::from_millis(50)).is_err());
    }

    #[test]
    fn many_deadlines_each_fire_once_in_order() {
        let (m, rx) = monitor();
        let base = MonoTime::after(Duration::from_millis(10));
        for i in (0..20u64).rev() {
            m.watch(RequestId(i), base.saturating_add(Duration::from_millis(i))).unwrap();
        }
        let mut fired = Vec::new();
        for _ in 0..20 {
            let (reason, at) = rx.recv().unwrap();
            if let StopReason::DeadlineMissed { deadline, .. } = reason {
                assert!(at >= deadline);
            }
            fired.push(reason.request_id().0);
        }
        let mut sorted = fired.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted, (0..20).collect::<Vec<_>>());
        assert!(rx.recv_timeout(Duration::from_millis(30)).is_err());
    }

    #[test]
    fn duplicate_watch_is_refused_and_unknown_plans_are_ignored() {
        let (m, _rx) = monitor();
        m.watch(RequestId(3), MonoTime::after(Duration::from_secs(60))).unwrap();
        assert!(matches!(
            m.watch(RequestId(3), MonoTime::after(Duration::from_secs(60))),
            Err(MonitorError::DuplicateRequest { .. })
        ));
        assert_eq!(m.plan_arrived(RequestId(99), &usable()), PlanVerdict::NotWatched);
    }

    #[test]
    fn dropping_the_monitor_stops_what_is_in_flight() {
        let (m, rx) = monitor();
        m.watch(RequestId(4), MonoTime::after(Duration::from_secs(60))).unwrap();
        drop(m);
        let (reason, _) = rx.recv().unwrap();
        assert_eq!(reason, StopReason::MonitorShutdown { request_id: RequestId(4) });
    }

    #[test]
    fn a_panicking_stop_action_does_not_kill_the_monitor() {
        let (tx, rx) = channel();
        let m = DeadlineMonitor::new(move |r| {
            if r.request_id() == RequestId(1) {
                panic!("boom");
            }
            let _ = tx.send(r);
        })
        .unwrap();
        m.watch(RequestId(1), MonoTime::after(Duration::from_millis(1))).unwrap();
        m.watch(RequestId(2), MonoTime::after(Duration::from_millis(30))).unwrap();
        assert_eq!(rx.recv().unwrap().request_id(), RequestId(2));
    }

    #[test]
    fn request_failure_stops_at_once() {
        let (m, rx) = monitor();
        m.watch(RequestId(5), MonoTime::after(Duration::from_secs(60))).unwrap();
        assert!(m.request_failed(RequestId(5), "planner gone"));
        assert!(!m.request_failed(RequestId(5), "again"));
        let (reason, _) = rx.recv().unwrap();
        assert!(matches!(reason, StopReason::RequestFailed { request_id: RequestId(5), .. }));
    }

    #[test]
    fn fires_while_a_caller_holds_the_callers_lock() {
        // A caller preempted inside `watch` holds this lock; the firing must not wait for it.
        let (m, rx) = monitor();
        m.watch(RequestId(6), MonoTime::after(Duration::from_millis(5))).unwrap();
        let held = m.shared.lock();
        let (reason, _) = rx.recv_timeout(Duration::from_secs(10)).expect("fired without the lock");
        assert_eq!(reason.request_id(), RequestId(6));
        drop(held);
    }

    #[test]
    fn a_full_table_refuses_and_fired_slots_are_reused() {
        let (tx, rx) = channel();
        let m = DeadlineMonitor::builder(move |r| {
            let _ = tx.send(r);
        })
        .capacity(2)
        .start()
        .unwrap();
        let later = MonoTime::after(Duration::from_secs(60));
        m.watch(RequestId(1), MonoTime::after(Duration::from_millis(1))).unwrap();
        m.watch(RequestId(2), later).unwrap();
        assert_eq!(rx.recv().unwrap().request_id(), RequestId(1));
        m.watch(RequestId(3), later).unwrap();
        assert!(matches!(m.watch(RequestId(4), later), Err(MonitorError::Full { capacity: 2 })));
        // The reused slot still knows request 1 fired.
        assert_eq!(m.plan_arrived(RequestId(1), &usable()), PlanVerdict::TooLate);
        assert_eq!(m.plan_arrived(RequestId(2), &usable()), PlanVerdict::Accepted);
        m.watch(RequestId(4), later).unwrap();
        assert_eq!(m.in_flight(), 2);
    }

    #[test]
    fn racing_plans_and_deadlines_settle_each_deviation_exactly_once() {
        let (tx, rx) = channel();
        let m = DeadlineMonitor::builder(move |r| {
            let _ = tx.send(r.request_id());
        })
        .capacity(64)
        .start()
        .unwrap();
        let verdicts: Vec<(RequestId, PlanVerdict)> = std::thread::scope(|scope| {
            let m = &m;
            let handles: Vec<_> = (0..4u64)
                .map(|t| {
                    scope.spawn(move || {
                        (0..300u64)
                            .map(|k| {
                                let id = RequestId(t * 1000 + k);
                                // Deadlines of 0–300 µs, plans answered around them.
                                m.watch(id, MonoTime::after(Duration::from_micros(k % 7 * 50))).unwrap();
                                std::thread::sleep(Duration::from_micros(k % 5 * 40));
                                (id, m.plan_arrived(id, &usable()))
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles.into_iter().flat_map(|h| h.join().unwrap()).collect()
        });
        drop(m);
        let mut fired: Vec<RequestId> = rx.iter().collect();
        fired.sort_unstable_by_key(|id| id.0);
        let before = fired.len();
        fired.dedup();
        assert_eq!(fired.len(), before, "a deviation fired twice");
        for (id, verdict) in verdicts {
            let was_fired = fired.binary_search_by_key(&id.0, |f| f.0).is_ok();
            match verdict {
                PlanVerdict::Accepted => assert!(!was_fired, "{id} accepted and fired"),
                PlanVerdict::TooLate => assert!(was_fired, "{id} too late but never fired"),
                other => panic!("{id}: unexpected {other:?}"),
            }
        }
    }
}
