//! `FmsSim`: one episode of a line, driven epoch by epoch.

use super::{
    exact_len, ffi_boundary, out_ptr, req, req_mut, robot_index, slice_mut, FfiError, FmsLine,
    FmsPlantState, FmsStatus,
};
use crate::env::ObsLayout;
use crate::sim::{EpisodeMetrics, Sim};
use std::ffi::c_char;

/// A simulator of one line, run from decision epoch to decision epoch.
/// Made by `fms_sim_new`, freed by `fms_sim_free`. One thread at a time: a
/// sim may move between threads, but calls on one sim must not overlap
/// (including `const` ones with mutating ones). Different sims are
/// independent.
pub struct FmsSim {
    pub(crate) sim: Sim,
    /// What `fms_sim_plant_state` points `machine_ready_s` and `released`
    /// at: copies refreshed at each call (the simulator keeps them in other
    /// terms). Sized at creation; never reallocated.
    extras: std::cell::RefCell<(Vec<f64>, Vec<f64>)>,
    /// The copy `fms_sim_act_epoch` applies a joint assignment on first.
    scratch: Option<Box<Sim>>,
    /// The trace callback (`fms_sim_set_trace`).
    pub(crate) trace_sink: Option<super::trace::TraceSink>,
}

impl FmsSim {
    pub(crate) fn new(sim: Sim) -> FmsSim {
        let (m, l) = (sim.line().n_machines(), sim.line().n_products());
        FmsSim {
            sim,
            extras: std::cell::RefCell::new((vec![0.0; m], vec![0.0; l])),
            scratch: None,
            trace_sink: None,
        }
    }
}

thread_local! {
    /// Scratch for masks (grown on first use per thread, then reused).
    static MASK: std::cell::RefCell<Vec<bool>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The result of `fms_sim_advance`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FmsStep {
    /// Simulation time at the new epoch (or the end of the shift), seconds.
    pub time_s: f64,
    /// Reward of Eq. 6 for the interval since the previous epoch.
    pub reward: f64,
    /// 1 when the shift has ended, else 0.
    pub done: u8,
}

/// Observation layouts, for `fms_sim_observe_layout` and
/// `FmsTrainOptions.obs_layout` (passed as `uint32_t`).
#[repr(C)]
#[allow(non_camel_case_types)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmsObsLayout {
    /// The paper's observation plus machine flags, buffers, backlog, own
    /// position, opportunity windows and time (`FmsLineInfo.obs_len`).
    FMS_OBS_EXTENDED = 0,
    /// The paper's Eq. 2 (`FmsLineInfo.paper_obs_len`).
    FMS_OBS_PAPER = 1,
    /// The extended observation plus the other robots' distances, idle
    /// share and time until free (`FmsLineInfo.team_obs_len`); it reads
    /// `FmsPlantState.robot_dest` and `robot_free_at`.
    FMS_OBS_TEAM = 2,
}

pub(crate) fn layout_from_u32(v: u32, name: &str) -> Result<ObsLayout, FfiError> {
    match v {
        0 => Ok(ObsLayout::Extended),
        1 => Ok(ObsLayout::Paper),
        2 => Ok(ObsLayout::Team),
        _ => Err(FfiError::arg(
            name,
            format!("{v} is not an observation layout (0 extended, 1 paper, 2 team)"),
        )),
    }
}

/// Make a simulator of `line` for the episode `seed`, already run to its
/// first decision epoch. On success `*out` receives a new sim that the caller
/// owns (free it with `fms_sim_free`); the sim keeps its own reference to the
/// line, so the line may be freed first. `*out` is untouched on failure.
/// Thread-safe (the line may be shared).
#[no_mangle]
pub unsafe extern "C" fn fms_sim_new(
    line: *const FmsLine,
    seed: u64,
    out: *mut *mut FmsSim,
) -> FmsStatus {
    ffi_boundary!("fms_sim_new", {
        // SAFETY: the caller passes NULL or a live line.
        let line = unsafe { req(line, "line") }?.line.clone();
        let out = out_ptr(out, "out")?;
        let sim = FmsSim::new(Sim::new(line, seed));
        // SAFETY: checked by `out_ptr`.
        unsafe { *out = Box::into_raw(Box::new(sim)) };
        Ok(())
    })
}

