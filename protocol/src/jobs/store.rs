//! The rules of a cloud's job queue, each written once over a [`JobStore`]
//! (a server's database; [`MemoryJobs`], the reference model): which
//! render requests are admitted, how jobs move, what a revocation, a
//! restart or a lapsed lease does to them, and when their results expire.
//! A caller runs a rule and the change it allows in one transaction.
//!
//! | rule | function |
//! |---|---|
//! | a user holds at most `per_user` unended jobs, the server at most `queued`; a request id makes one job | [`admit_job`] |
//! | a job moves only as [`JobState::may_become`] allows | [`move_job`], [`move_all`] |
//! | revoking a user fails each of its jobs that can still fail | [`fail_jobs_of`] |
//! | jobs left running by a server that stopped fail | [`fail_interrupted`] |
//! | the private cloud claims the oldest claimable job, and a restart of it releases its claims | [`claim_next`], [`release_claims`] |
//! | a lease is renewed only on a claimed job, and one not renewed in time fails | [`renew_lease`], [`lapsed_leases`] |
//! | ended jobs expire after the retention time | [`expirable`] |
//! | a per-pixel job's pixels are pre-decrypted once (claimed before the work) | [`claim_predecryption`] |

use std::collections::BTreeMap;

use super::{JobState, RenderJob};
use crate::Error;

/// What a cloud keeps of its jobs, as the rules read and change it. Every
/// method sees the state of the caller's transaction; times are whole
/// seconds of the store's clock.
pub trait JobStore<S: JobState> {
    /// The store's error ([`Error`]s of the rules convert into it).
    type Error: From<Error>;

    /// Job `id`'s state and user, if there is such a job.
    fn job(&mut self, id: &str) -> Result<Option<(S, String)>, Self::Error>;

    /// How many jobs are in `state` (of `user` only, given one).
    fn count(&mut self, state: S, user: Option<&str>) -> Result<u64, Self::Error>;

    /// The jobs in any of `states` last changed before `before` (all of
    /// them, given none), the first made first.
    fn in_states(&mut self, states: &[S], before: Option<i64>) -> Result<Vec<String>, Self::Error>;

    /// The jobs of `user`, whatever their state.
    fn of_user(&mut self, user: &str) -> Result<Vec<String>, Self::Error>;

    /// Moves job `id` from `from` to `to` if it is in `from`, stamping the
    /// time and recording `error` (a reason kept already stays when it is
    /// `None`). Whether it moved. The rules call it only with a move
    /// [`JobState::may_become`] allows.
    fn set_state(
        &mut self,
        id: &str,
        from: S,
        to: S,
        error: Option<&str>,
    ) -> Result<bool, Self::Error>;

    /// Stamps the time on job `id` if it is in `state`; whether it was.
    fn touch(&mut self, id: &str, state: S) -> Result<bool, Self::Error>;

    /// Marks job `id`'s pixels as pre-decrypted if they were not yet;
    /// whether this call marked them.
    fn mark_predecrypted(&mut self, id: &str) -> Result<bool, Self::Error>;
}

/// How many jobs a server takes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JobLimits {
    /// Unended jobs per user.
    pub per_user: usize,
    /// Unended jobs in all.
    pub queued: usize,
}

fn active<S: JobState>() -> impl Iterator<Item = S> + Clone {
    S::ALL.iter().copied().filter(|s| s.is_active())
}

fn count_active<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    user: Option<&str>,
) -> Result<u64, J::Error> {
    let mut n = 0;
    for s in active::<S>() {
        n += j.count(s, user)?;
    }
    Ok(n)
}

fn cap(n: usize) -> u64 {
    u64::try_from(n).unwrap_or(u64::MAX)
}

/// Whether a job of request `id` may be made for `user`: the user holds
/// fewer than `limits.per_user` unended jobs, the server fewer than
/// `limits.queued`, and no job of that request id exists (a request is
/// answered once). The caller then stores it in its first state.
pub fn admit_job<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    id: &str,
    user: &str,
    limits: JobLimits,
) -> Result<(), J::Error> {
    if count_active(j, Some(user))? >= cap(limits.per_user) {
        return Err(Error::TooManyJobs {
            user: user.into(),
            limit: limits.per_user,
        }
        .into());
    }
    if count_active(j, None)? >= cap(limits.queued) {
        return Err(Error::QueueFull.into());
    }
    if j.job(id)?.is_some() {
        return Err(Error::JobExists.into());
    }
    Ok(())
}

/// Moves job `id` to `to` from whichever state may become it; false if
/// the job is in none of them (it moved on, or ended, or is not there).
pub fn move_job<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    id: &str,
    to: S,
    error: Option<&str>,
) -> Result<bool, J::Error> {
    let mut moved = false;
    for from in S::sources(to) {
        moved |= j.set_state(id, from, to, error)?;
    }
    Ok(moved)
}

