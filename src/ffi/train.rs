//! `fms_train`: training from C (feature `train`; without it the call
//! exists and returns `FMS_UNSUPPORTED`).

use super::{ffi_boundary, req, FfiError, FfiResult, FmsLine, FmsStatus};
use std::ffi::{c_char, c_void};

/// What `fms_train` does. Growable: fill it with
/// `fms_train_options_default(&o, sizeof o)` first, then change what you
/// need; fields added later are appended and default to what their zero
/// value means. Strings are borrowed for the duration of the call.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct FmsTrainOptions {
    /// `sizeof(FmsTrainOptions)` of the caller's header (set by
    /// `fms_train_options_default`).
    pub struct_size: usize,
    /// Algorithm name, NUL-terminated: `"modified-maddpg"` (the paper's),
    /// `"maddpg"`, `"ddpg"` or `"dqn"`. NULL means `"modified-maddpg"`.
    pub algo: *const c_char,
    /// Total episodes of the run (> 0; a resumed run counts the ones done).
    pub episodes: u64,
    /// Seed of every random stream of the run.
    pub seed: u64,
    /// Observation layout of the actors, an `FmsObsLayout` value.
    pub obs_layout: u32,
    /// 1 to continue the run whose checkpoint is in `out_dir`, else 0.
    pub resume: u8,
    /// NULL, or a directory holding a `policy.safetensors` to start the
    /// hidden layers from (transfer learning).
    pub init: *const c_char,
    /// 1 (the default of `fms_train_options_default`): the progress
    /// callback is also called from inside every long step, before each
    /// shift of the demonstrator check and after each validation shift
    /// (`FmsTrainProgress.phase` says which), so that it can cancel there.
    /// 0 (what a program built against an older header gets): only after
    /// every episode.
    pub progress_within_steps: u8,
}

// SAFETY: repr(C), begins with `struct_size: usize`; integers and NULL
// pointers are valid as zero bytes.
unsafe impl super::Growable for FmsTrainOptions {
    /// ABI 1's struct ended with `init`.
    const V1_SIZE: usize =
        std::mem::offset_of!(FmsTrainOptions, init) + std::mem::size_of::<*const c_char>();
}

/// `FmsTrainProgress.phase`: what a progress call reports.
#[repr(C)]
#[allow(non_camel_case_types)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmsTrainPhase {
    /// An episode has ended (and its validation, if one was due); the
    /// figures are the episode's.
    FMS_PHASE_EPISODE = 0,
    /// Before the first episode, checking the `rollout` demonstrator:
    /// `phase_done` of `phase_total` shifts simulated.
    FMS_PHASE_DEMONSTRATOR = 1,
    /// Validating the greedy policy after episode `episode`: `phase_done`
    /// of `phase_total` validation shifts finished.
    FMS_PHASE_VALIDATION = 2,
}

/// What the progress callback is told after a training episode. Growable,
/// written by the library: read only the fields that lie within
/// `struct_size` (a field past it is one this library does not fill).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FmsTrainProgress {
    /// `sizeof(FmsTrainProgress)` of the library.
    pub struct_size: usize,
    /// 1-based episode number.
    pub episode: u64,
    /// The run's total episodes.
    pub episodes: u64,
    /// The episode's summed reward (Eq. 6).
    pub reward: f64,
    /// The episode's demand satisfaction, in [0, 1].
    pub satisfaction: f64,
    /// 1 when the greedy policy was validated after this episode (the
    /// line's `training.select_every`), else 0.
    pub validated: u8,
    /// The validation score when `validated` is 1: mean satisfaction of the
    /// greedy policy on the validation seeds, in [0, 1]; else 0.
    pub validation: f64,
    /// Gradient updates so far in the run.
    pub updates: u64,
    /// Wall-clock seconds of the run so far.
    pub wall_s: f64,
    /// An `FmsTrainPhase`: 0 after an episode; 1 or 2 from inside the
    /// demonstrator check or a validation (only with
    /// `FmsTrainOptions.progress_within_steps`), where the figures above
    /// are those of the last episode ended (0 before the first) and
    /// `validated` is 0.
    pub phase: u32,
    /// Within a long step: its shifts done so far; else 0.
    pub phase_done: u64,
    /// Within a long step: its shifts in all; else 0.
    pub phase_total: u64,
}

