//! Batched, parallel entry points on flat row-major buffers (what the Python bindings call).
//!
//! Every function checks its shapes and values and returns [`Error`] on bad input; samples are
//! independent and each one is computed the same way whatever the thread count, so results are
//! bit-identical on 1 and N threads. The rollouts come in two forms: on one model
//! (`simulate_theta`, ...) and on [`SampleModels`], a model per sample (`simulate_theta_models`,
//! ...; see [`SampleModels::with_ropes`]); the first is the second with one shared model. `threads: None` runs on the calling pool or this process's
//! default pool (see [`with_threads`]), `Some(n)` on a pool of `n` threads.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::actuation::{check_knot_times, CubicSpline, FilteredSteps, JointPath};
use crate::dynamics::{self, assemble, Workspace};
use crate::error::{Error, Result};
use crate::integrate::{rollout, Prescribed, System, TorqueDriven};
use crate::kinematics::{self, output_points};
use crate::lie::{lin, Se3, V6};
use crate::model::WhipModel;
use crate::ropes::{SampleModels, N_ROPE_PARAMS};
use crate::tangent::{self, PathParams, RopeTangents};

// The entry points take and report these; `batch::RolloutOptions` and `batch::Status` stay valid.
pub use crate::rollout::{RolloutOptions, Status};

/// Recorded rollouts of a batch, row-major. `B` samples, `F` frames, `n` = ndof, `m` = joints,
/// `P` = output points. Frames after a divergence hold NaN.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutBatch {
    /// Batch size `B`.
    pub batch: usize,
    /// Frame times (F,) \[s\].
    pub t: Vec<f64>,
    /// Generalised coordinates (B, F, n).
    pub q: Vec<f64>,
    /// Their rates (B, F, n).
    pub qd: Vec<f64>,
    /// Joint torques (B, F, m) [N·m].
    pub torque: Vec<f64>,
    /// World positions of the output points (B, F, P, 3) \[m\].
    pub points: Vec<f64>,
    /// Their world linear velocities (B, F, P, 3) [m/s].
    pub points_vel: Vec<f64>,
    /// Per sample.
    pub status: Vec<Status>,
}

/// Runs `f` on a dedicated pool of `threads` threads, or for `None` on the pool it is called
/// from (inside a rayon pool) or else on this process's default pool. That is not rayon's global
/// pool, which a child forked after its first use would wait on forever (its threads are not
/// forked).
pub fn with_threads<R: Send>(threads: Option<usize>, f: impl FnOnce() -> R + Send) -> Result<R> {
    match threads {
        None if rayon::current_thread_index().is_some() => Ok(f()),
        None => Ok(process_pool()?.install(f)),
        Some(0) => Err(Error::value("threads", "None or an integer ≥ 1", 0)),
        Some(n) => Ok(new_pool(Some(n))?.install(f)),
    }
}

/// A pool of `threads` threads (rayon's default count for `None`: `RAYON_NUM_THREADS`, else the
/// number of CPUs).
fn new_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .map_err(|e| Error::value("threads", "a thread count the system can start", format!("{} ({e})", threads.map_or("default".into(), |n| n.to_string()))))
}

/// The default pool, started on first use by the process [`PROCESS_POOL_PID`].
static PROCESS_POOL: std::sync::Mutex<Option<std::sync::Arc<rayon::ThreadPool>>> = std::sync::Mutex::new(None);
/// The process that started [`PROCESS_POOL`] (readable without its lock; 0 before the first use).
static PROCESS_POOL_PID: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// The default pool of this process, started on first use.
///
/// Not rayon's global pool: that one does not survive `fork()`. A child forked after its first
/// use (a `multiprocessing` or torch `DataLoader` worker on Linux) inherits a pool whose threads
/// do not exist there, and its first parallel call waits for them forever. A child sees another
/// process id and starts its own pool; if the parent held the lock when it forked (the lock is
/// then held forever in the child), the child uses a pool of its own for this call.
fn process_pool() -> Result<std::sync::Arc<rayon::ThreadPool>> {
    use std::sync::atomic::Ordering;
    use std::sync::{Arc, TryLockError};
    let pid = std::process::id();
    let ours = || PROCESS_POOL_PID.load(Ordering::Acquire) == pid;
    let mut slot = match PROCESS_POOL.try_lock() {
        Ok(slot) => slot,
        Err(TryLockError::Poisoned(e)) => e.into_inner(),
        Err(TryLockError::WouldBlock) if !ours() => return Ok(Arc::new(new_pool(None)?)),
        Err(TryLockError::WouldBlock) => PROCESS_POOL.lock().unwrap_or_else(|e| e.into_inner()),
    };
    if let (true, Some(pool)) = (ours(), slot.as_ref()) {
        return Ok(pool.clone());
    }
    let pool = Arc::new(new_pool(None)?);
    *slot = Some(pool.clone());
    PROCESS_POOL_PID.store(pid, Ordering::Release);
    Ok(pool)
}

/// Number of samples in a buffer of `per_sample`-sized rows; errors name the argument.
fn batch_of(what: &str, values: &[f64], per_sample: usize, shape: &str) -> Result<usize> {
    if per_sample == 0 || !values.len().is_multiple_of(per_sample) || values.is_empty() {
        return Err(Error::shape(what, format!("shape {shape} with B ≥ 1 ({per_sample} values per sample)"), format!("{} values", values.len())));
    }
    crate::error::check_finite(what, values)?;
    Ok(values.len() / per_sample)
}

/// Checks an optional per-sample buffer against the batch size.
fn optional_rows<'a>(what: &str, values: Option<&'a [f64]>, batch: usize, per_sample: usize, shape: &str) -> Result<Option<&'a [f64]>> {
    if let Some(v) = values {
        if v.len() != batch * per_sample {
            return Err(Error::shape(what, format!("shape {shape} with B = {batch}"), format!("{} values", v.len())));
        }
        crate::error::check_finite(what, v)?;
    }
    Ok(values)
}

/// The state `[q; q̇]` (2 · dim) of sample `i` from optional (B, dim) rows (zeros when absent).
fn initial_state(q0: Option<&[f64]>, qd0: Option<&[f64]>, dim: usize, i: usize) -> Vec<f64> {
    let mut x0 = vec![0.0; 2 * dim];
    if let Some(q0) = q0 {
        x0[..dim].copy_from_slice(&q0[i * dim..(i + 1) * dim]);
    }
    if let Some(qd0) = qd0 {
        x0[dim..].copy_from_slice(&qd0[i * dim..(i + 1) * dim]);
    }
    x0
}

