//! Statuses, reasons and planner names: one enum each, with the byte code it travels as on
//! the wire, the snake_case name plan JSON and the CLI use ([`fmt::Display`], [`FromStr`],
//! serde), and nothing else.
//!
//! Codes start at 1; 0 always means "unset", so a zeroed payload never passes for a valid one.

use core::fmt;
use core::str::FromStr;
use serde::{Deserialize, Serialize};

/// A byte that stands for no value of its enum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} code {code} on the wire")]
pub struct UnknownCode {
    /// Which field: `status`, `planner`, `planner preference`, `error reason`.
    pub what: &'static str,
    /// The byte.
    pub code: u8,
}

/// A name that stands for no value of its enum.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{name}` (expected one of: {expected})")]
pub struct UnknownName {
    /// Which kind of name.
    pub what: &'static str,
    /// The name given.
    pub name: String,
    /// The names that exist, comma-separated.
    pub expected: &'static str,
}

macro_rules! vocabulary_enum {
    (
        $(#[$meta:meta])*
        $name:ident, $what:literal { $( $(#[$vmeta:meta])* $variant:ident = $code:literal, $text:literal ),+ $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        pub enum $name {
            $( $(#[$vmeta])* $variant ),+
        }

        impl $name {
            /// Every value, in code order.
            pub const ALL: &'static [Self] = &[$( Self::$variant ),+];

            /// The byte that stands for this value on the wire.
            #[must_use]
            pub const fn code(self) -> u8 {
                match self { $( Self::$variant => $code ),+ }
            }

            /// The value a wire byte stands for.
            ///
            /// # Errors
            /// [`UnknownCode`] for a byte with no meaning.
            pub const fn from_code(code: u8) -> Result<Self, UnknownCode> {
                match code {
                    $( $code => Ok(Self::$variant), )+
                    _ => Err(UnknownCode { what: $what, code }),
                }
            }

            /// The snake_case name, as plan JSON and the CLI write it.
            #[must_use]
            pub const fn name(self) -> &'static str {
                match self { $( Self::$variant => $text ),+ }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }

        impl FromStr for $name {
            type Err = UnknownName;

            fn from_str(s: &str) -> Result<Self, UnknownName> {
                match s {
                    $( $text => Ok(Self::$variant), )+
                    _ => Err(UnknownName { what: $what, name: s.to_owned(), expected: concat!($( $text, " " ),+) }),
                }
            }
        }
    };
}

vocabulary_enum! {
    /// The outcome of a request (SPEC §10). Only [`PlanStatus::Ok`] and
    /// [`PlanStatus::Fallback`] carry a plan the robot may follow.
    PlanStatus, "status" {
        /// A valid plan from the requested (or default) planner.
        Ok = 1, "ok",
        /// A valid plan, found by the fallback planner (plain RRT).
        Fallback = 2, "fallback",
        /// The start or the human's own path is blocked: no valid plan exists.
        Infeasible = 3, "infeasible",
        /// Nothing found within the budget.
        NoPlan = 4, "no_plan",
        /// The request was refused; the reason says why.
        BadRequest = 5, "bad_request",
    }
}

impl PlanStatus {
    /// Whether a plan with this status may be followed (`ok` or `fallback`).
    #[must_use]
    pub const fn is_usable(self) -> bool {
        matches!(self, Self::Ok | Self::Fallback)
    }
}

vocabulary_enum! {
    /// A planner: the one name for it everywhere (requests, plans, the CLI, statistics).
    Planner, "planner" {
        /// Plain RRT in (s, θ) (SPEC §7), the paper's baseline and the service's fallback.
        Rrt = 1, "rrt",
        /// GuidanceNet-guided RRT (SPEC §7), the paper's method.
        Guided = 2, "guided",
        /// Dynamic programming over a fine (s, θ) lattice: the yardstick, with no time bound.
        Lattice = 3, "lattice",
        /// Forward reachability over a prepared map (`tandem_core::planner::sweep`): a valid
        /// plan or a proof that none exists, in microseconds.
        Sweep = 4, "sweep",
    }
}

vocabulary_enum! {
    /// Why a request was refused (with `bad_request`) or why no plan can exist (with
    /// `infeasible`: `start_blocked`, `path_blocked`, `no_passage`, SPEC §10).
    ErrorReason, "error reason" {
        /// The human path had no point.
        EmptyPath = 1, "empty_path",
        /// The human path was longer than [`crate::MAX_PATH_POINTS`].
        PathTooLong = 2, "path_too_long",
        /// A number was NaN or infinite.
        NonFinite = 3, "non_finite",
        /// No deadline was given.
        MissingDeadline = 4, "missing_deadline",
        /// A code byte had no meaning.
        UnknownCode = 5, "unknown_code",
        /// The deadline had already passed when the request was read.
        DeadlinePassed = 6, "deadline_passed",
        /// The service had too much work to take the request.
        Overloaded = 7, "overloaded",
        /// The service failed internally.
        Internal = 8, "internal",
        /// The request names something the service does not have (e.g. a planner).
        Unsupported = 9, "unsupported",
        /// The human path had one point: a deviation needs a start and at least one more.
        TooFewPoints = 10, "too_few_points",
        /// Infeasible: q0 itself is not free.
        StartBlocked = 11, "start_blocked",
        /// Infeasible: the human's own disc hits an obstacle along the path.
        PathBlocked = 12, "path_blocked",
        /// Infeasible: start and human path are free, but no orientation profile passes.
        NoPassage = 13, "no_passage",
        /// A finite number outside the range a deviation may have (coordinates, θ0).
        OutOfRange = 14, "out_of_range",
        /// The human path is shorter than a millimetre.
        ZeroLength = 15, "zero_length",
        /// A reserved byte that must be zero was not.
        ReservedNotZero = 16, "reserved_not_zero",
        /// The deadline (or the budget hint) leaves less time than the service needs to plan
        /// and answer: refused at once, so the client's fail-safe can act.
        DeadlineTooShort = 17, "deadline_too_short",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_codes_and_serde_agree() {
        for &s in PlanStatus::ALL {
            assert_eq!(PlanStatus::from_code(s.code()), Ok(s));
            assert_eq!(s.name().parse::<PlanStatus>(), Ok(s));
            assert_eq!(serde_json::to_string(&s).unwrap(), format!("\"{s}\""));
        }
        for &p in Planner::ALL {
            assert_eq!(Planner::from_code(p.code()), Ok(p));
            assert_eq!(p.name().parse::<Planner>(), Ok(p));
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{p}\""));
        }
        for &r in ErrorReason::ALL {
            assert_eq!(ErrorReason::from_code(r.code()), Ok(r));
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{r}\""));
        }
    }

    #[test]
    fn unknown_names_and_codes_are_typed_errors() {
        assert_eq!(Planner::from_code(0), Err(UnknownCode { what: "planner", code: 0 }));
        let e = "rtt".parse::<Planner>().unwrap_err();
        assert_eq!(e.name, "rtt");
        assert!(e.to_string().contains("rrt guided lattice"), "{e}");
    }
}
