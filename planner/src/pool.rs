//! `Pool`: the planner's steering workers — threads that live as long as the planner, each
//! owning a [`Steerer`], taking jobs from one queue as they finish the last, with the calling
//! thread as one more worker. A job steers, and propagates and checks the edge when its cost can
//! still win, so the calling thread is left only the bookkeeping of the tree.
//!
//! A job's result depends on the job alone (a steering solve starts from the scenario's guess or
//! from the job's own warm start, not from a worker's last solve), not on which thread ran it or
//! when, so the tree is the same for any thread count. Speculative jobs
//! (queued before the caller knows whether it needs them) carry a rank — a lower bound of their
//! cost, or a depth in a subtree — and are skipped once the cutoff falls to it; the caller uses
//! only results that it would have asked for anyway, so what was skipped depends on timing but
//! no result the caller uses does. A worker with an empty queue walks ([`Walk`]) later rewire
//! candidates' subtrees while the calling thread re-steers an earlier one's; the caller takes a
//! walked result only for a job that is bit for bit the one it asks for.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use crossbeam::channel::{Receiver, Sender, TryRecvError};
use nalgebra::SVector;
use nrb_perception::Gaussian;

use crate::check::{PathRisk, RiskChecker, Violation};
use crate::closed_loop::ClosedLoop;
use crate::steer::{Edge, Steerer};

/// One steering problem: from `start` (the terminal distribution of a node with cost
/// `base_cost` at absolute step `step`) to `target`.
#[derive(Debug, Clone)]
pub(crate) struct Job<const NX: usize, const NZ: usize> {
    /// The job's place in its batch; results come back under it.
    pub index: usize,
    pub start: Gaussian<NZ>,
    /// The start node's closed-loop covariance (`planner.covariance = "closed_loop"`).
    pub start_closed: Option<ClosedLoop<NZ>>,
    pub target: SVector<f64, NX>,
    /// The inputs the solve starts from ([`Steerer::solve`]); `None`: cold.
    pub warm_start: Option<Vec<[f64; 2]>>,
    /// `warm_start` is rolled out instead of solved from ([`Steerer::roll_out`]); an edge
    /// that then leaves the world, ends outside `end_in` or beyond `end_near`, or fails the
    /// check is steered cold to `target` instead (to the anchor with `end_near`).
    pub rollout: bool,
    /// With `rollout`: a rolled-out edge must end in this region (the goal region, for a node
    /// in it), or it is steered cold to `target` instead.
    pub end_in: Option<nrb_core::Rect>,
    /// With `rollout`: a rolled-out edge must end within this distance of this state's
    /// position (the node's anchor); a rollout that does not, or that fails otherwise, is
    /// steered cold to that state instead of `target`.
    pub end_near: Option<(SVector<f64, NX>, f64)>,
    pub base_cost: f64,
    pub step: usize,
    /// The risk the path to the start node has used.
    pub spent: PathRisk,
    /// The edge is propagated and checked only if `base_cost + ΔJ` is below this (otherwise it
    /// cannot win, and the propagation is most of a job's cost after the solve).
    pub propagate_below: f64,
    /// The job is skipped if the pool's cutoff has fallen to this before it starts.
    pub rank: f64,
    /// The cutoff is a cost (and `rank` a lower bound of `base_cost + ΔJ`): an edge whose cost
    /// reaches it is not propagated either.
    pub cutoff_is_cost: bool,
    /// With `cutoff_is_cost`: skipped too if [`Steerer::cannot_cost_less`] than the cutoff
    /// allows (the planner's `prune_by_bound`).
    pub prune_by_bound: bool,
    /// Set by [`Pool::speculate`]: the speculation's id (the job ignores the cutoff, and is
    /// skipped if a newer speculation replaced it).
    pub speculation: Option<u64>,
}

/// Where an edge from a node starts: the node's terminal distribution (and closed-loop
/// covariance), its cost, its absolute step and the risk its path uses.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Origin<const NZ: usize> {
    pub terminal: Gaussian<NZ>,
    pub closed_loop: Option<ClosedLoop<NZ>>,
    pub cost: f64,
    pub step: usize,
    pub risk: PathRisk,
}