/// One sample's recorded frames.
struct SampleFrames {
    q: Vec<f64>,
    qd: Vec<f64>,
    torque: Vec<f64>,
    points: Vec<f64>,
    points_vel: Vec<f64>,
    status: Status,
}

/// Integrates one sample of `sys` and records every frame (NaN after a divergence).
fn record<S: System<f64>>(model: &WhipModel, sys: &mut S, x0: &[f64], opts: &RolloutOptions) -> SampleFrames {
    let mut out = SampleFrames::empty(model, opts);
    let p = model.n_points();
    let (mut pts, mut vel) = (vec![Vector3::zeros(); p], vec![Vector3::zeros(); p]);
    out.status = rollout(sys, model, x0, opts, |k, _, q, qd, tau| out.write(model, k, q, qd, tau, &mut pts, &mut vel));
    out
}

impl SampleFrames {
    /// Every frame NaN (a frame after a divergence stays so), status Ok.
    fn empty(model: &WhipModel, opts: &RolloutOptions) -> Self {
        let (n, m, p, f) = (model.ndof(), model.n_joints(), model.n_points(), opts.n_frames());
        SampleFrames {
            q: vec![f64::NAN; f * n],
            qd: vec![f64::NAN; f * n],
            torque: vec![f64::NAN; f * m],
            points: vec![f64::NAN; f * p * 3],
            points_vel: vec![f64::NAN; f * p * 3],
            status: Status::Ok,
        }
    }

    /// Frame `k`: the state, the torques and the output points (`pts`, `vel`: scratch, one per
    /// point).
    #[allow(clippy::too_many_arguments)]
    fn write(&mut self, model: &WhipModel, k: usize, q: &[f64], qd: &[f64], tau: &[f64], pts: &mut [Vector3<f64>], vel: &mut [Vector3<f64>]) {
        let (n, m, p) = (model.ndof(), model.n_joints(), model.n_points());
        self.q[k * n..(k + 1) * n].copy_from_slice(q);
        self.qd[k * n..(k + 1) * n].copy_from_slice(qd);
        self.torque[k * m..(k + 1) * m].copy_from_slice(tau);
        output_points(model, q, qd, pts, vel);
        for i in 0..p {
            for c in 0..3 {
                self.points[(k * p + i) * 3 + c] = pts[i][c];
                self.points_vel[(k * p + i) * 3 + c] = vel[i][c];
            }
        }
    }
}

/// The recorded frame times (F,) \[s\].
fn frame_times(opts: &RolloutOptions) -> Vec<f64> {
    (0..opts.n_frames()).map(|k| (k * opts.record_every) as f64 * opts.dt).collect()
}

fn gather(batch: usize, opts: &RolloutOptions, samples: Vec<SampleFrames>) -> RolloutBatch {
    let t = frame_times(opts);
    let mut out = RolloutBatch { batch, t, q: vec![], qd: vec![], torque: vec![], points: vec![], points_vel: vec![], status: vec![] };
    for s in samples {
        out.q.extend(s.q);
        out.qd.extend(s.qd);
        out.torque.extend(s.torque);
        out.points.extend(s.points);
        out.points_vel.extend(s.points_vel);
        out.status.push(s.status);
    }
    out
}

/// Which kernels run a batch of rollouts with prescribed joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// The batch path where it applies (a model of at most [`crate::lanes::MAX_JOINTS`]
    /// joints, a CPU with more than one lane, a group of more than one sample, and for plain
    /// rollouts a batch of more samples than threads), else the generic path: what
    /// [`simulate_theta`], [`simulate_joints`] and the rollout Jacobians use.
    Auto,
    /// The generic kernels, one sample at a time per thread: the reference of the batch path.
    Generic,
    /// The batch path ([`crate::lanes`]), up to [`crate::lanes::lane_count`] samples per group
    /// (4 for a small batch on AVX-512, one on the baseline instruction set), each lane on its
    /// own sample's rope; each lane's frames
    /// and status are the generic path's bit for bit. An error for a model of more joints than
    /// it takes.
    Batch,
}

