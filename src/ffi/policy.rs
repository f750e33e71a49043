//! `FmsPolicy`: a trained actor, answering decisions from many threads.

use super::{
    exact_len, ffi_boundary, out_ptr, req, robot_index, slice, slice_mut, utf8, FfiError,
    FfiResult, FmsAssignment, FmsLine, FmsPlantState, FmsSim, FmsStatus,
};
use crate::env::{infeasibility, Action, ObsLayout};
use crate::policy::neural::{ActorKind, NeuralPolicy};
use std::cell::RefCell;
use std::path::Path;

/// A trained policy (`policy.safetensors`). Made by `fms_policy_load` or
/// `fms_policy_load_bytes`, freed by `fms_policy_free`. Immutable: any number
/// of threads may call the `fms_policy_decide*` functions on one policy at
/// once; after the first decision on a thread, a decision allocates nothing.
pub struct FmsPolicy {
    policy: NeuralPolicy,
}

/// What a policy file says about itself.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FmsPolicyInfo {
    /// Machines of the line it was trained for.
    pub n_machines: usize,
    /// Product types.
    pub n_products: usize,
    /// Robots.
    pub n_robots: usize,
    /// Actions per robot.
    pub n_actions: usize,
    /// Observation length per robot in its layout.
    pub obs_len: usize,
    /// Length of the `obs` argument of `fms_policy_decide` (the observation,
    /// or for a joint or shared actor what it is built from; see
    /// `docs/c-abi.md`).
    pub input_len: usize,
    /// The layout it was trained on, an `FmsObsLayout` value.
    pub obs_layout: u32,
    /// Network arrangement: 0 one actor per robot, 1 one joint actor with a
    /// head per robot, 2 one Q network shared by the robots.
    pub actor: u32,
    /// Fingerprint of the line it was trained on.
    pub line_fingerprint: u64,
}

thread_local! {
    /// Scratch for `fms_policy_decide`'s mask (grown on first use per thread).
    static MASK: RefCell<Vec<bool>> = const { RefCell::new(Vec::new()) };
}

fn boxed(policy: NeuralPolicy, out: *mut *mut FmsPolicy) {
    // SAFETY: the callers checked `out` with `out_ptr`.
    unsafe { *out = Box::into_raw(Box::new(FmsPolicy { policy })) };
}

/// Load and validate a policy file (`path`: NUL-terminated UTF-8). On success
/// `*out` receives a new policy that the caller owns (free it with
/// `fms_policy_free`); on failure (`FMS_IO_ERROR`, `FMS_POLICY_ERROR`)
/// `*out` is untouched. Thread-safe.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_load(
    path: *const std::ffi::c_char,
    out: *mut *mut FmsPolicy,
) -> FmsStatus {
    ffi_boundary!("fms_policy_load", {
        let out = out_ptr(out, "out")?;
        let path = utf8(path, "path")?;
        boxed(NeuralPolicy::load(Path::new(path))?, out);
        Ok(())
    })
}

/// Load and validate a policy from the `len` bytes of a `policy.safetensors`
/// file at `bytes` (copied: the buffer may be freed afterwards). On success
/// `*out` receives a new policy (free it with `fms_policy_free`); a
/// truncated or malformed file gives `FMS_POLICY_ERROR` and leaves `*out`
/// untouched. Thread-safe.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_load_bytes(
    bytes: *const u8,
    len: usize,
    out: *mut *mut FmsPolicy,
) -> FmsStatus {
    ffi_boundary!("fms_policy_load_bytes", {
        let out = out_ptr(out, "out")?;
        if bytes.is_null() {
            return Err(FfiError::null("bytes"));
        }
        let data = slice(bytes, len, "bytes")?;
        boxed(NeuralPolicy::from_bytes(data, "<bytes>")?, out);
        Ok(())
    })
}

