//! Render jobs' states at each cloud, and the one function per cloud that
//! says which change of state is allowed. Wherever a job is kept (a
//! server's database), a move is made only from a state that
//! [`JobState::may_become`] allows: [`JobState::sources`] lists them.
//!
//! ```text
//! public cloud:  queued → rendering → rendered → sending → finished
//!                             ↓ ↑ (claimed while rendering)  ↑
//!                          streaming ─────────────────────────┘
//!                any state before finished → failed; finished, failed → expired
//! private cloud: finishing → predecrypting → done
//!                finishing, predecrypting → failed; done, failed → expired
//!                done, failed → finishing (the public cloud gave it out again)
//! ```
//!
//! The queue's rules over these states (admission, claims, leases,
//! revocation, restarts, expiry) are functions over a [`JobStore`], from
//! [`admit_job`] to [`expirable`], each written once.

use core::fmt;

mod store;

pub use store::{
    JobLimits, JobStore, MemoryJobs, admit_job, claim_next, claim_predecryption, cutoff, expirable,
    fail_interrupted, fail_jobs_of, lapsed_leases, move_all, move_job, release_claims, renew_lease,
};
#[doc(hidden)]
pub use store::{ScenarioStore, conformance};

/// A job's state at one cloud: the names kept in a database and shown to
/// users, and the allowed moves between them.
pub trait JobState: Copy + Eq + fmt::Debug + fmt::Display + 'static {
    /// Every state, in order.
    const ALL: &'static [Self];

    /// Whether a job in `self` may move to `to`: the one rule of this
    /// cloud's job life cycle.
    fn may_become(self, to: Self) -> bool;

    /// The state's name (as stored and shown).
    fn as_str(self) -> &'static str;

    /// The state of that name.
    fn parse(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|s| s.as_str() == name)
    }

    /// The states a job may move to `to` from.
    fn sources(to: Self) -> impl Iterator<Item = Self> {
        Self::ALL.iter().copied().filter(move |s| s.may_become(to))
    }

    /// Whether the job has ended (nothing more will happen to it but
    /// expiry).
    fn is_ended(self) -> bool;

    /// Whether the job holds a place in the server's caps (it has not
    /// ended).
    fn is_active(self) -> bool {
        !self.is_ended()
    }
}

/// A render job at the public cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum RenderJob {
    /// Accepted, waiting for a render slot.
    Queued,
    /// Being rendered; not yet claimed by the private cloud.
    Rendering,
    /// Being rendered and streamed to the private cloud, which claimed it.
    Streaming,
    /// Rendered, waiting for the private cloud.
    Rendered,
    /// Rendered, and claimed by the private cloud.
    Sending,
    /// The private cloud reported it finished.
    Finished,
    /// Failed (the reason is kept with it).
    Failed,
    /// Ended, and its results deleted after the retention time.
    Expired,
}

impl JobState for RenderJob {
    const ALL: &'static [Self] = &[
        Self::Queued,
        Self::Rendering,
        Self::Streaming,
        Self::Rendered,
        Self::Sending,
        Self::Finished,
        Self::Failed,
        Self::Expired,
    ];

    fn may_become(self, to: Self) -> bool {
        use RenderJob::*;
        match (self, to) {
            (Queued, Rendering)
            // Claimed while it renders, or done before any claim.
            | (Rendering, Streaming | Rendered)
            // The render ended while streaming; or the private cloud
            // restarted and its claim is released.
            | (Streaming, Sending | Rendering)
            | (Rendered, Sending)
            // The claim released (the private cloud restarted).
            | (Sending, Rendered)
            // Reported by the private cloud (its stream may end before the
            // render's last state change is seen).
            | (Sending | Streaming, Finished)
            | (Finished | Failed, Expired) => true,
            (from, Failed) => !from.is_ended(),
            _ => false,
        }
    }

    fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Rendering => "rendering",
            Self::Streaming => "streaming",
            Self::Rendered => "rendered",
            Self::Sending => "sending",
            Self::Finished => "finished",
            Self::Failed => "failed",
            Self::Expired => "expired",
        }
    }

    fn is_ended(self) -> bool {
        matches!(self, Self::Finished | Self::Failed | Self::Expired)
    }
}

impl RenderJob {
    /// Whether the private cloud holds a claim on it.
    pub fn is_claimed(self) -> bool {
        matches!(self, Self::Streaming | Self::Sending)
    }