/// Moves every job in `from` to `to`, if the life cycle allows that move
/// (none otherwise). How many moved.
pub fn move_all<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    from: S,
    to: S,
    error: Option<&str>,
) -> Result<u64, J::Error> {
    if !from.may_become(to) {
        return Ok(0);
    }
    let mut n = 0;
    for id in j.in_states(&[from], None)? {
        n += u64::from(j.set_state(&id, from, to, error)?);
    }
    Ok(n)
}

/// A revoked user's jobs: each that can still fail moves to `failed`.
/// Returns all the user's job ids (their files are the caller's to
/// remove: a revoked user's results are not kept).
pub fn fail_jobs_of<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    user: &str,
    failed: S,
) -> Result<Vec<String>, J::Error> {
    let ids = j.of_user(user)?;
    for id in &ids {
        move_job(j, id, failed, Some("the user was revoked"))?;
    }
    Ok(ids)
}

/// Jobs left `running` by a server that stopped (killed, crashed) move to
/// `failed`, so that their users see it and can ask again. How many.
pub fn fail_interrupted<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    running: &[S],
    failed: S,
) -> Result<u64, J::Error> {
    let mut n = 0;
    for &s in running {
        n += move_all(
            j,
            s,
            failed,
            Some("the server stopped while it ran; ask again"),
        )?;
    }
    Ok(n)
}

/// The private cloud's claim: the oldest job that can be claimed (one
/// being rendered streams as it is made) moves to its claimed state.
/// Its id, or `None` if none can be claimed now.
pub fn claim_next<J: JobStore<RenderJob> + ?Sized>(j: &mut J) -> Result<Option<String>, J::Error> {
    let claimable: Vec<RenderJob> = RenderJob::ALL
        .iter()
        .copied()
        .filter(|s| s.claimed().is_some())
        .collect();
    for id in j.in_states(&claimable, None)? {
        let Some((from, _)) = j.job(&id)? else {
            continue;
        };
        if let Some(to) = from.claimed()
            && j.set_state(&id, from, to, None)?
        {
            return Ok(Some(id));
        }
    }
    Ok(None)
}

/// The private cloud started afresh: the jobs it had claimed go back to be
/// claimed again. How many.
pub fn release_claims<J: JobStore<RenderJob> + ?Sized>(j: &mut J) -> Result<u64, J::Error> {
    let mut n = 0;
    for claimed in RenderJob::ALL.iter().copied().filter(|s| s.is_claimed()) {
        if let Some(released) = claimed.released() {
            n += move_all(j, claimed, released, None)?;
        }
    }
    Ok(n)
}

/// The private cloud renews its lease on job `id`: only a claimed job has
/// one. Whether it was renewed.
pub fn renew_lease<J: JobStore<RenderJob> + ?Sized>(j: &mut J, id: &str) -> Result<bool, J::Error> {
    for s in RenderJob::ALL.iter().copied().filter(|s| s.is_claimed()) {
        if j.touch(id, s)? {
            return Ok(true);
        }
    }
    Ok(false)
}

/// The jobs the private cloud claimed, once rendered, and then sent no word
/// on since `before`: the caller fails them (a private cloud that never
/// comes back would otherwise hold their places forever). One still
/// streaming is not among them: the render's own progress renews it.
pub fn lapsed_leases<J: JobStore<RenderJob> + ?Sized>(
    j: &mut J,
    before: i64,
) -> Result<Vec<String>, J::Error> {
    j.in_states(&[RenderJob::Sending], Some(before))
}

/// The ended jobs last changed before `before`, which may move to
/// `expired` (their results deleted first).
pub fn expirable<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    expired: S,
    before: i64,
) -> Result<Vec<String>, J::Error> {
    let ended: Vec<S> = S::sources(expired).collect();
    j.in_states(&ended, Some(before))
}

/// A per-pixel job's pixels are pre-decrypted once: the claim is taken
/// before the work (and before the pixels are read), so a second
/// submission is refused even while the first is worked on.
pub fn claim_predecryption<S: JobState, J: JobStore<S> + ?Sized>(
    j: &mut J,
    id: &str,
) -> Result<(), J::Error> {
    if j.mark_predecrypted(id)? {
        Ok(())
    } else {
        Err(Error::PredecryptedAlready.into())
    }
}

/// The time `age` before `now` (whole seconds, never before the epoch's
/// zero by more than the clock can say).
pub fn cutoff(now: i64, age: std::time::Duration) -> i64 {
    now.saturating_sub(i64::try_from(age.as_secs()).unwrap_or(i64::MAX))
}

/// The reference model of a [`JobStore`]: jobs in memory, with a clock
/// the caller sets. The rules' scenario ([`conformance`]) runs over it as
/// over each real store.
#[derive(Debug, Clone)]
pub struct MemoryJobs<S> {
    jobs: BTreeMap<String, MemoryJob<S>>,
    /// The store's clock.
    pub now: i64,
    made: u64,
}

