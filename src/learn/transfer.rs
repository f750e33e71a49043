//! Transfer learning (paper section 7): start a run from another line's
//! policy. Every actor tensor of this run whose counterpart in the old policy
//! has the same shape is copied (on lines of other sizes, the hidden layers);
//! the rest keep their fresh initialisation. Robot `k` of the new line takes
//! the layers of old robot `k mod K_old`.

use super::agent::Learner;
use crate::error::{Error, Result};
use safetensors::tensor::Dtype;
use safetensors::SafeTensors;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The policy file of `--init`: `path` itself, or `path/policy.safetensors`
/// for a directory.
pub(crate) fn policy_file(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join("policy.safetensors")
    } else {
        path.to_path_buf()
    }
}

/// Copy what fits from the policy at `path` into `learner`'s actors; returns
/// lines `new <- old` for every tensor copied. Targets are synchronised.
pub(crate) fn transfer(learner: &mut dyn Learner, path: &Path) -> Result<Vec<String>> {
    let file = policy_file(path);
    let fname = file.display().to_string();
    if !file.is_file() {
        return Err(Error::InvalidArgument {
            name: "init".into(),
            message: format!(
                "{fname} does not exist: give a training output directory or a policy file"
            ),
        });
    }
    let bad = |m: String| Error::Policy {
        file: fname.clone(),
        message: m,
    };
    let bytes = std::fs::read(&file).map_err(|e| Error::io(&fname, e))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
    let names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    // Old robots: the k of `actor.{k}.`.
    let old_k: BTreeSet<usize> = names
        .iter()
        .filter_map(|n| n.strip_prefix("actor.")?.split('.').next()?.parse().ok())
        .collect();
    if old_k.is_empty() {
        return Err(bad("holds no actor.* tensors".into()));
    }
    let k_old = old_k.iter().max().map_or(1, |m| m + 1);
    let mut copied = Vec::new();
    for (name, var) in learner.actor_params() {
        let rest = name.strip_prefix("actor.").unwrap_or(&name);
        let (k, tail) = rest.split_once('.').unwrap_or((rest, ""));
        let k: usize = k.parse().unwrap_or(0);
        let src = format!("actor.{}.{tail}", k % k_old);
        let Ok(view) = st.tensor(&src) else {
            continue;
        };
        if view.dtype() != Dtype::F32 || view.shape() != var.dims() {
            continue;
        }
        let data: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if data.iter().any(|x| !x.is_finite()) {
            return Err(bad(format!("tensor {src} holds a non-finite value")));
        }
        if !learner
            .set_actor_param(&name, &data)
            .map_err(|e| Error::Train(e.to_string()))?
        {
            continue;
        }
        copied.push(format!("{name} <- {src}"));
    }
    learner
        .sync_targets()
        .map_err(|e| Error::Train(e.to_string()))?;
    Ok(copied)
}
