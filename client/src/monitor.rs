//! The fail-safe: for every deviation in flight, either a valid plan arrives before the
//! deadline or the robot is told to stop — exactly once, at the deadline.
//!
//! The [`DeadlineMonitor`] does not trust the planner, the transport or the client code: it
//! has its own thread that sleeps (on a condition variable, never spinning) until the earliest
//! deadline it watches and fires the stop action for every deadline that passes without
//! [`DeadlineMonitor::plan_arrived`] having seen a usable plan. It therefore fires whether the
//! planner answered too late, crashed, hangs, or never existed.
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
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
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
        let shared = Arc::new(Shared {
            state: Mutex::new(State::default()),
            wake: Condvar::new(),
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
                deadline_loop(&thread_shared, &stop_action);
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

#[derive(Debug)]
struct Shared {
    state: Mutex<State>,
    wake: Condvar,
    planner: AtomicU8,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // The state stays consistent across a panic (callbacks run outside the lock).
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

#[derive(Debug, Default)]
struct State {
    watched: Vec<(RequestId, MonoTime)>,
    /// Stops to fire now, decided outside the monitor thread.
    immediate: Vec<StopReason>,
    /// Deviations the stop action fired for (most recent last, bounded), to tell "too late"
    /// from "never watched".
    fired: Vec<RequestId>,
    stopping: bool,
}

const FIRED_MEMORY: usize = 256;

impl State {
    fn remember_fired(&mut self, id: RequestId) {
        if self.fired.len() >= FIRED_MEMORY {
            self.fired.remove(0);
        }
        self.fired.push(id);
    }
}

fn run_callback(what: &str, f: impl FnOnce()) {
    if catch_unwind(AssertUnwindSafe(f)).is_err() {
        error!("the deadline monitor's {what} panicked; the monitor keeps watching");
    }
}

fn deadline_loop(shared: &Shared, stop_action: &StopFn) {
    // Wake up on time: the default 50 µs timer slack would add up to 50 µs to every firing.
    let _ = rustix::thread::set_current_timer_slack(core::num::NonZeroU64::new(1));
    let mut state = shared.lock();
    loop {
        let now = MonoTime::now();
        let mut due: Vec<StopReason> = core::mem::take(&mut state.immediate);
        let mut i = 0;
        while let Some(&(request_id, deadline)) = state.watched.get(i) {
            if deadline <= now {
                state.watched.swap_remove(i);
                state.remember_fired(request_id);
                due.push(StopReason::DeadlineMissed { request_id, deadline, fired_at: now });
            } else {
                i += 1;
            }
        }
        if state.stopping {
            for (request_id, _) in state.watched.drain(..) {
                due.push(StopReason::MonitorShutdown { request_id });
            }
        }
        if !due.is_empty() {
            drop(state);
            for reason in due {
                warn!(?reason, "fail-safe: stopping the robot");
                run_callback("stop action", || stop_action(reason));
            }
            state = shared.lock();
            continue;
        }
        if state.stopping {
            return;
        }
        state = match state.watched.iter().map(|&(_, d)| d).min() {
            Some(earliest) => {
                let wait = earliest.remaining();
                shared.wake.wait_timeout(state, wait).unwrap_or_else(PoisonError::into_inner).0
            }
            None => shared.wake.wait(state).unwrap_or_else(PoisonError::into_inner),
        };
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
        }
    }

    /// How the deadline thread is scheduled (real-time unless refused or not asked for).
    pub fn scheduling(&self) -> &Scheduling {
        &self.scheduling
    }

    /// Starts watching deviation `request_id`: unless a usable plan arrives first, the stop
    /// action fires once at `deadline` (at once if it has passed).
    ///
    /// # Errors
    /// [`MonitorError::DuplicateRequest`] when the id is already watched.
    pub fn watch(&self, request_id: RequestId, deadline: MonoTime) -> Result<(), MonitorError> {
        let mut state = self.shared.lock();
        if state.watched.iter().any(|&(id, _)| id == request_id) {
            return Err(MonitorError::DuplicateRequest { id: request_id });
        }
        state.fired.retain(|&id| id != request_id);
        state.watched.push((request_id, deadline));
        drop(state);
        self.shared.wake.notify_one();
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
        let mut state = self.shared.lock();
        let Some(index) = state.watched.iter().position(|&(id, _)| id == request_id) else {
            return if state.fired.contains(&request_id) { PlanVerdict::TooLate } else { PlanVerdict::NotWatched };
        };
        let deadline = state.watched.get(index).map_or(now, |&(_, d)| d);
        if now >= deadline {
            // The monitor thread fires it (it may be waking up right now).
            return PlanVerdict::TooLate;
        }
        state.watched.swap_remove(index);
        if plan.status.is_usable() {
            return PlanVerdict::Accepted;
        }
        state.remember_fired(request_id);
        state.immediate.push(StopReason::NoValidPlan { request_id, status: plan.status });
        drop(state);
        self.shared.wake.notify_one();
        PlanVerdict::Stopping
    }

    /// Reports that `request_id` failed without an answer (e.g. the client returned an
    /// error): the stop action fires now instead of at the deadline. Returns `false` when the
    /// request was not watched (already settled or fired).
    pub fn request_failed(&self, request_id: RequestId, error: impl core::fmt::Display) -> bool {
        let mut state = self.shared.lock();
        let Some(index) = state.watched.iter().position(|&(id, _)| id == request_id) else {
            return false;
        };
        state.watched.swap_remove(index);
        state.remember_fired(request_id);
        state.immediate.push(StopReason::RequestFailed { request_id, error: error.to_string() });
        drop(state);
        self.shared.wake.notify_one();
        true
    }

    /// How many deviations are watched.
    #[must_use]
    pub fn in_flight(&self) -> usize {
        self.shared.lock().watched.len()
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
        self.shared.lock().stopping = true;
        self.shared.wake.notify_all();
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
}