impl<const NZ: usize> Origin<NZ> {
    /// The origin of a node whose edge from this one is `edge`, which uses `risk`: what the
    /// planner stores in the node ([`crate::Planner`]'s `set_edge`), and where a prefetched
    /// re-steer of one of its children starts ([`Walk`]).
    pub fn below<const NX: usize>(&self, edge: &Edge<NX, NZ>, risk: PathRisk) -> Self {
        Self {
            terminal: *edge.terminal(),
            closed_loop: edge.closed_loop.last().copied(),
            cost: self.cost + edge.cost,
            step: self.step + edge.distributions.len(),
            risk: self.risk.then(risk),
        }
    }

    /// Makes `job` start here.
    fn start<const NX: usize>(&self, job: &mut Job<NX, NZ>) {
        job.start = self.terminal;
        job.start_closed = self.closed_loop;
        job.base_cost = self.cost;
        job.step = self.step;
        job.spent = self.risk;
    }
}

impl<const NX: usize, const NZ: usize> Job<NX, NZ> {
    /// A job from `from` to `target` that is always run to the end: steered, propagated and
    /// checked.
    pub fn full(index: usize, from: &Origin<NZ>, target: SVector<f64, NX>) -> Self {
        Self {
            index,
            start: from.terminal,
            start_closed: from.closed_loop,
            target,
            warm_start: None,
            rollout: false,
            end_in: None,
            end_near: None,
            base_cost: from.cost,
            step: from.step,
            spent: from.risk,
            propagate_below: f64::INFINITY,
            rank: f64::NEG_INFINITY,
            cutoff_is_cost: false,
            prune_by_bound: false,
            speculation: None,
        }
    }
}

/// What a job gave.
#[derive(Debug, Clone)]
pub(crate) enum Steered<const NX: usize, const NZ: usize> {
    /// The solve or the propagation failed: no edge.
    Failed,
    /// Solved, not propagated (its cost could not win when it was solved).
    Solved(Edge<NX, NZ>),
    /// Solved, propagated and checked: the risk it uses if every step is DR-feasible, else the
    /// first violation.
    Checked(Edge<NX, NZ>, Verdict),
    /// Not run: the cutoff said it could not win.
    Skipped,
}

/// What the check says of an edge: the risk it uses, or why it is infeasible.
pub(crate) type Verdict = Result<PathRisk, Violation>;

/// DR-Feasible (Algorithm 2) of a propagated edge leaving a node at absolute step `step` whose
/// terminal mean is `from_mean` and whose path has used `spent`.
pub(crate) fn edge_feasible<const NX: usize, const NZ: usize>(
    checker: &RiskChecker,
    step: usize,
    from_mean: &[f64],
    spent: PathRisk,
    edge: &Edge<NX, NZ>,
) -> Verdict {
    let means: Vec<&[f64]> = edge
        .distributions
        .iter()
        .map(|g| g.mean.as_slice())
        .collect();
    // The closed-loop mode checks the true state's covariance around the reference.
    let covs: Vec<&[f64]> = if edge.closed_loop.is_empty() {
        edge.distributions
            .iter()
            .map(|g| g.covariance.as_slice())
            .collect()
    } else {
        edge.closed_loop
            .iter()
            .map(|c| c.deviation.as_slice())
            .collect()
    };
    checker.check_edge(step + 1, from_mean, &means, &covs, NZ, spent)
}

/// [`run`] for a job from the queue: a speculation ignores the cutoff and is skipped once
/// replaced.
fn run_queued<const NX: usize, const NZ: usize, const P: usize>(
    steerer: &mut Steerer<NX, NZ, P>,
    checker: &RiskChecker,
    cutoff: &AtomicU64,
    live: &AtomicU64,
    job: &Job<NX, NZ>,
) -> Steered<NX, NZ> {
    match job.speculation {
        None => run(steerer, checker, Some(cutoff), job),
        Some(id) if id == live.load(Ordering::Acquire) => run(steerer, checker, None, job),
        Some(_) => Steered::Skipped,
    }
}