/// Fill `*out` with what the policy file says about itself. Thread-safe.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_info(
    policy: *const FmsPolicy,
    out: *mut FmsPolicyInfo,
) -> FmsStatus {
    ffi_boundary!("fms_policy_info", {
        let p = &req(policy, "policy")?.policy;
        let out = out_ptr(out, "out")?;
        let m = p.meta();
        *out = FmsPolicyInfo {
            n_machines: m.n_machines,
            n_products: m.n_products,
            n_robots: m.n_robots,
            n_actions: m.n_actions,
            obs_len: m.obs_len,
            input_len: p.input_len(),
            obs_layout: match m.obs_layout {
                ObsLayout::Extended => 0,
                ObsLayout::Paper => 1,
                ObsLayout::Team => 2,
            },
            actor: match m.actor {
                ActorKind::PerRobot => 0,
                ActorKind::Joint => 1,
                ActorKind::QShared => 2,
            },
            line_fingerprint: m.line_fingerprint,
        };
        Ok(())
    })
}

/// `FMS_OK` when the policy fits `line` (same machines, products, robots,
/// actions and observation length), else `FMS_POLICY_ERROR` with a message
/// saying what differs. A policy trained on another line of the same shape
/// fits. Thread-safe.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_check_line(
    policy: *const FmsPolicy,
    line: *const FmsLine,
) -> FmsStatus {
    ffi_boundary!("fms_policy_check_line", {
        let p = &req(policy, "policy")?.policy;
        let line = &req(line, "line")?.line;
        p.check_line(line)?;
        Ok(())
    })
}

/// The action for `robot` given its policy input `obs` (exactly
/// `FmsPolicyInfo.input_len` finite floats, `obs_len`) and its action mask
/// (exactly `n_actions` bytes, each 0 or 1, `mask_len`): the highest-scoring
/// action the mask allows (wait is always allowed). `*action` is written only
/// on success. Thread-safe; no allocation after the first call on a thread.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_decide(
    policy: *const FmsPolicy,
    robot: u32,
    obs: *const f32,
    obs_len: usize,
    mask: *const u8,
    mask_len: usize,
    action: *mut u32,
) -> FmsStatus {
    ffi_boundary!("fms_policy_decide", {
        let p = &req(policy, "policy")?.policy;
        let action = out_ptr(action, "action")?;
        let meta = p.meta();
        let r = robot_index(robot, meta.n_robots)?;
        exact_len("obs_len", obs_len, p.input_len())?;
        exact_len("mask_len", mask_len, meta.n_actions)?;
        let input = slice(obs, obs_len, "obs")?;
        let mask = slice(mask, mask_len, "mask")?;
        if let Some(i) = mask.iter().position(|&m| m > 1) {
            return Err(FfiError::arg(
                "mask",
                format!("mask[{i}] = {} is not 0 or 1", mask[i]),
            ));
        }
        let a = MASK.with(|m| {
            let mut m = m.borrow_mut();
            m.clear();
            m.extend(mask.iter().map(|&x| x == 1));
            p.decide_input(r, input, &m)
        })?;
        *action = a as u32;
        Ok(())
    })
}

/// The action for `robot` in the sim's current epoch, exactly as the
/// simulator's own loop would ask the policy: the observation and mask of
/// the sim's plant state. A robot that is not pending (or has acted in this
/// epoch) gets wait. The policy must fit the sim's line (else
/// `FMS_POLICY_ERROR`). `*action` is written only on success. The sim must
/// not be used by another thread during the call; the policy may be.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_decide_sim(
    policy: *const FmsPolicy,
    sim: *const FmsSim,
    robot: u32,
    action: *mut u32,
) -> FmsStatus {
    ffi_boundary!("fms_policy_decide_sim", {
        let p = &req(policy, "policy")?.policy;
        let sim = &req(sim, "sim")?.sim;
        let action = out_ptr(action, "action")?;
        let line = sim.line();
        let r = robot_index(robot, line.n_robots())?;
        let a = if sim.awaits(r) {
            p.decide_plant(line, &sim.plant_state(), r)?
        } else {
            p.check_line(line)?;
            line.n_actions() - 1
        };
        *action = a as u32;
        Ok(())
    })
}