/// Start a new episode with `seed`, run to its first epoch, reusing all
/// memory. The same seed gives the same failures and orders (common random
/// numbers). Invalidates pointers from `fms_sim_plant_state`.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_reset(sim: *mut FmsSim, seed: u64) -> FmsStatus {
    ffi_boundary!("fms_sim_reset", {
        // SAFETY: the caller passes NULL or a live sim used by no one else.
        let s = unsafe { req_mut(sim, "sim") }?;
        s.sim.reset(seed);
        s.deliver_trace();
        Ok(())
    })
}

/// The robots to decide at this epoch, in robot order (none once the shift
/// has ended). Writes them to `robots[0..*n]` and the count to `*n`.
/// `robots` may be NULL when `cap` is 0. When `cap` is smaller than the count,
/// fails with `FMS_BUFFER_TOO_SMALL`, sets `*n` to the count needed and
/// leaves `robots` untouched; a `cap` of `FmsLineInfo.n_robots` always
/// suffices.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_pending(
    sim: *const FmsSim,
    robots: *mut u32,
    cap: usize,
    n: *mut usize,
) -> FmsStatus {
    ffi_boundary!("fms_sim_pending", {
        // SAFETY: the caller passes NULL or a live sim.
        let sim = &unsafe { req(sim, "sim") }?.sim;
        let n = out_ptr(n, "n")?;
        let pending = sim.pending();
        if cap < pending.len() {
            // SAFETY: checked by `out_ptr`.
            unsafe { *n = pending.len() };
            return Err(FfiError::new(
                FmsStatus::FMS_BUFFER_TOO_SMALL,
                format!(
                    "robots: capacity {cap}, {} robots are pending",
                    pending.len()
                ),
            ));
        }
        // SAFETY: the caller gives `cap >= pending.len()` writable slots.
        let dst = unsafe { slice_mut(robots, pending.len(), "robots") }?;
        dst.copy_from_slice(pending);
        // SAFETY: checked by `out_ptr`.
        unsafe { *n = pending.len() };
        Ok(())
    })
}

/// 1 in `*done` when the shift has ended, else 0.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_done(sim: *const FmsSim, done: *mut u8) -> FmsStatus {
    ffi_boundary!("fms_sim_done", {
        // SAFETY: the caller passes NULL or a live sim.
        let sim = &unsafe { req(sim, "sim") }?.sim;
        let done = out_ptr(done, "done")?;
        // SAFETY: checked by `out_ptr`.
        unsafe { *done = sim.done() as u8 };
        Ok(())
    })
}

/// Simulation time, seconds since the shift began, in `*time_s`.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_time(sim: *const FmsSim, time_s: *mut f64) -> FmsStatus {
    ffi_boundary!("fms_sim_time", {
        // SAFETY: the caller passes NULL or a live sim.
        let sim = &unsafe { req(sim, "sim") }?.sim;
        let time_s = out_ptr(time_s, "time_s")?;
        // SAFETY: checked by `out_ptr`.
        unsafe { *time_s = sim.time_s() };
        Ok(())
    })
}

/// Write `robot`'s observation in the extended layout into `obs`, which must
/// hold exactly `FmsLineInfo.obs_len` floats (`len`).
#[no_mangle]
pub unsafe extern "C" fn fms_sim_observe(
    sim: *const FmsSim,
    robot: u32,
    obs: *mut f32,
    len: usize,
) -> FmsStatus {
    ffi_boundary!("fms_sim_observe", {
        // SAFETY: the caller passes NULL or a live sim and `len` writable floats.
        unsafe { observe(sim, robot, ObsLayout::Extended, obs, len) }
    })
}

/// Write `robot`'s observation in `layout` (an `FmsObsLayout` value) into
/// `obs`, which must hold exactly that layout's length (`len`).
#[no_mangle]
pub unsafe extern "C" fn fms_sim_observe_layout(
    sim: *const FmsSim,
    robot: u32,
    layout: u32,
    obs: *mut f32,
    len: usize,
) -> FmsStatus {
    ffi_boundary!("fms_sim_observe_layout", {
        let layout = layout_from_u32(layout, "layout")?;
        // SAFETY: as in `fms_sim_observe`.
        unsafe { observe(sim, robot, layout, obs, len) }
    })
}