fn run<const NX: usize, const NZ: usize, const P: usize>(
    steerer: &mut Steerer<NX, NZ, P>,
    checker: &RiskChecker,
    cutoff: Option<&AtomicU64>,
    job: &Job<NX, NZ>,
) -> Steered<NX, NZ> {
    let cutoff = || cutoff.map_or(f64::INFINITY, |c| f64::from_bits(c.load(Ordering::Acquire)));
    // A job of rank −∞ ([`Job::full`]) is never skipped, whatever cutoff an earlier batch left.
    if job.rank > f64::NEG_INFINITY && job.rank >= cutoff() {
        return Steered::Skipped;
    }
    // Once the cutoff is known, the dearer bound the caller asks of each candidate: the same
    // question with the same numbers (`cutoff − base_cost`), so a job the caller needs is
    // never skipped.
    // A node whose rollout went too far (or failed) is steered back to where it was made.
    let target = job.end_near.map_or(job.target, |(anchor, _)| anchor);
    if job.cutoff_is_cost && job.prune_by_bound {
        let limit = cutoff();
        if limit.is_finite()
            && steerer.cannot_cost_less(job.start.mean.as_slice(), &target, limit - job.base_cost)
        {
            return Steered::Skipped;
        }
    }
    let check = |edge: &Edge<NX, NZ>| {
        edge_feasible(
            checker,
            job.step,
            job.start.mean.as_slice(),
            job.spent,
            edge,
        )
    };
    // Re-steers, the only rolled-out jobs, have no cost limit: the edge is always propagated.
    if job.rollout
        && let Some(inputs) = job.warm_start.as_deref()
        && let Some(mut edge) = steerer.roll_out(&job.start, inputs)
        && steerer.propagate(&job.start, job.start_closed.as_ref(), &mut edge)
        && job.end_in.is_none_or(|r| {
            let end = &edge.terminal().mean;
            r.contains([end[0], end[1]])
        })
        && job.end_near.is_none_or(|(a, reach)| {
            let end = &edge.terminal().mean;
            nrb_core::math::hypot(end[0] - a[0], end[1] - a[1]) <= reach
        })
    {
        let verdict = check(&edge);
        if verdict.is_ok() {
            return Steered::Checked(edge, verdict);
        }
    }
    let warm_start = job.warm_start.as_deref().filter(|_| !job.rollout);
    let Some(mut edge) = steerer.solve(&job.start, &target, warm_start) else {
        return Steered::Failed;
    };
    let limit = if job.cutoff_is_cost {
        job.propagate_below.min(cutoff())
    } else {
        job.propagate_below
    };
    if job.base_cost + edge.cost >= limit {
        return Steered::Solved(edge);
    }
    if !steerer.propagate(&job.start, job.start_closed.as_ref(), &mut edge) {
        return Steered::Failed;
    }
    let verdict = check(&edge);
    Steered::Checked(edge, verdict)
}

/// A result comes back under its job's batch index, or its speculation's id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Tag {
    Batch(usize),
    Speculation(u64),
}

type Done<const NX: usize, const NZ: usize> = (Tag, Option<Steered<NX, NZ>>);

impl<const NX: usize, const NZ: usize> Job<NX, NZ> {
    fn tag(&self) -> Tag {
        self.speculation
            .map_or(Tag::Batch(self.index), Tag::Speculation)
    }
}