    /// The state the private cloud's claim moves it to, if it can be
    /// claimed now.
    pub fn claimed(self) -> Option<Self> {
        match self {
            Self::Rendering => Some(Self::Streaming),
            Self::Rendered => Some(Self::Sending),
            _ => None,
        }
    }

    /// The state a released claim moves it back to.
    pub fn released(self) -> Option<Self> {
        match self {
            Self::Streaming => Some(Self::Rendering),
            Self::Sending => Some(Self::Rendered),
            _ => None,
        }
    }
}

/// A job at the private cloud (it finishes a render the public cloud made).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum FinishJob {
    /// Its partial render is being composited as it arrives.
    Finishing,
    /// Composited; its pixels are at the public cloud for pre-decryption.
    Predecrypting,
    /// The encrypted image is ready for its user.
    Done,
    /// Failed (the reason is kept with it).
    Failed,
    /// Ended, and its image deleted after the retention time.
    Expired,
}

impl JobState for FinishJob {
    const ALL: &'static [Self] = &[
        Self::Finishing,
        Self::Predecrypting,
        Self::Done,
        Self::Failed,
        Self::Expired,
    ];

    fn may_become(self, to: Self) -> bool {
        use FinishJob::*;
        match (self, to) {
            (Finishing, Predecrypting | Done)
            | (Predecrypting, Done)
            // The public cloud gave the job out again: a restart of either
            // cloud released its claim before it heard the job's end.
            | (Done | Failed, Finishing)
            | (Done | Failed, Expired) => true,
            (from, Failed) => !from.is_ended(),
            _ => false,
        }
    }

    fn as_str(self) -> &'static str {
        match self {
            Self::Finishing => "finishing",
            Self::Predecrypting => "predecrypting",
            Self::Done => "done",
            Self::Failed => "failed",
            Self::Expired => "expired",
        }
    }

    fn is_ended(self) -> bool {
        matches!(self, Self::Done | Self::Failed | Self::Expired)
    }
}

impl fmt::Display for RenderJob {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Display for FinishJob {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reachable<S: JobState>(from: S) -> Vec<S> {
        let mut seen = vec![from];
        let mut i = 0;
        while i < seen.len() {
            for &to in S::ALL {
                if seen[i].may_become(to) && !seen.contains(&to) {
                    seen.push(to);
                }
            }
            i += 1;
        }
        seen
    }

    fn life_cycle_is_sound<S: JobState>(first: S) {
        for &s in S::ALL {
            assert_eq!(S::parse(s.as_str()), Some(s), "{s} round-trips");
            assert!(!s.may_become(s), "{s} does not move to itself");
            // Every state is reached from the first, and every state can
            // end.
            assert!(reachable(first).contains(&s), "{s} is reachable");
            assert!(reachable(s).iter().any(|t| t.is_ended()), "{s} can end");
            for &t in S::ALL {
                assert_eq!(
                    S::sources(t).any(|f| f == s),
                    s.may_become(t),
                    "sources agree with may_become"
                );
                // Nothing leaves the end states but expiry or a new start,
                // and nothing leaves expiry.
                if s.is_ended() && s.may_become(t) {
                    assert!(t.as_str() == "expired" || t == first, "{s} → {t}");
                    assert_ne!(s.as_str(), "expired", "{s} → {t}");
                }
            }
        }
        assert_eq!(S::parse("nosuch"), None);
    }

    #[test]
    fn the_public_clouds_life_cycle_is_sound() {
        life_cycle_is_sound(RenderJob::Queued);
        // A claim and its release are inverse moves, both allowed.
        for &s in RenderJob::ALL {
            if let Some(c) = s.claimed() {
                assert!(s.may_become(c) && c.is_claimed());
                assert_eq!(c.released(), Some(s));
                assert!(c.may_become(s));
            }
        }
        assert!(!RenderJob::Finished.may_become(RenderJob::Failed));
        assert!(!RenderJob::Queued.may_become(RenderJob::Finished));
        assert!(!RenderJob::Expired.may_become(RenderJob::Failed));
    }

    #[test]
    fn the_private_clouds_life_cycle_is_sound() {
        life_cycle_is_sound(FinishJob::Finishing);
        assert!(!FinishJob::Done.may_become(FinishJob::Failed));
        assert!(!FinishJob::Predecrypting.may_become(FinishJob::Finishing));
    }
}