impl Kernels {
    /// The names [`Kernels::from_name`] takes, in variant order.
    pub const NAMES: [&'static str; 3] = ["auto", "generic", "batch"];

    /// Whether these kernels run a batch of `b` rollouts of `structure` on the batch path with
    /// `threads` threads; an error for [`Kernels::Batch`] on a model the batch path does not
    /// take. On [`Kernels::Auto`], a batch of no more samples than threads runs on the generic
    /// path: each sample has a thread of its own there, where a group of lanes costs its thread
    /// more than one sample does (the tail of a refinement, a lone goal).
    fn batch_path(self, structure: &WhipModel, b: usize, threads: usize) -> Result<bool> {
        Ok(self.lanes_take(structure)? && (self == Kernels::Batch || b > threads))
    }

    /// Whether these kernels run `structure` on the batch path whatever the batch (the tangent
    /// rollouts, whose lanes a batch of any size fills); an error for [`Kernels::Batch`] on a
    /// model the batch path does not take.
    fn lanes_take(self, structure: &WhipModel) -> Result<bool> {
        use crate::lanes::{lane_count, MAX_JOINTS};
        let fits = structure.n_joints() <= MAX_JOINTS;
        match self {
            Kernels::Generic => Ok(false),
            Kernels::Auto => Ok(fits && lane_count() > 1),
            Kernels::Batch if fits => Ok(true),
            Kernels::Batch => Err(Error::value("kernels", format!("'auto' or 'generic' for a model of {} joints (the batch path takes at most {MAX_JOINTS})", structure.n_joints()), "'batch'")),
        }
    }

    /// The kernels named `name` (one of [`Kernels::NAMES`]); `what` names the argument in the
    /// error.
    pub fn from_name(what: &str, name: &str) -> Result<Kernels> {
        match name {
            "auto" => Ok(Kernels::Auto),
            "generic" => Ok(Kernels::Generic),
            "batch" => Ok(Kernels::Batch),
            _ => Err(Error::value(what, "'auto', 'generic' or 'batch'", format!("'{name}'"))),
        }
    }
}

/// Rollouts driven by θ (B, m, S): each joint follows the filtered set points of its row, the
/// `S` segments splitting the horizon `opts.steps · opts.dt` equally; the rope starts hanging at
/// rest.
pub fn simulate_theta(model: &WhipModel, theta: &[f64], n_segments: usize, opts: RolloutOptions, threads: Option<usize>) -> Result<RolloutBatch> {
    simulate_theta_models(&SampleModels::shared(model), theta, n_segments, opts, threads)
}

/// [`simulate_theta`] with sample `i` on `models.get(i)`.
pub fn simulate_theta_models(models: &SampleModels<'_>, theta: &[f64], n_segments: usize, opts: RolloutOptions, threads: Option<usize>) -> Result<RolloutBatch> {
    simulate_theta_on(Kernels::Auto, models, theta, n_segments, opts, threads)
}

/// [`simulate_theta_models`] on the given kernels.
pub fn simulate_theta_on(kernels: Kernels, models: &SampleModels<'_>, theta: &[f64], n_segments: usize, opts: RolloutOptions, threads: Option<usize>) -> Result<RolloutBatch> {
    let structure = models.structure();
    let per_sample = structure.n_joints() * n_segments;
    let b = batch_of("theta", theta, per_sample, &format!("(B, {}, {n_segments})", structure.n_joints()))?;
    let horizon = opts.steps as f64 * opts.dt;
    let rest = vec![0.0; 2 * structure.n_rope()];
    let path = |i: usize, model: &WhipModel| {
        FilteredSteps::new(&theta[i * per_sample..(i + 1) * per_sample], model.n_joints(), n_segments, horizon, model.description.actuation.filter_bandwidth)
    };
    prescribed_batch(kernels, models, b, path, |_| rest.clone(), opts, threads)
}

/// Rollouts of `b` samples whose joints follow `path(i, model of i)` from the rope state `x0(i)`
/// (2r), on `kernels`.
fn prescribed_batch<P: JointPath<f64>>(
    kernels: Kernels,
    models: &SampleModels<'_>,
    b: usize,
    path: impl Fn(usize, &WhipModel) -> P + Sync,
    x0: impl Fn(usize) -> Vec<f64> + Sync,
    opts: RolloutOptions,
    threads: Option<usize>,
) -> Result<RolloutBatch> {
    let generic = |ws: &mut Workspace<f64>, model: &WhipModel, i: usize| record(model, &mut Prescribed::new(model, ws, &path(i, model)), &x0(i), &opts);
    rollout_batch(kernels, models, b, &opts, threads, generic, |lanes, members, lane_models| {
        let paths: Vec<P> = members.clone().zip(lane_models).map(|(i, model)| path(i, model)).collect();
        let states: Vec<Vec<f64>> = members.map(&x0).collect();
        crate::lanes::dispatch_on(lanes, RolloutGroup::<_, false> { structure: models.structure(), models: lane_models, inputs: &paths, x0: &states, opts: &opts })
    })
}

/// Rollouts of `b` samples on `kernels`: `generic(workspace, model of i, i)` runs sample `i` on
/// the generic path, `group(lanes, members, their models)` a group of samples on the batch path
/// with `lanes` lanes ([`rollout_lanes`]; `None` where their models cannot share the kernels,
/// never from [`SampleModels`]; the group then runs on the generic path).
fn rollout_batch(
    kernels: Kernels,
    models: &SampleModels<'_>,
    b: usize,
    opts: &RolloutOptions,
    threads: Option<usize>,
    generic: impl Fn(&mut Workspace<f64>, &WhipModel, usize) -> SampleFrames + Sync,
    group: impl Fn(usize, std::ops::Range<usize>, &[&WhipModel]) -> Option<Vec<SampleFrames>> + Sync,
) -> Result<RolloutBatch> {
    models.check_batch(b)?;
    let structure = models.structure();
    let pool = pool_threads(threads)?;
    if !kernels.batch_path(structure, b, pool)? {
        return per_sample(models, b, opts, threads, generic);
    }
    let lanes = rollout_lanes(b, pool, crate::lanes::lane_counts());
    let groups = per_group(models, b, lanes, threads, |members, lane_models| {
        on_lanes(kernels, members.len()).then(|| group(lanes, members.clone(), lane_models)).flatten().unwrap_or_else(|| {
            let mut ws = Workspace::new(structure);
            members.zip(lane_models).map(|(i, model)| generic(&mut ws, model, i)).collect()
        })
    })?;
    Ok(gather(b, opts, groups.into_iter().flatten().collect()))
}

/// `run(members, their models)` for every group of `lanes` consecutive samples of a batch of
/// `b` (the last one partial), in parallel; the results in the order of the groups.
fn per_group<R: Send>(
    models: &SampleModels<'_>,
    b: usize,
    lanes: usize,
    threads: Option<usize>,
    run: impl Fn(std::ops::Range<usize>, &[&WhipModel]) -> Vec<R> + Sync,
) -> Result<Vec<Vec<R>>> {
    with_threads(threads, || {
        (0..b.div_ceil(lanes))
            .into_par_iter()
            .map(|g| {
                let members = g * lanes..((g + 1) * lanes).min(b);
                let owned: Vec<_> = members.clone().map(|i| models.get(i)).collect();
                let lane_models: Vec<&WhipModel> = owned.iter().map(|m| &**m).collect();
                run(members, &lane_models)
            })
            .collect()
    })
}

/// The time of a group of `lanes` lanes relative to one of the widest of `counts`
/// ([`crate::lanes::lane_counts`]).
fn group_time(lanes: usize, counts: &[usize]) -> f64 {
    if lanes == counts[0] { 1.0 } else { crate::lanes::NARROW_GROUP_TIME }
}

/// Of `plans` (a plan, its number of groups of lanes, the time of one group), the one whose
/// groups finish first on `threads` threads, each running one group after another; the first
/// of equals. A plan changes no result, only the time.
fn fastest<T>(plans: impl IntoIterator<Item = (T, usize, f64)>, threads: usize) -> T {
    let finish = |groups: usize, time: f64| groups.div_ceil(threads.max(1)) as f64 * time;
    plans.into_iter().fold(None, |best: Option<(T, f64)>, (plan, groups, time)| match best {
        Some((_, t)) if t <= finish(groups, time) => best,
        _ => Some((plan, finish(groups, time))),
    }).expect("at least one plan").0
}

/// The lane count of the groups of `b` plain rollouts on `threads` threads, of `counts`
/// ([`crate::lanes::lane_counts`]): on AVX-512, 8 lanes, or 4 where more groups on more threads
/// finish first (5 to 8 samples on 2 threads).
fn rollout_lanes(b: usize, threads: usize, counts: &[usize]) -> usize {
    fastest(counts.iter().map(|&lanes| (lanes, b.div_ceil(lanes), group_time(lanes, counts))), threads)
}

/// The number of threads that [`with_threads`]`(threads, …)` runs on.
fn pool_threads(threads: Option<usize>) -> Result<usize> {
    match threads {
        Some(n) => Ok(n),
        None if rayon::current_thread_index().is_some() => Ok(rayon::current_num_threads()),
        None => Ok(process_pool()?.current_num_threads()),
    }
}

/// Whether a group of `members` samples runs on the batch path: always on [`Kernels::Batch`]; on
/// [`Kernels::Auto`] unless it is a lone sample (the last of a batch, or a batch of one), which
/// would pay for every lane and runs faster on the generic path. Either gives the same bits.
fn on_lanes(kernels: Kernels, members: usize) -> bool {
    kernels == Kernels::Batch || members > 1
}

/// `run(workspace, model of i, i)` for every sample `i < b` on the generic path, in parallel.
fn per_sample(
    models: &SampleModels<'_>,
    b: usize,
    opts: &RolloutOptions,
    threads: Option<usize>,
    run: impl Fn(&mut Workspace<f64>, &WhipModel, usize) -> SampleFrames + Sync,
) -> Result<RolloutBatch> {
    let samples = with_threads(threads, || (0..b).into_par_iter().map_init(|| Workspace::new(models.structure()), |ws, i| run(ws, &models.get(i), i)).collect())?;
    Ok(gather(b, opts, samples))
}

/// A group of rollouts for the batch path: lane l on `models[l]` driven by `inputs[l]` from
/// `x0[l]`; `structure` gives what the lanes share. The inputs are joint paths
/// (`integrate::Prescribed`, the state the rope's, 2r) or, with `TORQUE`, joint torques
/// (`integrate::TorqueDriven`, the state everything, 2n); a parameter, not a field, so that the
/// branch is known where each job is compiled.
struct RolloutGroup<'a, P, const TORQUE: bool> {
    structure: &'a WhipModel,
    models: &'a [&'a WhipModel],
    inputs: &'a [P],
    x0: &'a [Vec<f64>],
    opts: &'a RolloutOptions,
}