/// Called after every training episode (on the thread that called
/// `fms_train`) with `user_data` and what the episode gave (`progress`,
/// valid during the call only), and, with
/// `FmsTrainOptions.progress_within_steps` (the default), from inside every
/// long step too (`progress->phase`: before each shift of the demonstrator
/// check, after each validation shift), so that no more than about one
/// shift passes between two calls. Return 0 to go on, non-zero to cancel:
/// the files of the episodes done are saved (none when no episode has
/// ended), then `fms_train` returns `FMS_CANCELLED`.
pub type FmsProgressFn =
    Option<unsafe extern "C" fn(user_data: *mut c_void, progress: *const FmsTrainProgress) -> i32>;

/// Default training options into `*out`, for a caller whose header says
/// `sizeof(FmsTrainOptions)` is `size` (exactly `size` bytes are written,
/// `struct_size = size`): `"modified-maddpg"`, 1000 episodes, seed 0, the
/// team layout, no resume, no init. Thread-safe.
#[no_mangle]
pub unsafe extern "C" fn fms_train_options_default(
    out: *mut FmsTrainOptions,
    size: usize,
) -> FmsStatus {
    ffi_boundary!("fms_train_options_default", {
        // SAFETY: the caller gives `size` writable bytes at `out`.
        let out = unsafe { super::init_growable(out, size, "out") }?;
        let v = FmsTrainOptions {
            struct_size: 0,
            algo: c"modified-maddpg".as_ptr(),
            episodes: 1000,
            seed: 0,
            obs_layout: 2,
            resume: 0,
            init: std::ptr::null(),
            progress_within_steps: 1,
        };
        let n = size.min(std::mem::size_of::<FmsTrainOptions>());
        // SAFETY: `out` has `size >= n` writable bytes (init_growable zeroed
        // them); the first `n` bytes of `v` after its size are copied, and
        // `struct_size` stays `size`.
        unsafe {
            let skip = std::mem::size_of::<usize>();
            std::ptr::copy_nonoverlapping(
                std::ptr::addr_of!(v).cast::<u8>().add(skip),
                out.cast::<u8>().add(skip),
                n - skip,
            );
        }
        Ok(())
    })
}

/// Train a policy for `line` and write `policy.safetensors` (loadable with
/// `fms_policy_load`), `checkpoint.safetensors` with the replay's segment
/// files under `replay/`, `curve.csv` and `curve.png` into the directory
/// `out_dir` (NUL-terminated UTF-8; created if needed),
/// each file atomically, so they stay valid whatever happens. The network
/// sizes and learning rates come from the line's `training:` section, else
/// the paper's defaults. `progress` may be NULL; `user_data` is passed to it
/// untouched. Blocks until the run ends. Returns `FMS_CANCELLED` when the
/// callback asked to stop, `FMS_UNSUPPORTED` when the library was built
/// without training (`fms_has_training() == 0`). Thread-safe (each run is
/// independent; the line may be shared).
#[no_mangle]
pub unsafe extern "C" fn fms_train(
    line: *const FmsLine,
    options: *const FmsTrainOptions,
    progress: FmsProgressFn,
    user_data: *mut c_void,
    out_dir: *const c_char,
) -> FmsStatus {
    ffi_boundary!("fms_train", {
        // SAFETY: the caller passes NULL or a live line, an options struct
        // of its `struct_size` and a NUL-terminated directory.
        let (line, options, out_dir) = unsafe {
            (
                req(line, "line")?,
                super::read_growable(options, "options")?,
                super::utf8(out_dir, "out_dir")?,
            )
        };
        // SAFETY: the strings in `options` are NULL or NUL-terminated, and
        // `progress` is NULL or a function of this signature.
        unsafe { run(line, &options, progress, user_data, out_dir) }
    })
}