/// The task for `robot` in a plant state a gateway reports, in plain terms
/// (see `FmsPlantState`): the library checks every count, index and value in
/// `*state` against `line`, derives the observation and the mask from it,
/// and returns an assignment that is feasible in that state (wait when the
/// robot is busy or nothing else is feasible). For a sim's own plant state
/// (`fms_sim_plant_state`) it answers exactly as `fms_policy_decide_sim` for
/// a pending robot. `*out` is written only on success. Thread-safe: many
/// threads may call it on one policy and one line at once; no allocation
/// after the first call on a thread.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_decide_state(
    policy: *const FmsPolicy,
    line: *const FmsLine,
    state: *const FmsPlantState,
    robot: u32,
    out: *mut FmsAssignment,
) -> FmsStatus {
    ffi_boundary!("fms_policy_decide_state", {
        let p = &req(policy, "policy")?.policy;
        let line = &req(line, "line")?.line;
        let state = req(state, "state")?;
        let out = out_ptr(out, "out")?;
        let r = robot_index(robot, line.n_robots())?;
        let ps = state.borrow(line)?;
        let a = p.decide_plant(line, &ps, r)?;
        // Belt and braces: the mask already excludes infeasible tasks.
        let feasible =
            Action::decode(line, a).is_some_and(|act| infeasibility(line, &ps, r, act).is_none());
        if !feasible {
            return Err(FfiError::new(
                FmsStatus::FMS_INTERNAL_ERROR,
                format!("the policy chose action {a}, which the state makes infeasible"),
            ));
        }
        *out = FmsAssignment::from_action(line, a);
        Ok(())
    })
}

/// The joint assignment of an epoch in a plant state a gateway reports: every
/// idle robot (`robot_busy[r] == 0`), in robot order, decides on the state
/// with the assignments of the robots before it applied (their machines
/// assigned, slots and parts reserved, as the simulator does at a decision),
/// so no two robots are sent to one machine or one part. `out` must hold
/// `out_len == n_robots` assignments; `out[r]` is robot `r`'s (wait for a
/// busy robot). Calling `fms_policy_decide_state` for each idle robot in
/// robot order, each time on the state with the earlier answers applied,
/// gives the same answers. For a sim's own plant state at the start of an
/// epoch it answers as the simulator's epoch would. `out` is written only on
/// success. Thread-safe as `fms_policy_decide_state`; no allocation after
/// the first call on a thread.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_decide_epoch(
    policy: *const FmsPolicy,
    line: *const FmsLine,
    state: *const FmsPlantState,
    out: *mut FmsAssignment,
    out_len: usize,
) -> FmsStatus {
    ffi_boundary!("fms_policy_decide_epoch", {
        let p = &req(policy, "policy")?.policy;
        let line = &req(line, "line")?.line;
        let state = req(state, "state")?;
        let n = line.n_robots();
        exact_len("out_len", out_len, n)?;
        let out = slice_mut(out, out_len, "out")?;
        let ps = state.borrow(line)?;
        let acts = ACTIONS.with(|cell| -> FfiResult<Vec<usize>> {
            let mut acts = std::mem::take(&mut *cell.borrow_mut());
            acts.resize(n, 0);
            p.decide_epoch_plant(line, &ps, &mut acts)?;
            Ok(acts)
        })?;
        for (o, &a) in out.iter_mut().zip(&acts) {
            *o = FmsAssignment::from_action(line, a);
        }
        ACTIONS.with(|cell| *cell.borrow_mut() = acts);
        Ok(())
    })
}

thread_local! {
    /// Scratch of `fms_policy_decide_epoch`.
    static ACTIONS: RefCell<Vec<usize>> = const { RefCell::new(Vec::new()) };
}

/// Free a policy. NULL is fine. The caller must not use `policy` afterwards,
/// nor free it while another thread is deciding with it.
#[no_mangle]
pub unsafe extern "C" fn fms_policy_free(policy: *mut FmsPolicy) {
    ffi_boundary!(void "fms_policy_free", {
        if !policy.is_null() {
            drop(Box::from_raw(policy));
        }
    })
}