impl<P: JointPath<f64>, const TORQUE: bool> crate::lanes::LaneJob for RolloutGroup<'_, P, TORQUE> {
    /// `None` when the lanes' models cannot share the kernels ([`crate::lanes::dynamics::LaneRopes::of`]).
    type Output = Option<Vec<SampleFrames>>;
    #[inline(always)]
    fn run<S: pulp::Simd, const FMA: bool>(self, simd: S) -> Option<Vec<SampleFrames>> {
        let RolloutGroup { structure, models, inputs, x0, opts } = self;
        let ropes = crate::lanes::dynamics::LaneRopes::of(simd, structure, models)?;
        let mut frames: Vec<SampleFrames> = models.iter().map(|model| SampleFrames::empty(model, opts)).collect();
        let (mut pts, mut vel) = (vec![Vector3::zeros(); structure.n_points()], vec![Vector3::zeros(); structure.n_points()]);
        let x0: Vec<&[f64]> = x0.iter().map(Vec::as_slice).collect();
        let on_frame = |(lane, k, _, q, qd, tau): crate::lanes::rollout::FrameOfLane<'_>| {
            frames[lane].write(models[lane], k, q, qd, tau, &mut pts, &mut vel);
        };
        let status = if TORQUE {
            crate::lanes::rollout::torque_rollout_lanes::<S, FMA, _>(simd, structure, &ropes, inputs, &x0, opts, on_frame)
        } else {
            crate::lanes::rollout::rollout_lanes::<S, FMA, _>(simd, structure, &ropes, inputs, &x0, opts, on_frame)
        };
        for (f, s) in frames.iter_mut().zip(status) {
            f.status = s;
        }
        Some(frames)
    }
}

/// Rollouts whose joints follow the C² cubic spline through `joint_knots` (B, K, m) at
/// `knot_times` (K,) (zero velocity at t = 0, held after the last knot); the rope starts at
/// `rope_q0`, `rope_qd0` (B, r) or hanging at rest.
pub fn simulate_joints(
    model: &WhipModel,
    knot_times: &[f64],
    joint_knots: &[f64],
    rope_q0: Option<&[f64]>,
    rope_qd0: Option<&[f64]>,
    opts: RolloutOptions,
    threads: Option<usize>,
) -> Result<RolloutBatch> {
    simulate_joints_models(&SampleModels::shared(model), knot_times, joint_knots, rope_q0, rope_qd0, opts, threads)
}

/// [`simulate_joints`] with sample `i` on `models.get(i)`.
pub fn simulate_joints_models(
    models: &SampleModels<'_>,
    knot_times: &[f64],
    joint_knots: &[f64],
    rope_q0: Option<&[f64]>,
    rope_qd0: Option<&[f64]>,
    opts: RolloutOptions,
    threads: Option<usize>,
) -> Result<RolloutBatch> {
    simulate_joints_on(Kernels::Auto, models, knot_times, joint_knots, (rope_q0, rope_qd0), opts, threads)
}

/// [`simulate_joints_models`] on the given kernels; `rope_state` is `(rope_q0, rope_qd0)`.
pub fn simulate_joints_on(
    kernels: Kernels,
    models: &SampleModels<'_>,
    knot_times: &[f64],
    joint_knots: &[f64],
    rope_state: (Option<&[f64]>, Option<&[f64]>),
    opts: RolloutOptions,
    threads: Option<usize>,
) -> Result<RolloutBatch> {
    check_knot_times(knot_times)?;
    let structure = models.structure();
    let (m, r, k) = (structure.n_joints(), structure.n_rope(), knot_times.len());
    let b = batch_of("joint_knots", joint_knots, k * m, &format!("(B, {k}, {m})"))?;
    let q0 = optional_rows("rope_q0", rope_state.0, b, r, &format!("(B, {r})"))?;
    let qd0 = optional_rows("rope_qd0", rope_state.1, b, r, &format!("(B, {r})"))?;
    let path = |i: usize, _: &WhipModel| CubicSpline::new(knot_times, &joint_knots[i * k * m..(i + 1) * k * m], m);
    prescribed_batch(kernels, models, b, path, |i| initial_state(q0, qd0, r, i), opts, threads)
}

/// Rollouts driven by joint torques: `torque_knots` (B, K, m) [N·m] at `knot_times` (K,),
/// interpolated like joint paths; the state starts at `q0`, `qd0` (B, n) or at rest at 0.
pub fn simulate_torques(
    model: &WhipModel,
    knot_times: &[f64],
    torque_knots: &[f64],
    q0: Option<&[f64]>,
    qd0: Option<&[f64]>,
    opts: RolloutOptions,
    threads: Option<usize>,
) -> Result<RolloutBatch> {
    simulate_torques_models(&SampleModels::shared(model), knot_times, torque_knots, q0, qd0, opts, threads)
}