#[cfg(feature = "train")]
unsafe fn run(
    line: &FmsLine,
    options: &FmsTrainOptions,
    progress: FmsProgressFn,
    user_data: *mut c_void,
    out_dir: &str,
) -> FfiResult<()> {
    use crate::learn::{self, Algo, HyperParams, TrainOptions};
    let algo_name = if options.algo.is_null() {
        "modified-maddpg"
    } else {
        // SAFETY: non-NULL and NUL-terminated as the caller promises.
        unsafe { super::utf8(options.algo, "options.algo") }?
    };
    let algo = Algo::from_name(algo_name).ok_or_else(|| {
        FfiError::arg(
            "options.algo",
            format!("{algo_name:?} is not modified-maddpg, maddpg, ddpg or dqn"),
        )
    })?;
    if options.episodes == 0 {
        return Err(FfiError::arg("options.episodes", "must be at least 1"));
    }
    let episodes = usize::try_from(options.episodes)
        .map_err(|_| FfiError::arg("options.episodes", "too large"))?;
    let obs = super::sim::layout_from_u32(options.obs_layout, "options.obs_layout")?;
    if options.resume > 1 {
        return Err(FfiError::arg("options.resume", "must be 0 or 1"));
    }
    let init = if options.init.is_null() {
        None
    } else {
        // SAFETY: non-NULL and NUL-terminated as the caller promises.
        Some(std::path::PathBuf::from(unsafe {
            super::utf8(options.init, "options.init")
        }?))
    };
    let opts = TrainOptions {
        algo,
        episodes,
        seed: options.seed,
        obs,
        init,
        resume: options.resume == 1,
        hyper: HyperParams::from_line(&line.line)?,
    };
    let within = options.progress_within_steps;
    if within > 1 {
        return Err(FfiError::arg(
            "options.progress_within_steps",
            "must be 0 or 1",
        ));
    }
    let mut report = |r: &learn::EpisodeReport| -> bool {
        let (phase, phase_done, phase_total) = match r.phase {
            learn::TrainPhase::Episode => (FmsTrainPhase::FMS_PHASE_EPISODE, 0, 0),
            learn::TrainPhase::Demonstrator { done, of } => {
                (FmsTrainPhase::FMS_PHASE_DEMONSTRATOR, done, of)
            }
            learn::TrainPhase::Validation { done, of } => {
                (FmsTrainPhase::FMS_PHASE_VALIDATION, done, of)
            }
        };
        if phase != FmsTrainPhase::FMS_PHASE_EPISODE && within == 0 {
            return true;
        }
        let p = FmsTrainProgress {
            struct_size: std::mem::size_of::<FmsTrainProgress>(),
            episode: r.episode as u64,
            episodes: r.episodes as u64,
            reward: r.reward,
            satisfaction: r.satisfaction,
            validated: r.validation.is_some() as u8,
            validation: r.validation.unwrap_or(0.0),
            updates: r.updates,
            wall_s: r.wall_s,
            phase: phase as u32,
            phase_done: phase_done as u64,
            phase_total: phase_total as u64,
        };
        match progress {
            // SAFETY: the caller's callback, with its own `user_data` and a
            // pointer valid during the call.
            Some(f) => unsafe { f(user_data, &p) == 0 },
            None => true,
        }
    };
    std::fs::create_dir_all(out_dir).map_err(|e| crate::error::Error::io(out_dir, e))?;
    learn::train(
        &line.line,
        &opts,
        std::path::Path::new(out_dir),
        &mut report,
    )?;
    Ok(())
}

#[cfg(not(feature = "train"))]
unsafe fn run(
    _line: &FmsLine,
    _options: &FmsTrainOptions,
    _progress: FmsProgressFn,
    _user_data: *mut c_void,
    _out_dir: &str,
) -> FfiResult<()> {
    Err(FfiError::new(
        FmsStatus::FMS_UNSUPPORTED,
        "this build of fmsched has no training (built without the `train` feature)",
    ))
}