#[derive(Debug, Clone)]
struct MemoryJob<S> {
    user: String,
    state: S,
    error: Option<String>,
    changed: i64,
    made: u64,
    predecrypted: bool,
}

impl<S> Default for MemoryJobs<S> {
    fn default() -> Self {
        Self {
            jobs: BTreeMap::new(),
            now: 0,
            made: 0,
        }
    }
}

impl<S: JobState> MemoryJobs<S> {
    /// Stores job `id` of `user` in `state`, now.
    pub fn insert(&mut self, id: &str, user: &str, state: S) {
        self.made += 1;
        self.jobs.insert(
            id.into(),
            MemoryJob {
                user: user.into(),
                state,
                error: None,
                changed: self.now,
                made: self.made,
                predecrypted: false,
            },
        );
    }

    /// Why job `id` failed, if it did and a reason was kept.
    pub fn error(&self, id: &str) -> Option<&str> {
        self.jobs.get(id).and_then(|j| j.error.as_deref())
    }
}

impl<S: JobState> JobStore<S> for MemoryJobs<S> {
    type Error = Error;

    fn job(&mut self, id: &str) -> crate::Result<Option<(S, String)>> {
        Ok(self.jobs.get(id).map(|j| (j.state, j.user.clone())))
    }

    fn count(&mut self, state: S, user: Option<&str>) -> crate::Result<u64> {
        Ok(self
            .jobs
            .values()
            .filter(|j| j.state == state && user.is_none_or(|u| u == j.user))
            .count() as u64)
    }

    fn in_states(&mut self, states: &[S], before: Option<i64>) -> crate::Result<Vec<String>> {
        let mut v: Vec<_> = self
            .jobs
            .iter()
            .filter(|(_, j)| states.contains(&j.state) && before.is_none_or(|b| j.changed < b))
            .map(|(id, j)| (j.made, id.clone()))
            .collect();
        v.sort();
        Ok(v.into_iter().map(|(_, id)| id).collect())
    }

    fn of_user(&mut self, user: &str) -> crate::Result<Vec<String>> {
        Ok(self
            .jobs
            .iter()
            .filter(|(_, j)| j.user == user)
            .map(|(id, _)| id.clone())
            .collect())
    }

    fn set_state(&mut self, id: &str, from: S, to: S, error: Option<&str>) -> crate::Result<bool> {
        let now = self.now;
        Ok(match self.jobs.get_mut(id) {
            Some(j) if j.state == from => {
                j.state = to;
                j.changed = now;
                if let Some(e) = error {
                    j.error = Some(e.into());
                }
                true
            }
            _ => false,
        })
    }

    fn touch(&mut self, id: &str, state: S) -> crate::Result<bool> {
        let now = self.now;
        Ok(match self.jobs.get_mut(id) {
            Some(j) if j.state == state => {
                j.changed = now;
                true
            }
            _ => false,
        })
    }

    fn mark_predecrypted(&mut self, id: &str) -> crate::Result<bool> {
        Ok(match self.jobs.get_mut(id) {
            Some(j) if !j.predecrypted => {
                j.predecrypted = true;
                true
            }
            _ => false,
        })
    }
}

/// What a store must let the scenario do besides the trait: make a job of
/// `user` in `state` now, set the clock, and read back a job's error.
#[doc(hidden)]
pub trait ScenarioStore<S: JobState>: JobStore<S> {
    fn insert(&mut self, id: &str, user: &str, state: S);
    fn set_clock(&mut self, now: i64);
    fn error_of(&mut self, id: &str) -> Option<String>;
}

impl<S: JobState> ScenarioStore<S> for MemoryJobs<S> {
    fn insert(&mut self, id: &str, user: &str, state: S) {
        MemoryJobs::insert(self, id, user, state);
    }
    fn set_clock(&mut self, now: i64) {
        self.now = now;
    }
    fn error_of(&mut self, id: &str) -> Option<String> {
        self.error(id).map(String::from)
    }
}