/// [`simulate_torques`] with sample `i` on `models.get(i)`.
pub fn simulate_torques_models(
    models: &SampleModels<'_>,
    knot_times: &[f64],
    torque_knots: &[f64],
    q0: Option<&[f64]>,
    qd0: Option<&[f64]>,
    opts: RolloutOptions,
    threads: Option<usize>,
) -> Result<RolloutBatch> {
    simulate_torques_on(Kernels::Auto, models, knot_times, torque_knots, (q0, qd0), opts, threads)
}

/// [`simulate_torques_models`] on the given kernels; `state` is `(q0, qd0)`.
pub fn simulate_torques_on(
    kernels: Kernels,
    models: &SampleModels<'_>,
    knot_times: &[f64],
    torque_knots: &[f64],
    state: (Option<&[f64]>, Option<&[f64]>),
    opts: RolloutOptions,
    threads: Option<usize>,
) -> Result<RolloutBatch> {
    let (q0, qd0) = state;
    check_knot_times(knot_times)?;
    let structure = models.structure();
    let (m, n, k) = (structure.n_joints(), structure.ndof(), knot_times.len());
    let b = batch_of("torque_knots", torque_knots, k * m, &format!("(B, {k}, {m})"))?;
    let q0 = optional_rows("q0", q0, b, n, &format!("(B, {n})"))?;
    let qd0 = optional_rows("qd0", qd0, b, n, &format!("(B, {n})"))?;
    let input = |i: usize| CubicSpline::new(knot_times, &torque_knots[i * k * m..(i + 1) * k * m], m);
    let generic = |ws: &mut Workspace<f64>, model: &WhipModel, i: usize| record(model, &mut TorqueDriven::new(model, ws, &input(i)), &initial_state(q0, qd0, n, i), &opts);
    rollout_batch(kernels, models, b, &opts, threads, generic, |lanes, members, lane_models| {
        let inputs: Vec<CubicSpline<f64>> = members.clone().map(input).collect();
        let states: Vec<Vec<f64>> = members.map(|i| initial_state(q0, qd0, n, i)).collect();
        crate::lanes::dispatch_on(lanes, RolloutGroup::<_, true> { structure, models: lane_models, inputs: &inputs, x0: &states, opts: &opts })
    })
}

/// Maps `f` over the rows of `q` (B, n) in parallel and concatenates the results.
fn per_configuration(
    model: &WhipModel,
    what: &str,
    q: &[f64],
    threads: Option<usize>,
    f: impl Fn(&[f64]) -> Vec<f64> + Sync + Send,
) -> Result<Vec<f64>> {
    let n = model.ndof();
    batch_of(what, q, n, &format!("(B, {n})"))?;
    let rows: Vec<Vec<f64>> = with_threads(threads, || q.par_chunks(n).map(&f).collect())?;
    Ok(rows.concat())
}

/// Tip poses (B, 4, 4) at configurations `q` (B, n).
pub fn tip_pose(model: &WhipModel, q: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
    per_configuration(model, "q", q, threads, |q| {
        let m = kinematics::tip_pose(model, q).to_matrix();
        (0..16).map(|i| m[(i / 4, i % 4)]).collect()
    })
}

/// Arm points (B, m + 1, 3): the base and the tip of each link \[m\], at configurations `q` (B, n).
pub fn arm_points(model: &WhipModel, q: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
    per_configuration(model, "q", q, threads, |q| kinematics::arm_points(model, q).iter().flat_map(|p| [p[0], p[1], p[2]]).collect())
}

/// Mass matrices (B, n, n) at configurations `q` (B, n).
pub fn mass_matrix(model: &WhipModel, q: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
    let zero = vec![0.0; model.ndof()];
    per_configuration(model, "q", q, threads, |q| {
        let mut ws = Workspace::new(model);
        assemble(model, &mut ws, q, &zero);
        ws.mass.clone()
    })
}

/// Total energies (B,) \[J\] at `q`, `qd` (B, n).
pub fn energy(model: &WhipModel, q: &[f64], qd: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
    let n = model.ndof();
    let b = batch_of("q", q, n, &format!("(B, {n})"))?;
    optional_rows("qd", Some(qd), b, n, &format!("(B, {n})"))?;
    with_threads(threads, || q.par_chunks(n).zip(qd.par_chunks(n)).map(|(q, qd)| dynamics::energy(model, q, qd)).collect())
}

/// Checks `q`, `qd`, `qdd` (B, n each) and returns B.
fn state_rows(model: &WhipModel, q: &[f64], qd: &[f64], qdd: &[f64]) -> Result<usize> {
    let n = model.ndof();
    let shape = format!("(B, {n})");
    let b = batch_of("q", q, n, &shape)?;
    optional_rows("qd", Some(qd), b, n, &shape)?;
    optional_rows("qdd", Some(qdd), b, n, &shape)?;
    crate::error::check_finite("qd", qd)?;
    crate::error::check_finite("qdd", qdd)?;
    Ok(b)
}

/// Inverse dynamics `τ = ID(q, q̇, q̈) = M(q) q̈ − F(q, q̇) + K q + D q̇` (B, n) at `q`, `qd`,
/// `qdd` (B, n each), by [`rnea`](crate::rnea::rnea): the generalised force that realises `q̈`
/// (joint torques \[N·m\] in the joint rows; zero in the rope rows along any trajectory the
/// prescribed-joint simulator produces, since nothing actuates the rope).
pub fn inverse_dynamics(model: &WhipModel, q: &[f64], qd: &[f64], qdd: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
    let n = model.ndof();
    state_rows(model, q, qd, qdd)?;
    let rows: Vec<Vec<f64>> = with_threads(threads, || {
        q.par_chunks(n)
            .zip(qd.par_chunks(n))
            .zip(qdd.par_chunks(n))
            .map(|((q, qd), qdd)| {
                let mut ws = crate::rnea::RneaWorkspace::<f64>::new();
                let mut tau = vec![0.0; n];
                crate::rnea::rnea(model, &mut ws, q, qd, qdd, &mut tau);
                tau
            })
            .collect()
    })?;
    Ok(rows.concat())
}