/// The inputs a job's result depends on, bit for bit.
fn same_problem<const NX: usize, const NZ: usize>(a: &Job<NX, NZ>, b: &Job<NX, NZ>) -> bool {
    let bits = |v: &[f64], w: &[f64]| v.iter().zip(w).all(|(x, y)| x.to_bits() == y.to_bits());
    bits(a.start.mean.as_slice(), b.start.mean.as_slice())
        && bits(a.start.covariance.as_slice(), b.start.covariance.as_slice())
        && bits(a.target.as_slice(), b.target.as_slice())
        && match (&a.warm_start, &b.warm_start) {
            (Some(x), Some(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| bits(x, y)),
            (None, None) => true,
            _ => false,
        }
        && a.rollout == b.rollout
        && a.end_in == b.end_in
        && match (&a.end_near, &b.end_near) {
            (Some((x, r)), Some((y, s))) => {
                bits(x.as_slice(), y.as_slice()) && r.to_bits() == s.to_bits()
            }
            (None, None) => true,
            _ => false,
        }
        && a.step == b.step
        && a.spent.bits() == b.spent.bits()
        && match (&a.start_closed, &b.start_closed) {
            (Some(x), Some(y)) => x.same_bits(y),
            (None, None) => true,
            _ => false,
        }
        && a.base_cost.to_bits() == b.base_cost.to_bits()
        && a.propagate_below.to_bits() == b.propagate_below.to_bits()
}

/// The re-steers of a rewire candidate's subtree, walked ahead by an idle worker
/// ([`Pool::walk`]) while the calling thread re-steers an earlier candidate's: its chains are
/// sequential, and a worker with nothing else to do used to wait them out. The results go into
/// the pool's cache, which [`Pool::submit_reusing`] takes from when the caller asks for exactly
/// those jobs.
#[derive(Debug)]
pub(crate) struct Walk<const NX: usize, const NZ: usize> {
    /// Where the root's children start: the end of the root's new edge.
    pub root: Origin<NZ>,
    /// Parents before children: each node's parent's place in this list (`None`: the root)
    /// and its job, whose start the walk fills in from the parent's new end.
    pub nodes: Vec<(Option<usize>, Job<NX, NZ>)>,
}

/// A worker's progress through a [`Walk`].
struct Walking<const NX: usize, const NZ: usize> {
    id: u64,
    /// Set once the caller has caught up with the walk (waited for a job it was running) or is
    /// done with its candidate or its rewire: the walk ends after its current job.
    abandoned: Arc<AtomicBool>,
    root: Origin<NZ>,
    nodes: Vec<(Option<usize>, Option<Job<NX, NZ>>)>,
    /// Each node's new end, once its re-steer succeeded.
    ends: Vec<Option<Origin<NZ>>>,
    next: usize,
}

impl<const NX: usize, const NZ: usize> Walking<NX, NZ> {
    fn new((id, abandoned, walk): Queued<NX, NZ>) -> Self {
        let n = walk.nodes.len();
        Self {
            id,
            abandoned,
            root: walk.root,
            nodes: walk
                .nodes
                .into_iter()
                .map(|(up, j)| (up, Some(j)))
                .collect(),
            ends: vec![None; n],
            next: 0,
        }
    }

    /// Runs the next node whose parent succeeded, that the caller has not queued itself and
    /// that no stale walk is running, and caches its result (unless the walk was left
    /// meanwhile), or sends it through `finished` if the caller has come to wait for it; false
    /// once the walk is over: every node run, one failed (the rewire stops at a failure too),
    /// or its rewire is over (`floor`).
    fn step<const P: usize>(
        &mut self,
        steerer: &mut Steerer<NX, NZ, P>,
        checker: &RiskChecker,
        cache: &std::sync::Mutex<Cache<NX, NZ>>,
        finished: Option<&Sender<Done<NX, NZ>>>,
    ) -> bool {
        while self.next < self.nodes.len() {
            let i = self.next;
            self.next += 1;
            let (up, job) = &mut self.nodes[i];
            let from = match *up {
                None => Some(self.root),
                Some(u) => self.ends[u],
            };
            let (Some(from), Some(mut job)) = (from, job.take()) else {
                continue;
            };
            from.start(&mut job);
            {
                let mut cache = lock(cache);
                if self.id < cache.floor {
                    return false;
                }
                // A node the caller queued itself, or that a walk of an earlier rewire is still
                // running (one that the caller has moved on from finishes its job first), is
                // left, with what is below it.
                if cache.taken.contains(&job.index) || cache.running.contains_key(&job.index) {
                    continue;
                }
                cache
                    .running
                    .insert(job.index, (self.id, job.clone(), false));
            }
            let result = run(steerer, checker, None, &job);
            self.ends[i] = match &result {
                Steered::Checked(e, Ok(risk)) => Some(from.below(e, *risk)),
                _ => None,
            };
            let failed = self.ends[i].is_none();
            let mut cache = lock(cache);
            let awaited = cache
                .running
                .remove(&job.index)
                .is_some_and(|(_, _, awaited)| awaited);
            match finished.filter(|_| awaited) {
                // The caller counts it as outstanding, so it must come back even if the
                // caller has since moved on.
                Some(finished) => {
                    let _ = finished.send((Tag::Batch(job.index), Some(result)));
                }
                // A walk left since it began this job is done with (`Pool::finish_walk`
                // dropped its results, and this one must not outlive them).
                None if self.id >= cache.floor && !self.abandoned.load(Ordering::Acquire) => {
                    cache.results.insert(job.index, (self.id, job, result));
                }
                None => {}
            }
            return !failed && self.next < self.nodes.len();
        }
        false
    }
}

/// The cache's lock; a worker that panicked holding it left nothing half-written that matters
/// (the caller learns of the panic from its result).
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// What [`Pool::submit_reusing`] found in the cache.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WalkedResults {
    pub reused: usize,
    pub mismatched: usize,
}

