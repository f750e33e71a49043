//! Trained actors: loading `policy.safetensors` (see `docs/policy-format.md`)
//! and deciding with a plain-Rust forward pass. Nothing here needs candle:
//! the light inference path builds with `--no-default-features`.
//!
//! A [`NeuralPolicy`] is immutable after loading, `Send + Sync`, and cheap to
//! clone. Its decisions use thread-local scratch space, so after the first
//! decision on a thread they allocate nothing, and any number of threads may
//! decide with one policy at once.

mod format;
mod mlp;

pub use format::{
    policy_bytes, random_policy, tensor_name, write_policy, ActorKind, PolicyMeta, PolicyTensors,
    ACTION_LAYOUT, ACTIVATION, ALGOS, FORMAT, FORMAT_VERSION, MAX_ABS_WEIGHT, MAX_LAYERS,
};

use super::Policy;
use crate::env::{self, PlantState};
use crate::error::{Error, Result};
use crate::line::Line;
use crate::sim::Sim;
use mlp::Mlp;
use std::cell::RefCell;
use std::path::Path;
use std::sync::Arc;

#[derive(Debug)]
struct Inner {
    meta: PolicyMeta,
    source: String,
    mlps: Vec<Mlp>,
    /// Scratch floats one decision needs: input, MLP output, hidden ping-pong.
    scratch_len: usize,
    /// Scratch indices of the forward pass (`Mlp::index_len`).
    index_len: usize,
}

/// A loaded policy. Cloning shares the weights.
#[derive(Debug, Clone)]
pub struct NeuralPolicy {
    inner: Arc<Inner>,
}

/// Per-thread scratch: floats for input/output/hidden layers, a mask, and
/// the forward pass's indices of nonzero inputs.
struct Scratch {
    f: Vec<f32>,
    mask: Vec<bool>,
    nz: Vec<u32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = const {
        RefCell::new(Scratch { f: Vec::new(), mask: Vec::new(), nz: Vec::new() })
    };
}

/// Run `f` with this thread's scratch, grown to what a decision of the
/// policy `inner` needs (its floats and forward-pass indices) and `n_mask`
/// flags. Should the scratch be in use already (it cannot be with the
/// functions of this module, which never nest), fresh space is used instead.
fn with_scratch<R>(
    inner: &Inner,
    n_mask: usize,
    f: impl FnOnce(&mut [f32], &mut [bool], &mut [u32]) -> R,
) -> R {
    let (n_f, n_nz) = (inner.scratch_len, inner.index_len);
    let mut f = Some(f);
    let done = SCRATCH.with(|cell| {
        cell.try_borrow_mut().ok().map(|mut s| {
            if s.f.len() < n_f {
                s.f.resize(n_f, 0.0);
            }
            if s.mask.len() < n_mask {
                s.mask.resize(n_mask, false);
            }
            if s.nz.len() < n_nz {
                s.nz.resize(n_nz, 0);
            }
            let Scratch { f: fl, mask, nz } = &mut *s;
            (f.take().expect("called once"))(&mut fl[..n_f], &mut mask[..n_mask], &mut nz[..n_nz])
        })
    });
    match done {
        Some(r) => r,
        None => {
            let mut fl = vec![0.0f32; n_f];
            let mut mask = vec![false; n_mask];
            let mut nz = vec![0u32; n_nz];
            (f.take().expect("not called yet"))(&mut fl, &mut mask, &mut nz)
        }
    }
}

/// Index of the largest value among the allowed ones; ties go to the lowest
/// index, NaN never wins, and the last index (wait) is always allowed.
/// `mask.len() == values.len()`.
#[inline]
fn masked_argmax(values: &[f32], mask: &[bool]) -> usize {
    let wait = values.len() - 1;
    let mut best = wait;
    let mut best_v = f32::NAN;
    for (a, (&v, &ok)) in values.iter().zip(mask).enumerate() {
        if !(ok || a == wait) || v.is_nan() {
            continue;
        }
        // Strictly greater, so an equal later value never displaces an earlier one.
        if best_v.is_nan() || v > best_v {
            best = a;
            best_v = v;
        }
    }
    best
}