/// [`inverse_dynamics`] and its exact derivatives `[∂τ/∂q, ∂τ/∂q̇, ∂τ/∂q̈]` (B, n, 3n): the same
/// `rnea` run on forward-mode duals, [`tangent::CHUNK`] input directions per pass
/// (`∂τ/∂q̈ = M(q)`, which the tests check).
pub fn inverse_dynamics_jacobian(model: &WhipModel, q: &[f64], qd: &[f64], qdd: &[f64], threads: Option<usize>) -> Result<(Vec<f64>, Vec<f64>)> {
    use crate::scalar::Dual;
    const C: usize = tangent::CHUNK;
    let n = model.ndof();
    state_rows(model, q, qd, qdd)?;
    let rows: Vec<(Vec<f64>, Vec<f64>)> = with_threads(threads, || {
        q.par_chunks(n)
            .zip(qd.par_chunks(n))
            .zip(qdd.par_chunks(n))
            .map(|((q, qd), qdd)| {
                let mut ws = crate::rnea::RneaWorkspace::<Dual<C>>::new();
                let mut tau = vec![Dual::constant(0.0); n];
                let mut value = vec![0.0; n];
                let mut jac = vec![0.0; n * 3 * n];
                for first in (0..3 * n).step_by(C) {
                    // Input k of the stacked (q, q̇, q̈) is seeded as direction k − first.
                    let seed = |values: &[f64], offset: usize| -> Vec<Dual<C>> {
                        values
                            .iter()
                            .enumerate()
                            .map(|(i, &v)| {
                                let k = offset + i;
                                if k >= first && k < first + C { Dual::variable(v, k - first) } else { Dual::constant(v) }
                            })
                            .collect()
                    };
                    let (dq, dqd, dqdd) = (seed(q, 0), seed(qd, n), seed(qdd, 2 * n));
                    crate::rnea::rnea(model, &mut ws, &dq, &dqd, &dqdd, &mut tau);
                    for (r, t) in tau.iter().enumerate() {
                        value[r] = t.re;
                        for d in 0..C.min(3 * n - first) {
                            jac[r * 3 * n + first + d] = t.eps[d];
                        }
                    }
                }
                (value, jac)
            })
            .collect()
    })?;
    let (values, jacs): (Vec<Vec<f64>>, Vec<Vec<f64>>) = rows.into_iter().unzip();
    Ok((values.concat(), jacs.concat()))
}

/// Body-frame tip Jacobians (B, 6, n), `[ω; v]` rows: `d g_tip = g_tip · hat(J dq)`.
pub fn tip_jacobian(model: &WhipModel, q: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
    let n = model.ndof();
    per_configuration(model, "q", q, threads, |q| {
        let mut jac = vec![V6::zeros(); n];
        kinematics::tip_jacobian(model, q, &mut jac);
        (0..6 * n).map(|i| jac[i % n][i / n]).collect()
    })
}

/// World tip-position Jacobians (B, 3, n): `d p_tip = R_tip J_v dq`.
pub fn tip_position_jacobian(model: &WhipModel, q: &[f64], threads: Option<usize>) -> Result<Vec<f64>> {
    let n = model.ndof();
    per_configuration(model, "q", q, threads, |q| {
        let mut jac = vec![V6::zeros(); n];
        let g = kinematics::tip_jacobian(model, q, &mut jac);
        let mut out = vec![0.0; 3 * n];
        for (c, col) in jac.iter().enumerate() {
            let v = g.r * lin(col);
            for k in 0..3 {
                out[k * n + c] = v[k];
            }
        }
        out
    })
}

/// Parses a (4, 4) row-major rigid transformation, checking that it is one.
fn parse_pose(what: &str, m: &[f64]) -> Result<Se3<f64>> {
    let r = Matrix3::from_fn(|i, j| m[i * 4 + j]);
    let p = Vector3::new(m[3], m[7], m[11]);
    let bottom = [m[12], m[13], m[14], m[15]];
    let orth = (r.transpose() * r - Matrix3::identity()).amax();
    if bottom != [0.0, 0.0, 0.0, 1.0] || orth > 1e-6 || r.determinant() < 0.0 {
        return Err(Error::value(what, "rigid transformations (rotation block orthonormal with det +1, last row [0, 0, 0, 1])", format!("a matrix with |RᵀR − I| = {orth:.3e}, last row {bottom:?}")));
    }
    Ok(Se3 { r, p })
}

/// SE(3) log errors `δ = log(goal⁻¹ g_tip(q))` (B, 6) and `dδ/dq` (B, 6, n) for `q` (B, n) and
/// `goal` (B, 4, 4).
pub fn tip_log_error(model: &WhipModel, q: &[f64], goal: &[f64], threads: Option<usize>) -> Result<(Vec<f64>, Vec<f64>)> {
    let n = model.ndof();
    let b = batch_of("q", q, n, &format!("(B, {n})"))?;
    optional_rows("goal_pose", Some(goal), b, 16, "(B, 4, 4)")?;
    let goals = goal.chunks(16).map(|g| parse_pose("goal_pose", g)).collect::<Result<Vec<_>>>()?;
    let rows: Vec<(V6<f64>, Vec<f64>)> =
        with_threads(threads, || q.par_chunks(n).zip(goals.par_iter()).map(|(q, g)| tangent::tip_log_error(model, q, g)).collect())?;
    let mut delta = Vec::with_capacity(6 * b);
    let mut jac = Vec::with_capacity(6 * n * b);
    for (d, j) in rows {
        delta.extend(d.iter());
        jac.extend(j);
    }
    Ok((delta, jac))
}

/// Final tip positions and their derivatives with respect to rollout parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct TipJacobian {
    /// tip(T) (B, 3) \[m\].
    pub tip: Vec<f64>,
    /// d tip(T) / d params (B, 3, params…) row-major.
    pub jac: Vec<f64>,
    /// Per sample.
    pub status: Vec<Status>,
}

fn tip_jacobians(batch: usize, results: Vec<(Status, [f64; 3], Vec<f64>)>) -> TipJacobian {
    let mut out = TipJacobian { tip: Vec::with_capacity(3 * batch), jac: Vec::new(), status: Vec::with_capacity(batch) };
    for (s, tip, jac) in results {
        out.tip.extend(tip);
        out.jac.extend(jac);
        out.status.push(s);
    }
    out
}