unsafe fn observe(
    sim: *const FmsSim,
    robot: u32,
    layout: ObsLayout,
    obs: *mut f32,
    len: usize,
) -> Result<(), FfiError> {
    // SAFETY: the caller passes NULL or a live sim.
    let sim = &unsafe { req(sim, "sim") }?.sim;
    let line = sim.line();
    let r = robot_index(robot, line.n_robots())?;
    exact_len("len", len, layout.len(line))?;
    // SAFETY: the caller gives `len` writable floats at `obs`.
    let out = unsafe { slice_mut(obs, len, "obs") }?;
    sim.observe(r, layout, out);
    Ok(())
}

/// Write `robot`'s action mask into `mask` (exactly `FmsLineInfo.n_actions`
/// bytes, `len`): 1 where the action is feasible now, else 0. Wait (the last)
/// is always 1; a robot that is not pending, or has acted in this epoch, may
/// only wait.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_action_mask(
    sim: *const FmsSim,
    robot: u32,
    mask: *mut u8,
    len: usize,
) -> FmsStatus {
    ffi_boundary!("fms_sim_action_mask", {
        // SAFETY: the caller passes NULL or a live sim.
        let sim = &unsafe { req(sim, "sim") }?.sim;
        let line = sim.line();
        let r = robot_index(robot, line.n_robots())?;
        exact_len("len", len, line.n_actions())?;
        // SAFETY: the caller gives `len` writable bytes at `mask`.
        let out = unsafe { slice_mut(mask, len, "mask") }?;
        MASK.with(|m| {
            let mut m = m.borrow_mut();
            m.resize(len, false);
            sim.action_mask(r, &mut m);
            for (o, &ok) in out.iter_mut().zip(m.iter()) {
                *o = ok as u8;
            }
        });
        Ok(())
    })
}

/// Apply `action` for the pending `robot` (strict). Robots of one epoch act
/// in robot order, each on the state the robots before it left. An action
/// that is out of range fails with `FMS_INVALID_ARGUMENT`; one the mask
/// forbids (or for a robot that is not pending) with `FMS_INFEASIBLE_ACTION`
/// and a message saying why; either way nothing changes.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_act(sim: *mut FmsSim, robot: u32, action: u32) -> FmsStatus {
    ffi_boundary!("fms_sim_act", {
        // SAFETY: the caller passes NULL or a live sim used by no one else.
        let s = unsafe { req_mut(sim, "sim") }?;
        s.sim.act(robot as usize, action as usize)?;
        s.deliver_trace();
        Ok(())
    })
}

/// Run to the next decision epoch or the end of the shift; pending robots
/// that have not acted wait. Writes time, reward of the interval and whether
/// the shift has ended to `*out`. After the end it returns `done = 1` and a
/// reward of 0 again. Invalidates pointers from `fms_sim_plant_state`.
///
/// Bounded work: when the episode spends its event budget
/// (`fms_sim_set_event_budget`) the call stops there and fails with
/// `FMS_EVENT_BUDGET` (the message names the seed, the events and the time
/// reached; `*out` is untouched); the sim is then done, and every further
/// advance fails the same way until `fms_sim_reset`.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_advance(sim: *mut FmsSim, out: *mut FmsStep) -> FmsStatus {
    ffi_boundary!("fms_sim_advance", {
        // SAFETY: the caller passes NULL or a live sim used by no one else.
        let s = unsafe { req_mut(sim, "sim") }?;
        let out = out_ptr(out, "out")?;
        s.sim.check_events()?;
        let step = s.sim.advance();
        s.deliver_trace();
        s.sim.check_events()?;
        // SAFETY: checked by `out_ptr`.
        unsafe {
            *out = FmsStep {
                time_s: step.time_s,
                reward: step.reward,
                done: step.done as u8,
            }
        };
        Ok(())
    })
}

/// Let every episode of `sim` handle at most `max_events` events (orders,
/// failures, repairs, operation ends, arrivals), from the episode's start;
/// 0 restores the default, 1e8 (twice the most a line that passes
/// validation may need: docs/c-abi.md, "Limits"). An episode that reaches
/// it stops, and `fms_sim_advance` returns `FMS_EVENT_BUDGET`. The budget
/// stays across `fms_sim_reset`. A host that must bound one call's time
/// sets a smaller one (the simulator handles about 10 million events a
/// second).
#[no_mangle]
pub unsafe extern "C" fn fms_sim_set_event_budget(sim: *mut FmsSim, max_events: u64) -> FmsStatus {
    ffi_boundary!("fms_sim_set_event_budget", {
        // SAFETY: the caller passes NULL or a live sim used by no one else.
        let s = unsafe { req_mut(sim, "sim") }?;
        s.sim.set_event_budget(max_events);
        Ok(())
    })
}