/// A walk as queued: its id, its flag, the walk.
type Queued<const NX: usize, const NZ: usize> = (u64, Arc<AtomicBool>, Walk<NX, NZ>);

/// Results of walked re-steers, by node id, for the walks of the current rewire (ids from
/// `floor` on).
#[derive(Debug)]
struct Cache<const NX: usize, const NZ: usize> {
    floor: u64,
    /// By node id: the walk's id, the job, its result.
    results: std::collections::HashMap<usize, (u64, Job<NX, NZ>, Steered<NX, NZ>)>,
    /// By node id, the jobs workers' walks are running: the walk's id, the job, and whether the
    /// caller waits for its result (which then comes back as a batch result under its node's
    /// id). One entry per walking worker.
    running: std::collections::HashMap<usize, (u64, Job<NX, NZ>, bool)>,
    /// Nodes whose re-steers the caller has queued itself: walks leave them, and so what is
    /// below them.
    taken: std::collections::HashSet<usize>,
}

/// A job queued ahead of the caller asking for it ([`Pool::speculate`]).
#[derive(Debug)]
struct Speculation<const NX: usize, const NZ: usize> {
    job: Job<NX, NZ>,
    result: Option<Steered<NX, NZ>>,
}

pub(crate) struct Pool<const NX: usize, const NZ: usize, const P: usize> {
    /// The calling thread's workspace (also used for single jobs and the lower bounds).
    pub own: Steerer<NX, NZ, P>,
    checker: Arc<RiskChecker>,
    /// An `f64` as bits: queued jobs whose `rank` it reaches are skipped.
    cutoff: Arc<AtomicU64>,
    queue: Option<Sender<Job<NX, NZ>>>,
    take: Receiver<Job<NX, NZ>>,
    /// A worker's result; `None` if its solve panicked.
    done: Receiver<Done<NX, NZ>>,
    /// Queued batch jobs whose results have not come back yet.
    outstanding: usize,
    /// Batch results that came back while the caller waited for something else.
    ready: std::collections::VecDeque<(usize, Steered<NX, NZ>)>,
    speculation: Option<Speculation<NX, NZ>>,
    /// The id of the live speculation, 0 for none (workers skip the others).
    live: Arc<AtomicU64>,
    /// Speculation ids are never reused, so a late result cannot pass for a newer one's.
    last_id: u64,
    walks: Option<Sender<Queued<NX, NZ>>>,
    cache: Arc<std::sync::Mutex<Cache<NX, NZ>>>,
    /// The flags of the walks queued since the last [`Pool::forget_walks`], by id.
    flags: Vec<(u64, Arc<AtomicBool>)>,
    last_walk: u64,
    /// Re-steers answered from a walk, and those a walk had run or was running but not as the
    /// job asked for: none with every walk run on the calling thread, unless a walk's jobs are
    /// made differently from the rewire's (with workers, a walk of an earlier rewire may still
    /// be running a node from its old start).
    pub walked: WalkedResults,
    handles: Vec<JoinHandle<()>>,
}

/// A steering thread: jobs from the queue first, walks when the queue is empty.
struct Worker<const NX: usize, const NZ: usize, const P: usize> {
    steerer: Steerer<NX, NZ, P>,
    take: Receiver<Job<NX, NZ>>,
    walks: Receiver<Queued<NX, NZ>>,
    finished: Sender<Done<NX, NZ>>,
    checker: Arc<RiskChecker>,
    cutoff: Arc<AtomicU64>,
    live: Arc<AtomicU64>,
    cache: Arc<std::sync::Mutex<Cache<NX, NZ>>>,
}