/// [`tangent::rollout_tip_jacobian`] of `b` samples, sample `i` on `models.get(i)` along
/// `params(i)`, on `kernels`, each with the generic bits.
///
/// On the batch path a task is a group of lanes, each a sample with some of its parameters
/// seeded ([`crate::lanes::tangent`]; [`jacobian_lanes`] chooses how many lanes and
/// parameters): the samples of a large batch with all their parameters, those of a small one
/// (the tail of a refinement, a lone goal) with half or one each, on 4 lanes where the CPU has
/// 8, so that fewer lanes are padding and more threads have work. On the generic
/// path a task is one sample's rollout with [`tangent::CHUNK`] tangents, or [`tangent::HALF`]
/// when there are fewer samples than threads. A dual's tangents are computed apart from each
/// other, so the chunks give the same bits whatever their width, and neither the thread count
/// nor the batch around a sample changes its result.
fn tip_jacobian_batch<'p>(
    kernels: Kernels,
    models: &SampleModels<'_>,
    b: usize,
    params: impl Fn(usize) -> PathParams<'p> + Sync,
    opts: &RolloutOptions,
    threads: Option<usize>,
) -> Result<TipJacobian> {
    use crate::lanes::tangent::{lane_chunks, JacobianChunkGroup, LaneChunk};
    use tangent::{rollout_jacobian_chunk, JacobianChunk, TipJacobianOfSample, CHUNK, HALF};
    models.check_batch(b)?;
    let structure = models.structure();
    let p = if b == 0 { 0 } else { params(0).len() };
    let pool = pool_threads(threads)?;
    let generic = |i: usize, cols: std::ops::Range<usize>| {
        if cols.len() <= HALF {
            rollout_jacobian_chunk::<HALF>(&models.get(i), params(i), cols, opts)
        } else {
            rollout_jacobian_chunk::<CHUNK>(&models.get(i), params(i), cols, opts)
        }
    };
    let on_batch_path = kernels.lanes_take(structure)?;
    let (lanes, width) = if on_batch_path { jacobian_lanes(b, p, pool, crate::lanes::lane_counts()) } else { (1, if b < pool { HALF } else { CHUNK }) };
    // Each sample's chunks, in the order of `lane_chunks`.
    let tasks: Vec<(usize, std::ops::Range<usize>)> = lane_chunks(b, p, width).collect();
    let done: Vec<Vec<JacobianChunk>> = if !on_batch_path {
        with_threads(threads, || tasks.par_iter().map(|(i, cols)| vec![generic(*i, cols.clone())]).collect())?
    } else {
        with_threads(threads, || {
            tasks
                .par_chunks(lanes)
                .map(|group| {
                    let owned: Vec<_> = group.iter().map(|(i, _)| models.get(*i)).collect();
                    let chunks: Vec<LaneChunk<'_>> = group.iter().zip(&owned).map(|((i, cols), model)| LaneChunk { model, params: params(*i), cols: cols.clone() }).collect();
                    let job = JacobianChunkGroup { structure, lanes: &chunks, opts };
                    // A lone lane, or models the kernels cannot mix with the structure (never
                    // from `SampleModels`), on the generic path.
                    on_lanes(kernels, group.len()).then(|| crate::lanes::dispatch_on(lanes, job)).flatten().unwrap_or_else(|| group.iter().map(|(i, cols)| generic(*i, cols.clone())).collect())
                })
                .collect()
        })?
    };
    let mut samples: Vec<TipJacobianOfSample> = (0..b).map(|_| TipJacobianOfSample::unfinished(p)).collect();
    for ((i, _), chunk) in tasks.iter().zip(done.into_iter().flatten()) {
        samples[*i].record(chunk);
    }
    Ok(tip_jacobians(b, samples.into_iter().map(TipJacobianOfSample::into_parts).collect()))
}

/// The lane count (of `counts`, [`crate::lanes::lane_counts`]) and the tangents each lane seeds
/// in a Jacobian batch of `b` samples of `p` parameters on `threads` threads: of
/// [`tangent::CHUNK`], [`tangent::HALF`] and 1, the pair whose groups of lanes finish first, by
/// the time of a group of each width relative to one of `CHUNK` (`examples/profile_tangent.rs`
/// on the AVX-512 Xeon, docs/performance.md). The widest of equals: it does the least work in
/// all.
fn jacobian_lanes(b: usize, p: usize, threads: usize, counts: &[usize]) -> (usize, usize) {
    const WIDTH_TIME: [(usize, f64); 3] = [(tangent::CHUNK, 1.0), (tangent::HALF, 0.79), (1, 0.37)];
    let plans = counts.iter().flat_map(|&lanes| {
        WIDTH_TIME.iter().map(move |&(width, time)| ((lanes, width), (b * p.div_ceil(width)).div_ceil(lanes), group_time(lanes, counts) * time))
    });
    fastest(plans, threads)
}

/// tip(T) (B, 3) and d tip(T)/dθ (B, 3, m, S) of θ-driven rollouts (exact, forward mode).
pub fn rollout_jacobian_theta(model: &WhipModel, theta: &[f64], n_segments: usize, dt: f64, steps: usize, threads: Option<usize>) -> Result<TipJacobian> {
    rollout_jacobian_theta_models(&SampleModels::shared(model), theta, n_segments, dt, steps, threads)
}

/// [`rollout_jacobian_theta`] with sample `i` on `models.get(i)`.
pub fn rollout_jacobian_theta_models(models: &SampleModels<'_>, theta: &[f64], n_segments: usize, dt: f64, steps: usize, threads: Option<usize>) -> Result<TipJacobian> {
    rollout_jacobian_theta_on(Kernels::Auto, models, theta, n_segments, dt, steps, threads)
}

/// [`rollout_jacobian_theta_models`] on the given kernels.
pub fn rollout_jacobian_theta_on(kernels: Kernels, models: &SampleModels<'_>, theta: &[f64], n_segments: usize, dt: f64, steps: usize, threads: Option<usize>) -> Result<TipJacobian> {
    let m = models.structure().n_joints();
    let per_sample = m * n_segments;
    let b = batch_of("theta", theta, per_sample, &format!("(B, {m}, {n_segments})"))?;
    let opts = RolloutOptions::new(dt, steps as f64 * dt, steps)?;
    tip_jacobian_batch(kernels, models, b, |i| PathParams::Theta { theta: &theta[i * per_sample..(i + 1) * per_sample], segments: n_segments }, &opts, threads)
}

/// tip(T) (B, 3) and d tip(T)/d joint_knots (B, 3, K, m) of spline-driven rollouts.
pub fn rollout_jacobian_joints(model: &WhipModel, knot_times: &[f64], joint_knots: &[f64], dt: f64, steps: usize, threads: Option<usize>) -> Result<TipJacobian> {
    rollout_jacobian_joints_models(&SampleModels::shared(model), knot_times, joint_knots, dt, steps, threads)
}

/// [`rollout_jacobian_joints`] with sample `i` on `models.get(i)`.
pub fn rollout_jacobian_joints_models(models: &SampleModels<'_>, knot_times: &[f64], joint_knots: &[f64], dt: f64, steps: usize, threads: Option<usize>) -> Result<TipJacobian> {
    rollout_jacobian_joints_on(Kernels::Auto, models, knot_times, joint_knots, dt, steps, threads)
}