/// Largest policy file accepted, bytes (256 MiB). The networks fmsched
/// trains take a few hundred KiB (the case study's: 48 KiB); the limit
/// bounds what a hostile or corrupted file costs. A larger file is refused
/// before it is read.
pub const MAX_POLICY_BYTES: usize = 256 << 20;

impl NeuralPolicy {
    /// Load and validate a policy file (at most [`MAX_POLICY_BYTES`], checked
    /// before the file is read: see [`crate::config::read_limited`]).
    pub fn load(path: &Path) -> Result<NeuralPolicy> {
        let file = path.display().to_string();
        let bytes =
            crate::config::read_limited(path, MAX_POLICY_BYTES as u64).map_err(|e| match e {
                Error::InvalidArgument { message, .. } => Error::Policy {
                    file: file.clone(),
                    message,
                },
                e => e,
            })?;
        NeuralPolicy::from_bytes(&bytes, &file)
    }

    /// Validate and load a policy from its bytes; `source` names it in errors.
    pub fn from_bytes(bytes: &[u8], source: &str) -> Result<NeuralPolicy> {
        if bytes.len() > MAX_POLICY_BYTES {
            return Err(Error::Policy {
                file: source.to_string(),
                message: format!(
                    "{} bytes exceed the limit of {MAX_POLICY_BYTES} bytes",
                    bytes.len()
                ),
            });
        }
        let parsed = format::parse(bytes, source)?;
        let meta = parsed.meta;
        let io = meta.mlp_input_len() + meta.mlp_output_len();
        let hidden = parsed.mlps.iter().map(Mlp::scratch_len).max().unwrap_or(0);
        let index_len = parsed.mlps.iter().map(Mlp::index_len).max().unwrap_or(0);
        Ok(NeuralPolicy {
            inner: Arc::new(Inner {
                meta,
                source: source.to_string(),
                mlps: parsed.mlps,
                scratch_len: io + hidden,
                index_len,
            }),
        })
    }

    /// The file's metadata.
    pub fn meta(&self) -> &PolicyMeta {
        &self.inner.meta
    }

    /// Where the policy came from (the path or the `source` given).
    pub fn source(&self) -> &str {
        &self.inner.source
    }

    /// Hidden widths of MLP `k` (`k` below the number of MLPs), for reports.
    pub fn hidden_widths(&self, k: usize) -> Vec<usize> {
        self.inner.mlps.get(k).map_or_else(Vec::new, |m| {
            m.layers[..m.layers.len() - 1]
                .iter()
                .map(|l| l.n_out)
                .collect()
        })
    }

    fn err(&self, message: String) -> Error {
        Error::Policy {
            file: self.inner.source.clone(),
            message,
        }
    }

    /// Whether the policy fits `line`: same machines, products, robots,
    /// actions, and the observation length of its layout on this line.
    /// A different fingerprint is allowed (see [`same_line`](Self::same_line)).
    pub fn check_line(&self, line: &Line) -> Result<()> {
        let m = &self.inner.meta;
        let dims = [
            ("n_machines", m.n_machines, line.n_machines()),
            ("n_products", m.n_products, line.n_products()),
            ("n_robots", m.n_robots, line.n_robots()),
            ("n_actions", m.n_actions, line.n_actions()),
        ];
        for (name, have, want) in dims {
            if have != want {
                return Err(self.err(format!(
                    "was trained for {name} = {have}, line {:?} has {want}",
                    line.name
                )));
            }
        }
        let want = m.obs_layout.len(line);
        if m.obs_len != want {
            return Err(self.err(format!(
                "obs_len = {} but the {} layout on line {:?} has length {want}",
                m.obs_len,
                m.obs_layout.name(),
                line.name
            )));
        }
        Ok(())
    }

    /// Whether `line` is the very line the policy was trained on (same
    /// fingerprint). A policy that fits but is not on its own line (transfer,
    /// retimed line) still decides; callers may warn.
    pub fn same_line(&self, line: &Line) -> bool {
        self.inner.meta.line_fingerprint == line.fingerprint()
    }

