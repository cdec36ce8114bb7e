//! The band: what the masks and the query-time search leave open, resolved by the band's
//! exact depth-first search and the query-time proofs, taking turns on this thread or
//! racing on two ([`super::SweepOptions::parallel_proofs`]). The module docs of [`super`]
//! say in which order and why.

use super::depth_first::{FINE_RESOLUTION, Tier};
use super::proofs::{self, Proof, Prover};
use super::{Levels, NoPlanReason, PlanOutcome, Search, Sweep, Work, and, grow1};
use crate::deviation::Deviation;
use crate::prepared::BinMask;
use std::sync::Arc;
use std::sync::atomic::Ordering;

/// Exact steps a band search checks before it pauses for the next proof.
const BAND_PROBE_CHECKS: u64 = 1000;

/// Exact steps the band takes before the refined proof where the query-time search found no
/// certified first step (a start nearer the walls than its bounds can certify, which exact
/// checks often plan in a few steps). Of the bench's 200 deviations, 13 band plans and 2
/// refined proofs start so. Taking the refined proof first, 5 of those plans cost 0.8–1.7 M
/// instructions; with 30 exact steps first they cost 0.3–0.6 M. Of the rest, one plan pays
/// 13 % more and one proof 62 % more (0.59 → 0.95 M). With 100 steps that proof paid 2.6×
/// and a sixth plan gained; with 300, 7.8× and nine gained (callgrind, `sweep_classes`).
const STEPS_FIRST_CHECKS: u64 = 30;

/// Where the proofs take their turns in the band's search.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Turns {
    /// Nowhere: they run on a thread of their own.
    Never,
    /// The sharp proof after the first `BAND_PROBE_CHECKS` steps, the fine one at the end.
    AfterProbe,
    /// The sharp proof before the first step, the fine one at the end.
    SharpFirst,
    /// The fine one at the end (the sharp one ran at the refinement's pause).
    FineOnly,
    /// The refined proof after the first `STEPS_FIRST_CHECKS` steps, the sharp one after
    /// `BAND_PROBE_CHECKS`, the fine one at the end: where the query-time search found no
    /// certified first step, so that the refined proof has not run yet.
    StepsFirst,
}

/// One stretch of the band's exact search: its lattice (`resolution` elements a bin), at most
/// `checks` exact steps (`None`: what the budget leaves), whether it resumes the stretch
/// before, and the proof that follows where it ends without a plan, in time.
#[derive(Debug, Clone, Copy)]
struct Stretch {
    resolution: usize,
    checks: Option<u64>,
    resume: bool,
    then: Option<Proof>,
}

impl Turns {
    /// The band's stretches in order: the bin centres in one or two probes and the rest,
    /// then the finer lattice.
    fn stretches(self) -> &'static [Stretch] {
        const fn centres(checks: Option<u64>, resume: bool, then: Option<Proof>) -> Stretch {
            Stretch { resolution: 1, checks, resume, then }
        }
        const REST: Stretch = centres(None, true, None);
        const FINER: Stretch = Stretch { resolution: FINE_RESOLUTION, checks: None, resume: false, then: None };
        const AFTER_PROBE: &[Stretch] = &[centres(Some(BAND_PROBE_CHECKS), false, Some(Proof::Sharp)), REST, FINER];
        const STEPS_FIRST: &[Stretch] = &[
            centres(Some(STEPS_FIRST_CHECKS), false, Some(Proof::Refined)),
            centres(Some(BAND_PROBE_CHECKS - STEPS_FIRST_CHECKS), true, Some(Proof::Sharp)),
            REST,
            FINER,
        ];
        const PLAIN: &[Stretch] = &[centres(Some(BAND_PROBE_CHECKS), false, None), REST, FINER];
        match self {
            Turns::AfterProbe => AFTER_PROBE,
            Turns::StepsFirst => STEPS_FIRST,
            Turns::Never | Turns::SharpFirst | Turns::FineOnly => PLAIN,
        }
    }
}