/// [`rollout_jacobian_joints_models`] on the given kernels.
pub fn rollout_jacobian_joints_on(
    kernels: Kernels,
    models: &SampleModels<'_>,
    knot_times: &[f64],
    joint_knots: &[f64],
    dt: f64,
    steps: usize,
    threads: Option<usize>,
) -> Result<TipJacobian> {
    check_knot_times(knot_times)?;
    let (m, k) = (models.structure().n_joints(), knot_times.len());
    let b = batch_of("joint_knots", joint_knots, k * m, &format!("(B, {k}, {m})"))?;
    let opts = RolloutOptions::new(dt, steps as f64 * dt, steps)?;
    tip_jacobian_batch(kernels, models, b, |i| PathParams::Knots { times: knot_times, values: &joint_knots[i * k * m..(i + 1) * k * m] }, &opts, threads)
}

/// Tip paths of a batch and their derivatives with respect to the log rope parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct RopeJacobian {
    /// Batch size `B`.
    pub batch: usize,
    /// Frame times (F,) \[s\].
    pub t: Vec<f64>,
    /// tip(t_k) (B, F, 3) \[m\]; NaN from a divergence on.
    pub tip: Vec<f64>,
    /// d tip(t_k) / d log p (B, F, 3, 4) \[m\], columns in [`crate::ropes::ROPE_PARAMS`] order.
    pub jac: Vec<f64>,
    /// Per sample.
    pub status: Vec<Status>,
}

/// Tip paths (B, F, 3) of θ-driven rollouts (θ (B, m, S), as [`simulate_theta`]) and their exact
/// derivatives by the log rope parameters (B, F, 3, 4), sample `i` on `models.get(i)`'s rope
/// (forward-mode tangents, [`tangent::rollout_rope_tangents`]).
pub fn rope_jacobian_theta(models: &SampleModels<'_>, theta: &[f64], n_segments: usize, opts: RolloutOptions, threads: Option<usize>) -> Result<RopeJacobian> {
    let m = models.structure().n_joints();
    let per_sample = m * n_segments;
    let b = batch_of("theta", theta, per_sample, &format!("(B, {m}, {n_segments})"))?;
    rope_jacobians(models, b, opts, threads, |i| PathParams::Theta { theta: &theta[i * per_sample..(i + 1) * per_sample], segments: n_segments })
}

/// [`rope_jacobian_theta`] for spline-driven rollouts (`joint_knots` (B, K, m) at `knot_times`
/// (K,), as [`simulate_joints`], the rope starting at rest).
pub fn rope_jacobian_joints(models: &SampleModels<'_>, knot_times: &[f64], joint_knots: &[f64], opts: RolloutOptions, threads: Option<usize>) -> Result<RopeJacobian> {
    check_knot_times(knot_times)?;
    let (m, k) = (models.structure().n_joints(), knot_times.len());
    let b = batch_of("joint_knots", joint_knots, k * m, &format!("(B, {k}, {m})"))?;
    rope_jacobians(models, b, opts, threads, |i| PathParams::Knots { times: knot_times, values: &joint_knots[i * k * m..(i + 1) * k * m] })
}

/// The rope tangents of `b` samples, sample `i` on `models.get(i)` along the joint path `path(i)`.
fn rope_jacobians<'p>(models: &SampleModels<'_>, b: usize, opts: RolloutOptions, threads: Option<usize>, path: impl Fn(usize) -> PathParams<'p> + Sync + Send) -> Result<RopeJacobian> {
    models.check_batch(b)?;
    let samples: Vec<RopeTangents> =
        with_threads(threads, || (0..b).into_par_iter().map(|i| tangent::rollout_rope_tangents(&models.get(i), path(i), &opts)).collect())?;
    let f = opts.n_frames();
    let mut out = RopeJacobian {
        batch: b,
        t: frame_times(&opts),
        tip: Vec::with_capacity(b * f * 3),
        jac: Vec::with_capacity(b * f * 3 * N_ROPE_PARAMS),
        status: Vec::with_capacity(b),
    };
    for s in samples {
        out.tip.extend(s.tip);
        out.jac.extend(s.jac);
        out.status.push(s.status);
    }
    Ok(out)
}

/// Joint paths of θ (B, m, S) over `duration` at `times` (F,): (B, F, m, 3) holding
/// `(q, q̇, q̈)` of each joint.
pub fn theta_joint_path(model: &WhipModel, theta: &[f64], n_segments: usize, duration: f64, times: &[f64]) -> Result<Vec<f64>> {
    let m = model.n_joints();
    batch_of("theta", theta, m * n_segments, &format!("(B, {m}, {n_segments})"))?;
    if !(duration.is_finite() && duration > 0.0) {
        return Err(Error::value("duration", "a finite number > 0", duration));
    }
    crate::error::check_finite("times", times)?;
    let bw = model.description.actuation.filter_bandwidth;
    let mut out = Vec::with_capacity(theta.len() / n_segments * times.len() * 3);
    let (mut q, mut qd, mut qdd) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    for th in theta.chunks(m * n_segments) {
        let path = FilteredSteps::new(th, m, n_segments, duration, bw);
        for &t in times {
            path.eval(t, &mut q, &mut qd, &mut qdd);
            for j in 0..m {
                out.extend([q[j], qd[j], qdd[j]]);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plans of small batches on 2 threads of an AVX-512 CPU (8 or 4 lanes) and of an
    /// AVX2 one, and the rule for equals.
    #[test]
    fn small_batches_spread_over_lanes_and_threads() {
        assert_eq!(fastest([("a", 2, 1.0), ("b", 1, 1.0)], 2), "a");
        assert_eq!(fastest([("a", 3, 1.0), ("b", 1, 1.9)], 2), "b");
        assert_eq!(fastest([("a", 3, 1.0), ("b", 1, 1.9)], 3), "a");
        let (wide, avx2) = ([8, 4], [4]);
        // A lone goal's 8 tangents, one per lane, on two groups of 4 lanes.
        assert_eq!(jacobian_lanes(1, 8, 2, &wide), (4, 1));
        assert_eq!(jacobian_lanes(2, 8, 2, &wide), (8, 1));
        assert_eq!(jacobian_lanes(3, 8, 2, &wide), (4, tangent::HALF));
        assert_eq!(jacobian_lanes(6, 8, 2, &wide), (4, tangent::CHUNK));
        assert_eq!(jacobian_lanes(16, 8, 2, &wide), (8, tangent::CHUNK));
        assert_eq!(jacobian_lanes(1, 8, 1, &wide), (8, 1));
        assert_eq!(jacobian_lanes(1, 8, 2, &avx2), (4, 1));
        assert_eq!(jacobian_lanes(64, 8, 2, &avx2), (4, tangent::CHUNK));
        assert_eq!(rollout_lanes(6, 2, &wide), 4);
        assert_eq!(rollout_lanes(16, 2, &wide), 8);
        assert_eq!(rollout_lanes(1000, 2, &wide), 8);
        assert_eq!(rollout_lanes(6, 2, &avx2), 4);
    }
}