#[derive(serde::Serialize)]
struct MetricsJson<'a> {
    line: &'a str,
    #[serde(flatten)]
    metrics: &'a EpisodeMetrics,
}

/// The episode's metrics (so far, if it has not ended) as JSON, the same
/// fields as the command line's per-episode metrics:
/// `{"line": name, "seed", "elapsed_s", "produced": [per type],
/// "demand": [..], "satisfied": [min(produced, demand)], "satisfaction"
/// (sum satisfied / sum demand, in [0, 1]), "ppl", "reward",
/// "machines": [{"busy","down","starved","blocked","waiting"} fractions],
/// "robots": [{"busy","travel"}], "decisions", "events", "downtime_s": [..],
/// "bound" (upper bound on satisfied units), "attainment"}`; a value that is
/// not a number (e.g. a failed bound) is `null`.
///
/// Writes the text and a terminating NUL into `buf` and the bytes written
/// (NUL included) to `*needed`. When `cap` is smaller, fails with
/// `FMS_BUFFER_TOO_SMALL`, sets `*needed` to the size required (NUL
/// included) and leaves `buf` untouched: call once with `buf = NULL, cap = 0`
/// to learn the size. `needed` must not be NULL.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_metrics_json(
    sim: *const FmsSim,
    buf: *mut c_char,
    cap: usize,
    needed: *mut usize,
) -> FmsStatus {
    ffi_boundary!("fms_sim_metrics_json", {
        // SAFETY: the caller passes NULL or a live sim.
        let sim = &unsafe { req(sim, "sim") }?.sim;
        let needed = out_ptr(needed, "needed")?;
        let metrics = sim.metrics();
        let json = serde_json::to_string(&MetricsJson {
            line: &sim.line().name,
            metrics: &metrics,
        })
        .map_err(|e| {
            FfiError::new(
                FmsStatus::FMS_INTERNAL_ERROR,
                format!("metrics to JSON: {e}"),
            )
        })?;
        let size = json.len() + 1;
        if cap < size {
            // SAFETY: checked by `out_ptr`.
            unsafe { *needed = size };
            return Err(FfiError::new(
                FmsStatus::FMS_BUFFER_TOO_SMALL,
                format!("buf: capacity {cap}, the metrics need {size} bytes"),
            ));
        }
        // SAFETY: the caller gives `cap >= size` writable bytes at `buf`.
        let dst = unsafe { slice_mut(buf.cast::<u8>(), size, "buf") }?;
        dst[..json.len()].copy_from_slice(json.as_bytes());
        dst[json.len()] = 0;
        // SAFETY: checked by `out_ptr`.
        unsafe { *needed = size };
        Ok(())
    })
}

/// The sim's own plant state, in the terms of `FmsPlantState`, every field
/// reported (`machine_ready_s` and `released` included), written to `*out`,
/// whose `struct_size` the caller set (`fms_plant_state_init`): the first
/// `struct_size` bytes are written and `struct_size` becomes what was
/// filled. The pointers in it point into the sim (no copy) and are valid
/// until the sim next changes (`fms_sim_act`, `fms_sim_act_epoch`,
/// `fms_sim_advance`, `fms_sim_reset`, `fms_sim_free`) or this call is made
/// again; copy what you need to keep. One thread at a time, as every call
/// on a sim.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_plant_state(
    sim: *const FmsSim,
    out: *mut FmsPlantState,
) -> FmsStatus {
    ffi_boundary!("fms_sim_plant_state", {
        // SAFETY: the caller passes NULL or a live sim.
        let s = unsafe { req(sim, "sim") }?;
        let sim = &s.sim;
        let mut state = FmsPlantState::from_plant(&sim.plant_state());
        let mut extras = s.extras.borrow_mut();
        let (ready, released) = &mut *extras;
        for (j, r) in ready.iter_mut().enumerate() {
            *r = sim.ready_since(j);
        }
        let produced = sim.plant_state().produced;
        for (l, x) in released.iter_mut().enumerate() {
            *x = sim.wip(l) + produced[l];
        }
        state.machine_ready_s = ready.as_ptr();
        state.released = released.as_ptr();
        // SAFETY: the caller gives `struct_size` writable bytes at `out`.
        unsafe { super::write_growable(out, state, "out") }
    })
}