impl<const NX: usize, const NZ: usize, const P: usize> Worker<NX, NZ, P> {
    /// Ends when the pool drops its senders, or after a panic, which the caller learns of
    /// from a result of `None`.
    fn serve(mut self) {
        let mut walking: Option<Walking<NX, NZ>> = None;
        loop {
            match self.take.try_recv() {
                Ok(job) => {
                    if !self.run_job(job) {
                        return;
                    }
                    continue;
                }
                Err(TryRecvError::Disconnected) => return,
                Err(TryRecvError::Empty) => {}
            }
            if walking.is_none() {
                walking = self.walks.try_recv().ok().map(Walking::new);
            }
            if let Some(w) = &mut walking {
                if w.abandoned.load(Ordering::Acquire) {
                    walking = None;
                    continue;
                }
                let (steerer, checker) = (&mut self.steerer, &self.checker);
                let (cache, finished) = (&self.cache, &self.finished);
                match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    w.step(steerer, checker, cache, Some(finished))
                })) {
                    Ok(true) => {}
                    Ok(false) => walking = None,
                    Err(_) => {
                        let _ = self.finished.send((Tag::Speculation(0), None));
                        return;
                    }
                }
                continue;
            }
            crossbeam::channel::select! {
                recv(self.take) -> job => match job {
                    Ok(job) => {
                        if !self.run_job(job) {
                            return;
                        }
                    }
                    Err(_) => return,
                },
                recv(self.walks) -> walk => match walk {
                    Ok(queued) => walking = Some(Walking::new(queued)),
                    Err(_) => return,
                },
            }
        }
    }

    /// Runs a queued job and sends its result; false if this thread must end.
    fn run_job(&mut self, job: Job<NX, NZ>) -> bool {
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run_queued(
                &mut self.steerer,
                &self.checker,
                &self.cutoff,
                &self.live,
                &job,
            )
        }));
        let panicked = result.is_err();
        self.finished.send((job.tag(), result.ok())).is_ok() && !panicked
    }
}

impl<const NX: usize, const NZ: usize, const P: usize> std::fmt::Debug for Pool<NX, NZ, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("threads", &(self.handles.len() + 1))
            .field("outstanding", &self.outstanding)
            .finish_non_exhaustive()
    }
}

impl<const NX: usize, const NZ: usize, const P: usize> Pool<NX, NZ, P> {
    /// The calling thread with `own`, plus one thread per steerer in `others`.
    pub fn new(
        own: Steerer<NX, NZ, P>,
        others: Vec<Steerer<NX, NZ, P>>,
        checker: Arc<RiskChecker>,
    ) -> Self {
        let (queue, take) = crossbeam::channel::unbounded::<Job<NX, NZ>>();
        let (finished, done) = crossbeam::channel::unbounded::<Done<NX, NZ>>();
        let (walks, walks_in) = crossbeam::channel::unbounded::<Queued<NX, NZ>>();
        let cutoff = Arc::new(AtomicU64::new(f64::INFINITY.to_bits()));
        let live = Arc::new(AtomicU64::new(0));
        let cache = Arc::new(std::sync::Mutex::new(Cache {
            floor: 0,
            results: std::collections::HashMap::new(),
            running: std::collections::HashMap::new(),
            taken: std::collections::HashSet::new(),
        }));
        let handles = others
            .into_iter()
            .enumerate()
            .map(|(i, steerer)| {
                let worker = Worker {
                    steerer,
                    take: take.clone(),
                    walks: walks_in.clone(),
                    finished: finished.clone(),
                    checker: Arc::clone(&checker),
                    cutoff: Arc::clone(&cutoff),
                    live: Arc::clone(&live),
                    cache: Arc::clone(&cache),
                };
                std::thread::Builder::new()
                    .name(format!("nrb-steer-{}", i + 1))
                    .spawn(move || worker.serve())
                    .expect("spawning a steering thread")
            })
            .collect();
        Self {
            own,
            checker,
            cutoff,
            queue: Some(queue),
            take,
            done,
            outstanding: 0,
            ready: std::collections::VecDeque::new(),
            speculation: None,
            live,
            last_id: 0,
            walks: Some(walks),
            cache,
            flags: Vec::new(),
            last_walk: 0,
            walked: WalkedResults::default(),
            handles,
        }
    }

    pub fn threads(&self) -> usize {
        self.handles.len() + 1
    }

    pub fn checker(&self) -> &RiskChecker {
        &self.checker
    }

