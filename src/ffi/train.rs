//! `fms_train`: training from C (feature `train`; without it the call
//! exists and returns `FMS_UNSUPPORTED`).

use super::{ffi_boundary, out_ptr, req, FfiError, FfiResult, FmsLine, FmsStatus};
use std::ffi::{c_char, c_void};

/// What `fms_train` does. Fill it with `fms_train_options_default` first,
/// then change what you need, so that code keeps working as fields are
/// documented. Strings are borrowed for the duration of the call.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct FmsTrainOptions {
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
}

/// Called after every training episode (on the thread that called
/// `fms_train`) with the 1-based episode number, the run's total, the
/// episode's summed reward and its demand satisfaction in [0, 1]. Return 0 to
/// go on, non-zero to cancel: the files are saved, then `fms_train` returns
/// `FMS_CANCELLED`.
pub type FmsProgressFn = Option<
    unsafe extern "C" fn(
        user_data: *mut c_void,
        episode: u64,
        episodes: u64,
        reward: f64,
        satisfaction: f64,
    ) -> i32,
>;

/// Default training options: `"modified-maddpg"`, 1000 episodes, seed 0, the
/// extended layout, no resume, no init. Thread-safe.
#[no_mangle]
pub unsafe extern "C" fn fms_train_options_default(out: *mut FmsTrainOptions) -> FmsStatus {
    ffi_boundary!("fms_train_options_default", {
        let out = out_ptr(out, "out")?;
        *out = FmsTrainOptions {
            algo: c"modified-maddpg".as_ptr(),
            episodes: 1000,
            seed: 0,
            obs_layout: 2,
            resume: 0,
            init: std::ptr::null(),
        };
        Ok(())
    })
}

/// Train a policy for `line` and write `policy.safetensors` (loadable with
/// `fms_policy_load`), `checkpoint.safetensors`, `curve.csv` and `curve.png`
/// into the directory `out_dir` (NUL-terminated UTF-8; created if needed),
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
        let line = req(line, "line")?;
        let options = req(options, "options")?;
        let out_dir = super::utf8(out_dir, "out_dir")?;
        run(line, options, progress, user_data, out_dir)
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
        super::utf8(options.algo, "options.algo")?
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
        Some(std::path::PathBuf::from(super::utf8(
            options.init,
            "options.init",
        )?))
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
    let mut report = |r: &learn::EpisodeReport| -> bool {
        match progress {
            Some(f) => {
                f(
                    user_data,
                    r.episode as u64,
                    r.episodes as u64,
                    r.reward,
                    r.satisfaction,
                ) == 0
            }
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