/// The queue rules' behaviour over any store of public-cloud jobs, as one
/// scenario: every store the rules run over passes it. The store must be
/// empty. Panics, naming the step, where a rule is not followed.
#[doc(hidden)]
#[allow(clippy::panic, clippy::unwrap_used)]
pub fn conformance<J: ScenarioStore<RenderJob> + ?Sized>(j: &mut J)
where
    J::Error: core::fmt::Debug + core::fmt::Display,
{
    // Kept whole: one scenario; each step reads the state the steps before left in the store.
    use RenderJob::*;
    let state = |j: &mut J, id: &str| j.job(id).unwrap().map(|(s, _)| s);
    let limits = JobLimits {
        per_user: 2,
        queued: 3,
    };
    j.set_clock(100);
    admit_job(j, "a1", "alice", limits).unwrap();
    j.insert("a1", "alice", Queued);
    j.set_clock(101);
    j.insert("a2", "alice", Queued);
    match admit_job(j, "a3", "alice", limits) {
        Err(e) => assert!(e.to_string().contains("alice"), "per-user cap: {e}"),
        Ok(()) => panic!("a third job of alice's is admitted over a cap of 2"),
    }
    admit_job(j, "b1", "bob", limits).unwrap();
    j.insert("b1", "bob", Queued);
    assert!(admit_job(j, "c1", "carol", limits).is_err(), "queue cap");
    // An ended job holds no place, but its request id stays used.
    assert!(move_job(j, "b1", Failed, Some("test")).unwrap());
    assert_eq!(j.error_of("b1").as_deref(), Some("test"));
    assert!(
        admit_job(j, "b1", "bob", limits).is_err(),
        "a request answered twice"
    );
    admit_job(j, "c1", "carol", limits).unwrap();
    // Moves follow the life cycle only.
    assert!(
        !move_job(j, "a1", Finished, None).unwrap(),
        "queued → finished"
    );
    assert_eq!(state(j, "a1"), Some(Queued));
    assert!(move_job(j, "a1", Rendering, None).unwrap());
    assert!(
        !move_job(j, "b1", Rendering, None).unwrap(),
        "failed → rendering"
    );
    assert!(!move_job(j, "nosuch", Failed, None).unwrap());
    // Claims: the first made first, whichever claimable state it is in;
    // none twice.
    j.set_clock(102);
    assert!(move_job(j, "a1", Rendered, None).unwrap());
    assert!(move_job(j, "a2", Rendering, None).unwrap());
    assert_eq!(claim_next(j).unwrap().as_deref(), Some("a1"));
    assert_eq!(state(j, "a1"), Some(Sending));
    assert_eq!(claim_next(j).unwrap().as_deref(), Some("a2"));
    assert_eq!(state(j, "a2"), Some(Streaming));
    assert_eq!(claim_next(j).unwrap(), None, "nothing left to claim");
    // Leases: renewed only when claimed; a lapsed one is found.
    assert!(renew_lease(j, "a1").unwrap());
    assert!(!renew_lease(j, "b1").unwrap(), "a failed job has no lease");
    assert_eq!(lapsed_leases(j, 102).unwrap(), Vec::<String>::new());
    assert_eq!(lapsed_leases(j, 103).unwrap(), vec!["a1".to_string()]);
    // Pixels are pre-decrypted once per job.
    claim_predecryption(j, "a1").unwrap();
    match claim_predecryption(j, "a1") {
        Err(e) => assert!(e.to_string().contains("already"), "{e}"),
        Ok(()) => panic!("a job's pixels pre-decrypted twice"),
    }
    claim_predecryption(j, "a2").unwrap();
    // A restart of the private cloud releases both claims.
    assert_eq!(release_claims(j).unwrap(), 2);
    assert_eq!(state(j, "a1"), Some(Rendered));
    assert_eq!(state(j, "a2"), Some(Rendering));
    // A restart of the public cloud fails what it was rendering.
    assert_eq!(
        fail_interrupted(j, &[Queued, Rendering], Failed).unwrap(),
        1
    );
    assert_eq!(state(j, "a2"), Some(Failed));
    // Revocation fails what can still fail, and names every job.
    let mut ids = fail_jobs_of(j, "alice", Failed).unwrap();
    ids.sort();
    assert_eq!(ids, ["a1", "a2"]);
    assert_eq!(state(j, "a1"), Some(Failed));
    assert_eq!(j.error_of("a1").as_deref(), Some("the user was revoked"));
    // Expiry: only ended jobs, only once old enough.
    j.set_clock(200);
    j.insert("d1", "dave", Queued);
    let mut old = expirable(j, Expired, 150).unwrap();
    old.sort();
    assert_eq!(old, ["a1", "a2", "b1"]);
    for id in &old {
        assert!(move_job(j, id, Expired, None).unwrap());
    }
    assert_eq!(expirable(j, Expired, 1000).unwrap(), Vec::<String>::new());
    assert!(
        !move_job(j, "a1", Failed, None).unwrap(),
        "expired → failed"
    );
    assert_eq!(
        move_all(j, Expired, Queued, None).unwrap(),
        0,
        "a move the life cycle refuses"
    );
    assert_eq!(cutoff(200, std::time::Duration::from_secs(50)), 150);
    assert_eq!(
        cutoff(i64::MIN, std::time::Duration::from_secs(1)),
        i64::MIN
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reference_model_passes_the_queue_scenario() {
        conformance(&mut MemoryJobs::<RenderJob>::default());
    }
}