    /// Length of the input [`decide_input`](Self::decide_input) and
    /// [`forward`](Self::forward) expect for one robot.
    pub fn input_len(&self) -> usize {
        self.inner.meta.mlp_input_len()
    }

    fn check_robot(&self, robot: usize) -> Result<()> {
        let n = self.inner.meta.n_robots;
        if robot >= n {
            return Err(Error::arg(
                "robot",
                format!("{robot} is not a robot index below {n}"),
            ));
        }
        Ok(())
    }

    fn check_input(&self, robot: usize, input: &[f32]) -> Result<()> {
        self.check_robot(robot)?;
        let want = self.input_len();
        if input.len() != want {
            return Err(Error::arg(
                "input",
                format!("length {}, the policy needs {want}", input.len()),
            ));
        }
        if let Some(i) = input.iter().position(|v| !v.is_finite()) {
            return Err(Error::arg(
                "input",
                format!("value {} at index {i} is not finite", input[i]),
            ));
        }
        Ok(())
    }

    /// The forward pass for `robot` on a checked input, with scratch `f`
    /// (`scratch_len`) and `nz` (`index_len`). Returns the robot's
    /// `n_actions` outputs, a slice of `f`.
    fn forward_in<'s>(
        &self,
        robot: usize,
        input_at: usize,
        f: &'s mut [f32],
        nz: &mut [u32],
    ) -> &'s [f32] {
        let meta = &self.inner.meta;
        let (n_in, n_out, n_a) = (meta.mlp_input_len(), meta.mlp_output_len(), meta.n_actions);
        let (input, rest) = f.split_at_mut(input_at + n_in);
        let input = &input[input_at..];
        let (out, tmp) = rest.split_at_mut(n_out);
        let k = match meta.actor {
            ActorKind::PerRobot => robot,
            ActorKind::Joint | ActorKind::QShared => 0,
        };
        self.inner.mlps[k].forward(input, out, tmp, nz);
        match meta.actor {
            ActorKind::Joint => &out[robot * n_a..(robot + 1) * n_a],
            ActorKind::PerRobot | ActorKind::QShared => &out[..n_a],
        }
    }

    /// Logits (or Q-values) of `robot` for an already-built input
    /// (`input_len()` finite values) into `out` (`n_actions`). For `joint`
    /// the robot selects the head; for `q-shared` the input's one-hot part
    /// says which robot it is (build it with [`build_input`](Self::build_input)).
    pub fn forward(&self, robot: usize, input: &[f32], out: &mut [f32]) -> Result<()> {
        self.check_input(robot, input)?;
        let n_a = self.inner.meta.n_actions;
        if out.len() != n_a {
            return Err(Error::arg(
                "out",
                format!("length {}, the policy has {n_a} actions", out.len()),
            ));
        }
        with_scratch(&self.inner, 0, |f, _, nz| {
            f[..input.len()].copy_from_slice(input);
            out.copy_from_slice(self.forward_in(robot, 0, f, nz));
        });
        Ok(())
    }

    /// The action for `robot`: the argmax of its outputs over the actions
    /// `mask` allows (ties: lowest index; wait is always allowed).
    pub fn decide_input(&self, robot: usize, input: &[f32], mask: &[bool]) -> Result<usize> {
        self.check_input(robot, input)?;
        let n_a = self.inner.meta.n_actions;
        if mask.len() != n_a {
            return Err(Error::arg(
                "mask",
                format!("length {}, the policy has {n_a} actions", mask.len()),
            ));
        }
        Ok(with_scratch(&self.inner, 0, |f, _, nz| {
            f[..input.len()].copy_from_slice(input);
            masked_argmax(self.forward_in(robot, 0, f, nz), mask)
        }))
    }

    /// Write this policy's input for `robot` into `out` (`input_len()`).
    ///
    /// # Panics
    /// When `state` does not pass [`PlantState::check`] for `line`, `line`
    /// does not fit the policy ([`check_line`](Self::check_line)), `robot`
    /// is out of range or `out` has another length.
    /// [`decide_plant`](Self::decide_plant) checks all of these and returns
    /// errors instead.
    pub fn build_input(&self, line: &Line, state: &PlantState<'_>, robot: usize, out: &mut [f32]) {
        let meta = &self.inner.meta;
        assert_eq!(
            out.len(),
            self.input_len(),
            "build_input: out has the wrong length"
        );
        let n = meta.obs_len;
        match meta.actor {
            ActorKind::PerRobot => env::observe(line, state, robot, meta.obs_layout, out),
            ActorKind::Joint => {
                for (k, chunk) in out.chunks_exact_mut(n).enumerate() {
                    env::observe(line, state, k, meta.obs_layout, chunk);
                }
            }
            ActorKind::QShared => {
                let (hot, obs) = out.split_at_mut(meta.n_robots);
                hot.fill(0.0);
                hot[robot] = 1.0;
                env::observe(line, state, robot, meta.obs_layout, obs);
            }
        }
    }

    /// Build the input from `state` into scratch and take the masked argmax;
    /// `mask` given, or computed from the state when `None`. Checked inputs.
    ///
    /// A robot with no task in its mask waits without an input or a forward
    /// pass: the masked argmax's only candidate is then wait, whatever the
    /// network says. On lines with more robots than work this is most
    /// decisions (70% of the six-robot line's under `fcfs-backlog`).
    fn decide_checked(
        &self,
        line: &Line,
        state: &PlantState<'_>,
        robot: usize,
        mask: Option<&[bool]>,
    ) -> usize {
        let meta = &self.inner.meta;
        let n_in = meta.mlp_input_len();
        let wait = meta.n_actions - 1;
        let n_mask = if mask.is_some() { 0 } else { meta.n_actions };
        with_scratch(&self.inner, n_mask, |f, m, nz| {
            let mask = match mask {
                Some(given) => given,
                None => {
                    env::action_mask(line, state, robot, m);
                    &*m
                }
            };
            if !mask[..wait].contains(&true) {
                return wait;
            }
            self.build_input(line, state, robot, &mut f[..n_in]);
            masked_argmax(self.forward_in(robot, 0, f, nz), mask)
        })
    }

    /// The action for `robot` in a plant state a gateway reports: checks the
    /// state against `line` and the policy against `line`, builds the input,
    /// masks with [`env::action_mask`] and takes the masked argmax. Allocates
    /// nothing of its own after the first call on a thread.
    pub fn decide_plant(&self, line: &Line, state: &PlantState<'_>, robot: usize) -> Result<usize> {
        state.check(line)?;
        self.check_line(line)?;
        self.check_robot(robot)?;
        Ok(self.decide_checked(line, state, robot, None))
    }

    /// The joint assignment of an epoch in a plant state a gateway reports:
    /// every idle robot in robot order, each deciding on the state with the
    /// assignments of the robots before it applied
    /// ([`PlantBuf::assign`](crate::env::PlantBuf::assign)), exactly as the
    /// simulator's epoch does. `out[r]` gets robot `r`'s action (wait for a
    /// busy robot); `out` is written only on success. Allocates nothing
    /// after the first call on a thread.
    pub fn decide_epoch_plant(
        &self,
        line: &Line,
        state: &PlantState<'_>,
        out: &mut [usize],
    ) -> Result<()> {
        state.check(line)?;
        self.check_line(line)?;
        let n = line.n_robots();
        if out.len() != n {
            return Err(Error::arg(
                "out",
                format!("length {}, the line has {n} robots", out.len()),
            ));
        }
        let wait = line.n_actions() - 1;
        EPOCH.with(|cell| {
            let mut guard = cell.try_borrow_mut().ok();
            let mut fresh = (env::PlantBuf::default(), Vec::new());
            let (buf, acts) = match guard.as_deref_mut() {
                Some(b) => (&mut b.0, &mut b.1),
                None => (&mut fresh.0, &mut fresh.1),
            };
            buf.copy_from(state);
            acts.clear();
            for r in 0..n {
                let a = if buf.robot_busy[r] == 0 {
                    self.decide_checked(line, &buf.view(), r, None)
                } else {
                    wait
                };
                if let Some(act) = env::Action::decode(line, a) {
                    buf.assign(line, r, act);
                }
                acts.push(a);
            }
            out.copy_from_slice(acts);
        });
        Ok(())
    }
}