/// Where the refined proof's reachable set narrows to this many bins or fewer at some level,
/// the sharp proof goes before the band's exact steps instead of after the first
/// `BAND_PROBE_CHECKS` of them. Of the band solves of the bench's deviations on six of the
/// shared maps, 7 narrowed to one bin and the sharp proof decided all 7; of the 135 others,
/// 122 had plans (119 on the bin centres) and 11 the sharp proof. Soak (README): answers over
/// 2 ms 468 → 376 at 1 bin, but 495 at 2 bins, where 8 of 24 such solves had plans and paid
/// for the proof first.
const SHARP_FIRST_BINS: usize = 1;

impl proofs::ProofRun {
    /// Whether the sharp proof goes next: this proof's set narrowed to `SHARP_FIRST_BINS`.
    fn sharp_next(&self) -> bool {
        self.narrowest <= SHARP_FIRST_BINS
    }
}

/// How the band's resolution ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum BandEnd {
    /// A plan (in the sweep's `bins`).
    Found,
    /// No passage, by this proof.
    Proven(Proof),
    /// Neither, for this reason.
    Ended(NoPlanReason),
}

/// The query-time proofs taken where the refinement's search paused (`REFINED_PAUSE`).
#[derive(Debug, Clone, Copy)]
pub(super) struct EarlyProofs {
    refined: proofs::ProofRun,
    /// Whether the sharp proof ran too.
    sharp: bool,
    /// The proof that decided, if one did.
    pub(super) proven: Option<Proof>,
}