/// Apply a joint assignment, one action per robot (`actions[r]`, exactly
/// `n_robots`, e.g. `FmsAssignment.action` of `fms_policy_decide_epoch` on
/// this sim's plant state), to the epoch as the simulator's own loop
/// would: every robot that is pending and has not acted gets its action
/// (wait included); the tasks are applied in an order in which each is
/// feasible (an assignment may rely on another, e.g. a load that starts at
/// once frees the buffer slot an unload elsewhere needs). A busy robot's
/// entry must be wait. All or nothing: if the assignment is not feasible
/// in any order, nothing changes and the call fails with
/// `FMS_INFEASIBLE_ACTION` naming a robot. One thread at a time.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_act_epoch(
    sim: *mut FmsSim,
    actions: *const u32,
    n: usize,
) -> FmsStatus {
    ffi_boundary!("fms_sim_act_epoch", {
        // SAFETY: the caller passes NULL or a live sim used by no one else.
        let s = unsafe { req_mut(sim, "sim") }?;
        let line = s.sim.line().clone();
        exact_len("n", n, line.n_robots())?;
        // SAFETY: the caller gives `n` readable actions at `actions`.
        let actions = unsafe { super::slice(actions, n, "actions") }?;
        let wait = line.n_actions() - 1;
        for (r, &a) in actions.iter().enumerate() {
            if a as usize >= line.n_actions() {
                return Err(FfiError::arg(
                    "actions",
                    format!(
                        "actions[{r}] = {a} is not an action index below {}",
                        line.n_actions()
                    ),
                ));
            }
            if a as usize != wait && !s.sim.awaits(r) {
                return Err(FfiError::new(
                    FmsStatus::FMS_INFEASIBLE_ACTION,
                    format!("actions[{r}] = {a}: robot {r} is not waiting for a decision"),
                ));
            }
        }
        // The acts in the order they succeed on the copy: replayed on the
        // sim itself when it records a trace (a copy does not record).
        let mut order: Vec<(usize, usize)> = Vec::new();
        let tracing = s.sim.records_trace();
        let work: &mut Sim = match &mut s.scratch {
            Some(w) => {
                w.copy_from(&s.sim);
                w
            }
            None => s.scratch.insert(Box::new(s.sim.clone())),
        };
        // Passes in robot order until every task is applied or a pass
        // applies none (at most n passes).
        let mut left = actions
            .iter()
            .enumerate()
            .filter(|&(r, &a)| a as usize != wait && work.awaits(r))
            .count();
        while left > 0 {
            let mut progress = false;
            for (r, &a) in actions.iter().enumerate() {
                if a as usize != wait && work.awaits(r) && work.act(r, a as usize).is_ok() {
                    left -= 1;
                    progress = true;
                    if tracing {
                        order.push((r, a as usize));
                    }
                }
            }
            if !progress {
                let (r, a) = actions
                    .iter()
                    .enumerate()
                    .find(|&(r, &a)| a as usize != wait && work.awaits(r))
                    .map(|(r, &a)| (r, a))
                    .unwrap_or((0, 0));
                // The reason in the state the other tasks left.
                let why = work
                    .act(r, a as usize)
                    .err()
                    .map_or(String::new(), |e| e.to_string());
                return Err(FfiError::new(
                    FmsStatus::FMS_INFEASIBLE_ACTION,
                    format!("the joint assignment is not feasible in any order: {why}"),
                ));
            }
        }
        for r in 0..actions.len() {
            if work.awaits(r) {
                work.act(r, wait)?;
                if tracing {
                    order.push((r, wait));
                }
            }
        }
        if tracing {
            // The same acts on the same state: each succeeds again.
            for (r, a) in order {
                s.sim.act(r, a)?;
            }
            s.deliver_trace();
        } else if let Some(w) = s.scratch.as_mut() {
            std::mem::swap(&mut s.sim, &mut **w);
        }
        Ok(())
    })
}

/// Free a sim. NULL is fine. The caller must not use `sim` afterwards.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_free(sim: *mut FmsSim) {
    ffi_boundary!(void "fms_sim_free", {
        if !sim.is_null() {
            // SAFETY: made by Box::into_raw in this module, freed once.
            drop(unsafe { Box::from_raw(sim) });
        }
    })
}