    /// Queued jobs whose `rank` reaches `cutoff` are skipped from now on.
    pub fn set_cutoff(&self, cutoff: f64) {
        self.cutoff.store(cutoff.to_bits(), Ordering::Release);
    }

    /// Runs `job` on the calling thread now, whatever the cutoff.
    pub fn run_here(&mut self, job: &Job<NX, NZ>) -> Steered<NX, NZ> {
        run(&mut self.own, &self.checker, None, job)
    }

    /// Queues `jobs` for any worker, the calling thread included (see [`Pool::next`]). The
    /// cutoff is reset if no batch result was outstanding.
    pub fn submit(&mut self, jobs: impl IntoIterator<Item = Job<NX, NZ>>) {
        if self.outstanding == 0 && self.ready.is_empty() {
            self.set_cutoff(f64::INFINITY);
        }
        let queue = self.queue.as_ref().expect("open until drop");
        for job in jobs {
            self.outstanding += 1;
            queue.send(job).expect("the pool holds a receiver");
        }
    }

    /// [`Pool::submit`] for re-steers (each job indexed by its node's id): a job that a walk
    /// has run already, exactly this job, gives that result instead of being queued; one that
    /// a walk is running is waited for, and the walk left to this thread from there (a walk
    /// caught up with is a chain, which this thread runs as fast without waking another).
    pub fn submit_reusing(&mut self, jobs: impl IntoIterator<Item = Job<NX, NZ>>) {
        if self.outstanding == 0 && self.ready.is_empty() {
            self.set_cutoff(f64::INFINITY);
        }
        let mut fresh = Vec::new();
        let mut caught_up = Vec::new();
        {
            let mut cache = lock(&self.cache);
            for job in jobs {
                match cache.results.remove(&job.index) {
                    Some((_, walked, result)) if same_problem(&walked, &job) => {
                        self.walked.reused += 1;
                        self.ready.push_back((job.index, result));
                        continue;
                    }
                    Some(_) => self.walked.mismatched += 1,
                    None => {}
                }
                if let Some((walk, running, awaited)) = cache.running.get_mut(&job.index) {
                    if same_problem(running, &job) {
                        *awaited = true;
                        caught_up.push(*walk);
                        self.walked.reused += 1;
                        self.outstanding += 1;
                        continue;
                    }
                    self.walked.mismatched += 1;
                }
                cache.taken.insert(job.index);
                fresh.push(job);
            }
        }
        for walk in caught_up {
            self.claim(walk);
        }
        self.submit(fresh);
    }

    /// Queues `walk` for an idle worker, behind the walks already queued; returns its id for
    /// [`Pool::finish_walk`]. Nothing happens without workers.
    pub fn walk(&mut self, walk: Walk<NX, NZ>) -> u64 {
        self.last_walk += 1;
        if let Some(walks) = self.walks.as_ref().filter(|_| !self.handles.is_empty()) {
            let flag = Arc::new(AtomicBool::new(false));
            self.flags.push((self.last_walk, Arc::clone(&flag)));
            walks
                .send((self.last_walk, flag, walk))
                .expect("the pool holds a receiver");
        }
        self.last_walk
    }

    /// Runs `walk` to its end on the calling thread now (the tests' way of having every walk
    /// done before its candidate is reached); returns its id.
    pub fn walk_here(&mut self, walk: Walk<NX, NZ>) -> u64 {
        self.last_walk += 1;
        let mut walking = Walking::new((self.last_walk, Arc::new(AtomicBool::new(false)), walk));
        while walking.step(&mut self.own, &self.checker, &self.cache, None) {}
        self.last_walk
    }

    /// Workers leave walk `id` after their current job (what they ran before it stays
    /// cached): the caller has caught up with it.
    fn claim(&self, id: u64) {
        if let Some((_, flag)) = self.flags.iter().find(|(i, _)| *i == id) {
            flag.store(true, Ordering::Release);
        }
    }

    /// The caller is done with walk `id`'s candidate: workers leave it and its results are
    /// dropped (a later candidate in its subtree re-steers its nodes from elsewhere).
    pub fn finish_walk(&mut self, id: u64) {
        self.claim(id);
        lock(&self.cache)
            .results
            .retain(|_, (walk, _, _)| *walk != id);
    }