thread_local! {
    /// Scratch of [`NeuralPolicy::decide_epoch_plant`]: the state being
    /// assigned on and the actions so far.
    static EPOCH: RefCell<(env::PlantBuf, Vec<usize>)> = RefCell::new(Default::default());
}

impl Policy for NeuralPolicy {
    fn name(&self) -> String {
        self.inner.meta.algo.clone()
    }

    /// The masked argmax on the simulator's plant state with the simulator's
    /// mask; the same action as [`NeuralPolicy::decide_plant`] for a pending
    /// robot. A policy that does not fit the sim's line, an out-of-range
    /// robot or a mask of the wrong length give wait (check the policy with
    /// [`NeuralPolicy::check_line`] when loading it).
    fn decide(&mut self, sim: &Sim, robot: usize, mask: &[bool]) -> usize {
        let line = sim.line();
        let wait = line.n_actions() - 1;
        if self.check_line(line).is_err()
            || robot >= line.n_robots()
            || mask.len() != line.n_actions()
        {
            return wait;
        }
        self.decide_checked(line, &sim.plant_state(), robot, Some(mask))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::ObsLayout;

    fn case_study() -> Line {
        crate::config::load_line(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        ))
        .expect("the case study loads")
    }

    /// Every decision is the masked argmax of the network's outputs on the
    /// robot's input (`decide_input`, which always runs the network),
    /// those of robots with no task, which wait without a forward pass,
    /// included: through the simulator's mask (`Policy::decide`) and through
    /// the mask of the plant state (`decide_plant`), on a whole shift of the
    /// six-robot line, per-robot and joint actors.
    #[test]
    fn every_decision_is_the_masked_argmax_of_the_outputs() {
        let line = Arc::new(
            crate::config::load_line(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/examples/lines/ten-machines-six-robots.yaml"
            ))
            .expect("the line loads"),
        );
        let wait = line.n_actions() - 1;
        for (actor, algo) in [(ActorKind::PerRobot, "maddpg"), (ActorKind::Joint, "ddpg")] {
            let (m, t) = random_policy(&line, algo, actor, ObsLayout::Team, &[16], 5);
            let mut p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
            let mut sim = Sim::new(line.clone(), 3);
            let mut mask = vec![false; line.n_actions()];
            let mut input = vec![0.0; p.input_len()];
            let (mut no_task, mut tasked) = (0, 0);
            while !sim.done() {
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    sim.action_mask(r, &mut mask);
                    p.build_input(&line, &sim.plant_state(), r, &mut input);
                    let want = p.decide_input(r, &input, &mask).unwrap();
                    assert_eq!(p.decide(&sim, r, &mask), want, "{algo}, robot {r}");
                    let plant = p.decide_plant(&line, &sim.plant_state(), r).unwrap();
                    assert_eq!(plant, want, "{algo}, robot {r}, plant state");
                    if mask[..wait].contains(&true) {
                        tasked += 1;
                    } else {
                        no_task += 1;
                    }
                    sim.act(r, want).unwrap();
                }
                sim.advance();
            }
            assert!(
                no_task > 100 && tasked > 100,
                "{algo}: {no_task} without a task, {tasked} with"
            );
        }
    }

    #[test]
    fn obs_len_formula_matches_the_layouts() {
        let line = case_study();
        for layout in [ObsLayout::Paper, ObsLayout::Extended, ObsLayout::Team] {
            assert_eq!(
                format::obs_len_for(layout, line.n_machines(), line.n_products()),
                layout.len(&line),
                "{}",
                layout.name()
            );
        }
    }

    #[test]
    fn policies_are_send_sync_and_cheap_to_clone() {
        fn send_sync<T: Send + Sync + Clone>() {}
        send_sync::<NeuralPolicy>();
        let line = case_study();
        let (m, t) = random_policy(&line, "ddpg", ActorKind::Joint, ObsLayout::Paper, &[4], 2);
        let p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
        let q = p.clone();
        assert!(Arc::ptr_eq(&p.inner, &q.inner), "clone copies the weights");
    }

    #[test]
    fn masked_argmax_rules() {
        let v = [1.0, 3.0, 3.0, 2.0, -1.0];
        assert_eq!(
            masked_argmax(&v, &[true; 5]),
            1,
            "ties go to the lowest index"
        );
        assert_eq!(masked_argmax(&v, &[true, false, true, true, false]), 2);
        assert_eq!(masked_argmax(&v, &[false; 5]), 4, "wait is always allowed");
        assert_eq!(
            masked_argmax(&[f32::NAN, 0.5, -2.0], &[true, false, false]),
            2,
            "NaN never wins"
        );
        assert_eq!(masked_argmax(&[f32::NAN, f32::NAN], &[true, true]), 1);
        assert_eq!(
            masked_argmax(&[f32::INFINITY, f32::INFINITY, 0.0], &[true, true, true]),
            0
        );
    }

    #[test]
    fn round_trip_keeps_metadata_and_extra() {
        let line = case_study();
        let (mut meta, t) = random_policy(
            &line,
            "modified-maddpg",
            ActorKind::PerRobot,
            ObsLayout::Extended,
            &[8, 8],
            3,
        );
        meta.extra
            .insert("trained_episodes".to_string(), "120".to_string());
        meta.extra.insert("note".to_string(), "hello".to_string());
        let bytes = policy_bytes(&meta, &t).expect("writes");
        let p = NeuralPolicy::from_bytes(&bytes, "mem").expect("loads");
        assert_eq!(p.meta(), &meta);
        assert_eq!(p.hidden_widths(1), vec![8, 8]);
        assert!(p.same_line(&line));
        p.check_line(&line).expect("fits");
    }

    #[test]
    fn the_same_policy_gives_the_same_bytes() {
        let line = case_study();
        for (actor, algo) in [
            (ActorKind::PerRobot, "maddpg"),
            (ActorKind::Joint, "ddpg"),
            (ActorKind::QShared, "dqn"),
        ] {
            let (mut meta, t) = random_policy(&line, algo, actor, ObsLayout::Paper, &[6], 9);
            meta.extra.insert("zeta".into(), "1".into());
            meta.extra.insert("alpha".into(), "2".into());
            let a = policy_bytes(&meta, &t).expect("writes");
            let mut rev = t.clone();
            rev.reverse();
            let b = policy_bytes(&meta.clone(), &rev).expect("writes");
            assert!(
                a == b,
                "{} bytes depend on more than the content",
                actor.name()
            );
            let (m2, t2) = random_policy(&line, algo, actor, ObsLayout::Paper, &[6], 9);
            assert_eq!(
                (m2.clone(), t2.clone()),
                random_policy(&line, algo, actor, ObsLayout::Paper, &[6], 9)
            );
            assert_ne!(
                t2,
                random_policy(&line, algo, actor, ObsLayout::Paper, &[6], 10).1
            );
        }
    }

    #[test]
    fn extra_may_not_shadow_the_format_keys() {
        let line = case_study();
        let (mut meta, t) =
            random_policy(&line, "dqn", ActorKind::QShared, ObsLayout::Paper, &[4], 1);
        meta.extra.insert("layers".into(), "7".into());
        let e = policy_bytes(&meta, &t).unwrap_err().to_string();
        assert!(e.contains("reserved"), "{e}");
        meta.extra.clear();
        meta.extra.insert("seed".into(), "-4".into());
        let e = policy_bytes(&meta, &t).unwrap_err().to_string();
        assert!(e.contains("seed"), "{e}");
    }
}