impl Sweep<'_> {
    /// The proofs at the refinement's pause: the refined one, and the sharp one too where
    /// the refined one's set narrows to `SHARP_FIRST_BINS` (as the band would take them
    /// first); each narrows the searches after it. Kept in `work.early`, so that none runs
    /// twice in a solve.
    pub(super) fn early_proofs(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        work: &mut Work,
    ) -> EarlyProofs {
        let refined = self.proof_narrowing(deviation, lv, search, Proof::Refined, work);
        let mut early = EarlyProofs { refined, sharp: false, proven: refined.proven.then_some(Proof::Refined) };
        if !refined.proven && self.options.resolve_band && refined.sharp_next() {
            early.sharp = true;
            if self.proof_narrowing(deviation, lv, search, Proof::Sharp, work).proven {
                early.proven = Some(Proof::Sharp);
            }
        }
        work.early = Some(early);
        early
    }

    /// What the masks and the query-time search leave open: the query-time proofs against
    /// the band's exact search for a plan. With [`super::SweepOptions::parallel_proofs`] the
    /// proofs run on a thread of their own and the side that decides first stops the other;
    /// otherwise they take turns (the refined proof, the bin centres up to
    /// `BAND_PROBE_CHECKS` steps, the sharp proof — first, where the refined proof's set
    /// narrowed to `SHARP_FIRST_BINS` — the rest of the bin centres, the finer lattice, the
    /// fine proof; where the search found no certified first step, the first
    /// `STEPS_FIRST_CHECKS` steps before the refined proof). The answer is the same either
    /// way (a valid plan and a proof cannot both exist, and the time budget aside each side's
    /// result is its own), and so is a proof's `reach_s`: how far the masks and the
    /// query-time search got.
    pub(super) fn resolve(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        reach_s: f64,
        work: &mut Work,
    ) -> PlanOutcome {
        self.stop.store(false, Ordering::Relaxed);
        let early = work.early.and_then(|e| e.proven).map(BandEnd::Proven);
        let raced = if early.is_none() && self.options.resolve_band && self.options.parallel_proofs {
            self.race(deviation, lv, search, work)
        } else {
            None
        };
        match early.or(raced).unwrap_or_else(|| self.take_turns(deviation, lv, search, work)) {
            BandEnd::Found => {
                self.counters.band_needed += 1;
                self.band_plan(deviation, lv, work)
            }
            BandEnd::Proven(proof) => {
                // (The refined proof decides before the band is needed.)
                self.counters.band_needed += u64::from(proof != Proof::Refined);
                self.counters.no_passage += 1;
                self.counters.refined_no_passage += 1;
                PlanOutcome::NoPassage { reach_s }
            }
            BandEnd::Ended(reason) => {
                self.counters.band_needed += 1;
                match reason {
                    NoPlanReason::Undecided => self.counters.band_undecided += 1,
                    _ => self.counters.band_budget += 1,
                }
                PlanOutcome::NoPlan { reason }
            }
        }
    }

    /// The query-time proofs on a second thread while this one searches the band; `None`
    /// when no thread could be started.
    fn race(&mut self, deviation: &Deviation, lv: &Levels, search: &Search, work: &mut Work) -> Option<BandEnd> {
        // Not borrowed from `self`, which the band's search mutates.
        let (stop, prepared) = (Arc::clone(&self.stop), self.prepared.clone());
        let k = self.checker.system().max_turn_rate;
        let prover = Prover { prepared: prepared.get(), deviation, k, search: *search, stop: &stop };
        // (The proofs taken at the refinement's pause are not taken again.)
        let done = work.early.map_or(0, |e| 1 + usize::from(e.sharp));
        let within = self.outer_sets.clone();
        std::thread::scope(|scope| {
            let proofs = std::thread::Builder::new().name("sweep-proofs".into()).spawn_scoped(scope, || {
                let found = prover.first_proof(done, within);
                if found.1.is_some() {
                    prover.stop.store(true, Ordering::Relaxed);
                }
                found
            });
            let proofs = proofs.ok()?;
            work.band_used = true;
            let band = self.band(deviation, lv, search, work, Turns::Never);
            if band == BandEnd::Found {
                // No proof can succeed now: stop looking for one.
                stop.store(true, Ordering::Relaxed);
            }
            // (A proof thread that panicked proved nothing.)
            let (levels, proof) = proofs.join().unwrap_or((0, None));
            work.iterations += levels;
            // The next search of this sweep starts unstopped.
            stop.store(false, Ordering::Relaxed);
            // A plan is valid by construction and a proof sound: never both.
            debug_assert!(band != BandEnd::Found || proof.is_none(), "a plan and a proof of {deviation:?}");
            Some(match proof {
                Some(proof) if band != BandEnd::Found => BandEnd::Proven(proof),
                _ => band,
            })
        })
    }

    /// The query-time proofs and the band's search taking turns on this thread.
    fn take_turns(&mut self, deviation: &Deviation, lv: &Levels, search: &Search, work: &mut Work) -> BandEnd {
        if work.stuck_at_start && work.early.is_none() && self.options.resolve_band {
            work.band_used = true;
            return self.band(deviation, lv, search, work, Turns::StepsFirst);
        }
        let refined = match work.early {
            Some(early) => early.refined,
            None => self.proof_narrowing(deviation, lv, search, Proof::Refined, work),
        };
        if refined.proven {
            return BandEnd::Proven(Proof::Refined);
        }
        if !self.options.resolve_band {
            return BandEnd::Ended(NoPlanReason::Undecided);
        }
        work.band_used = true;
        let turns = if work.early.is_some_and(|e| e.sharp) {
            Turns::FineOnly
        } else if refined.sharp_next() {
            Turns::SharpFirst
        } else {
            Turns::AfterProbe
        };
        self.band(deviation, lv, search, work, turns)
    }

    /// The band's exact search, along the middle of the corridor the masks leave: the bin
    /// centres first, pausing after `BAND_PROBE_CHECKS` steps (most band plans need fewer),
    /// then the rest of them, then (where they have no plan) the finer lattice; the proofs
    /// take their `turns` in between.
    fn band(&mut self, deviation: &Deviation, lv: &Levels, search: &Search, work: &mut Work, turns: Turns) -> BandEnd {
        // (Only `solve` gets here, with no prediction to follow.)
        self.keep_to_corridor(lv);
        let end = self.band_stretches(deviation, lv, search, work, turns);
        self.preferred.clear();
        end
    }

    /// [`Self::band`]'s stretches and the proofs' turns between them.
    fn band_stretches(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        work: &mut Work,
        turns: Turns,
    ) -> BandEnd {
        let take_turn = |sweep: &mut Self, proof: Proof, work: &mut Work| {
            sweep.proof_narrowing(deviation, lv, search, proof, work).proven
        };
        let mut sharp_taken = turns == Turns::SharpFirst;
        if sharp_taken && take_turn(self, Proof::Sharp, work) {
            return BandEnd::Proven(Proof::Sharp);
        }
        let mut ended = NoPlanReason::Undecided;
        for stretch in turns.stretches() {
            let left = self.options.max_band_checks.saturating_sub(work.band_edges);
            let checks = stretch.checks.map_or(left, |c| left.min(c));
            let go_on =
                if stretch.resume { ended == NoPlanReason::IterationBudget } else { ended == NoPlanReason::Undecided };
            if !go_on || checks == 0 {
                continue;
            }
            let tier = Tier::Exact { checks, resolution: stretch.resolution, resume: stretch.resume };
            ended = match self.depth_first(deviation, lv, tier, search, work) {
                Ok(()) => return BandEnd::Found,
                Err(end) => end.reason,
            };
            if ended == NoPlanReason::TimeBudget {
                break;
            }
            match stretch.then {
                Some(Proof::Refined) => {
                    let refined = self.proof_narrowing(deviation, lv, search, Proof::Refined, work);
                    if refined.proven {
                        return BandEnd::Proven(Proof::Refined);
                    }
                    // The sharp proof at once where the set is narrow (as in `take_turns`), or
                    // where the bin centres are done (as after a probe).
                    if refined.sharp_next() || ended == NoPlanReason::Undecided {
                        sharp_taken = true;
                        if take_turn(self, Proof::Sharp, work) {
                            return BandEnd::Proven(Proof::Sharp);
                        }
                    }
                }
                Some(Proof::Sharp) if !sharp_taken => {
                    sharp_taken = true;
                    if take_turn(self, Proof::Sharp, work) {
                        return BandEnd::Proven(Proof::Sharp);
                    }
                }
                _ => {}
            }
        }
        if turns != Turns::Never && ended != NoPlanReason::TimeBudget && take_turn(self, Proof::Fine, work) {
            return BandEnd::Proven(Proof::Fine);
        }
        BandEnd::Ended(ended)
    }

    /// Runs one query-time proof; where it proves nothing, its sets narrow the searches and
    /// the proofs after it ([`Self::narrow_goal_side`], [`Prover::run`]).
    fn proof_narrowing(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        proof: Proof,
        work: &mut Work,
    ) -> proofs::ProofRun {
        let mut sets = Vec::new();
        let run = self.prover(deviation, search).run(proof, &self.outer_sets, &mut sets);
        work.iterations += run.levels;
        if !sets.is_empty() {
            self.narrow_goal_side(lv, &sets);
            self.outer_sets = sets;
        }
        run
    }

    /// Narrows the depth-first searches' goal side by an outer propagation that proved
    /// nothing, `controllable` its backward-controllable sets B_j per outer level
    /// (s_j = j·S/N, N + 1 of them). A valid plan's orientation lies in a bin of B_j at s_j
    /// and moves less than a bin between outer levels, so at an inner level
    /// s ∈ [s_j, s_{j+1}] it lies in a bin of grow₁(B_j) ∩ grow₁(B_{j+1}): the searches,
    /// which only look for plans, need not enter any other state (`tests/tests/sweep.rs`
    /// checks that the decisions stay the same).
    fn narrow_goal_side(&mut self, lv: &Levels, controllable: &[BinMask]) {
        self.goal_side(lv);
        let last = controllable.len() - 1;
        let ds = lv.length / last as f64;
        for i in 1..=lv.n {
            let s = lv.s(i);
            let allowed = if i == lv.n {
                controllable[last]
            } else {
                let j = ((s / ds).floor().max(0.0) as usize).min(last - 1);
                and(grow1(controllable[j]), grow1(controllable[j + 1]))
            };
            self.goal_side[i] = and(self.goal_side[i], allowed);
        }
    }

    /// The plan the band found (in `bins`).
    fn band_plan(&mut self, deviation: &Deviation, lv: &Levels, work: &mut Work) -> PlanOutcome {
        self.counters.band_found += 1;
        // The 1 mm checker certifies a positive clearance between samples, no more.
        work.min_clearance = 0.0f64.min(work.human_clearance);
        PlanOutcome::Found(self.plan(deviation, lv))
    }
}