    /// Every walk so far is abandoned and its cached results dropped (a rewire is over).
    pub fn forget_walks(&mut self) {
        for (_, flag) in self.flags.drain(..) {
            flag.store(true, Ordering::Release);
        }
        let mut cache = lock(&self.cache);
        cache.floor = self.last_walk + 1;
        cache.results.clear();
        cache.taken.clear();
    }

    /// The next result of a queued job, or `None` when none is outstanding. Results of
    /// finished jobs come first; otherwise the calling thread runs a queued job itself, and
    /// waits for a worker only when the queue is empty.
    pub fn next(&mut self) -> Option<(usize, Steered<NX, NZ>)> {
        loop {
            if let Some(done) = self.ready.pop_front() {
                return Some(done);
            }
            if self.outstanding == 0 {
                return None;
            }
            self.step();
        }
    }

    /// Takes one result (into `ready`, or into the speculation): a finished one, else that of a
    /// queued job run here, else the next a worker finishes.
    fn step(&mut self) {
        let (tag, result) = match self.done.try_recv() {
            Ok(done) => done,
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => match self.take.try_recv() {
                Ok(job) => {
                    let result =
                        run_queued(&mut self.own, &self.checker, &self.cutoff, &self.live, &job);
                    (job.tag(), Some(result))
                }
                Err(_) => self.done.recv().expect("a steering thread ended early"),
            },
        };
        let result = result.expect("a steering worker panicked");
        match tag {
            Tag::Batch(index) => {
                self.outstanding -= 1;
                self.ready.push_back((index, result));
            }
            Tag::Speculation(id) => {
                if let Some(s) = &mut self.speculation
                    && s.job.speculation == Some(id)
                {
                    s.result = Some(result);
                }
            }
        }
    }

    /// Queues `job` ahead of the caller asking for it, behind what is queued; it replaces the
    /// previous speculation. [`Pool::run_speculated`] then gives its result if the caller asks
    /// for exactly that job.
    pub fn speculate(&mut self, mut job: Job<NX, NZ>) {
        if self.handles.is_empty() {
            return;
        }
        self.last_id += 1;
        let id = self.last_id;
        self.live.store(id, Ordering::Release);
        job.speculation = Some(id);
        let queue = self.queue.as_ref().expect("open until drop");
        queue.send(job.clone()).expect("the pool holds a receiver");
        self.speculation = Some(Speculation { job, result: None });
    }

    /// [`Pool::run_here`], or the result of the speculation if it was this very job (while a
    /// worker finishes it, this thread runs queued jobs).
    pub fn run_speculated(&mut self, job: &Job<NX, NZ>) -> Steered<NX, NZ> {
        let hit = self
            .speculation
            .as_ref()
            .is_some_and(|s| same_problem(&s.job, job));
        if !hit {
            // Whatever it was is not needed: a worker that has not started it skips it.
            self.speculation = None;
            self.live.store(0, Ordering::Release);
            return self.run_here(job);
        }
        loop {
            if let Some(result) = self.speculation.as_mut().and_then(|s| s.result.take()) {
                self.speculation = None;
                return result;
            }
            self.step();
        }
    }

    /// Runs `jobs` (indexed `0..n`) to the end; results in index order.
    pub fn batch(&mut self, jobs: Vec<Job<NX, NZ>>) -> Vec<Steered<NX, NZ>> {
        assert!(
            self.outstanding == 0 && self.ready.is_empty(),
            "a batch starts with nothing queued"
        );
        let n = jobs.len();
        if n == 1 {
            return vec![self.run_here(&jobs[0])];
        }
        self.submit(jobs);
        self.collect(n)
    }

    /// Every outstanding result, in index order `0..n`.
    pub fn collect(&mut self, n: usize) -> Vec<Steered<NX, NZ>> {
        let mut results: Vec<Steered<NX, NZ>> = vec![Steered::Skipped; n];
        while let Some((i, r)) = self.next() {
            results[i] = r;
        }
        results
    }
}

impl<const NX: usize, const NZ: usize, const P: usize> Drop for Pool<NX, NZ, P> {
    fn drop(&mut self) {
        // A queued speculation or walk is not needed any more; the workers end once the queue
        // is empty.
        self.live.store(0, Ordering::Release);
        self.forget_walks();
        self.queue = None;
        self.walks = None;
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
