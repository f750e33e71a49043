//! The light inference path: policy files round-trip, every kind of damage is
//! refused with a message naming the file and the problem (never a panic),
//! the masked argmax respects the mask, `decide_plant` agrees with
//! `Policy::decide` over whole episodes, threads agree with one thread,
//! decisions allocate nothing of their own, and writing is atomic.

mod support;

use fmsched::config::{load_line, parse_line};
use fmsched::env::{PlantBuf, PlantState};
use fmsched::policy::neural::{
    policy_bytes, random_policy, write_policy, ActorKind, NeuralPolicy, PolicyMeta, PolicyTensors,
};
use fmsched::{Line, ObsLayout, Policy, Sim};
use proptest::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use std::cell::Cell;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use support::{entries, Scratch};

// ----- an allocation counter for the current thread -----

struct Counting;
thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}
unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { std::alloc::System.realloc(ptr, layout, new) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

// ----- fixtures -----

const CASE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/examples/lines/paper-case-study.yaml"
);

fn case_study() -> Line {
    load_line(CASE).expect("the case study loads")
}

/// The case study's YAML with `from` replaced by `to` (which must occur).
fn variant(from: &str, to: &str) -> Line {
    let yaml = std::fs::read_to_string(CASE).expect("read the case study");
    assert!(yaml.contains(from), "{from:?} is not in the case study");
    parse_line(&yaml.replace(from, to), "variant.yaml").expect("the variant is valid")
}

const KINDS: [(ActorKind, &str); 3] = [
    (ActorKind::PerRobot, "modified-maddpg"),
    (ActorKind::Joint, "ddpg"),
    (ActorKind::QShared, "dqn"),
];

fn fixture(actor: ActorKind, layout: ObsLayout, seed: u64) -> (PolicyMeta, Vec<PolicyTensors>) {
    let algo = KINDS
        .iter()
        .find(|k| k.0 == actor)
        .map_or("maddpg", |k| k.1);
    random_policy(&case_study(), algo, actor, layout, &[16, 12], seed)
}

fn bytes_of(actor: ActorKind, layout: ObsLayout) -> Vec<u8> {
    let (m, t) = fixture(actor, layout, 7);
    policy_bytes(&m, &t).expect("a valid fixture serialises")
}

/// The reference forward pass: textbook matrix-vector products over the
/// tensors as written (`[out, in]`), ReLU between layers.
fn reference_forward(tensors: &[PolicyTensors], mlp: usize, input: &[f32]) -> Vec<f32> {
    let find = |name: String| tensors.iter().find(|t| t.name == name);
    let mut x = input.to_vec();
    let mut i = 1;
    while let Some(w) = find(format!("actor.{mlp}.l{i}.weight")) {
        let b = find(format!("actor.{mlp}.l{i}.bias")).expect("bias");
        let (o, n) = (w.shape[0], w.shape[1]);
        let mut y: Vec<f32> = (0..o)
            .map(|r| b.data[r] + (0..n).map(|c| w.data[r * n + c] * x[c]).sum::<f32>())
            .collect();
        if find(format!("actor.{mlp}.l{}.weight", i + 1)).is_some() {
            y.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        x = y;
        i += 1;
    }
    x
}

/// A raw tensor: name, dtype, shape, bytes.
type RawTensor = (String, Dtype, Vec<usize>, Vec<u8>);

/// Raw safetensors bytes from tensors of any dtype and a metadata map.
fn raw_bytes(tensors: &[RawTensor], meta: Option<HashMap<String, String>>) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).expect("view")))
        .collect();
    safetensors::serialize(views, meta).expect("serialise")
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The fixture as raw parts: tensors and the metadata map a valid file has.
fn raw_parts() -> (Vec<RawTensor>, HashMap<String, String>) {
    let bytes = bytes_of(ActorKind::PerRobot, ObsLayout::Extended);
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("valid");
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).expect("valid");
    let meta = header.metadata().clone().expect("has metadata");
    let mut tensors: Vec<_> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    (tensors, meta)
}

/// `from_bytes` must refuse, naming the source and containing `needle`.
fn refused(bytes: &[u8], needle: &str) {
    match NeuralPolicy::from_bytes(bytes, "bad.safetensors") {
        Ok(_) => panic!("accepted a file that should be refused ({needle})"),
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.starts_with("policy bad.safetensors: "), "{msg}");
            assert!(msg.contains(needle), "expected {needle:?} in: {msg}");
        }
    }
}

// ----- round trip -----

#[test]
fn write_load_gives_the_same_logits_for_every_actor_and_layout() {
    let dir = Scratch::new("neural", "roundtrip", true);
    let line = case_study();
    let sim = Sim::new(Arc::new(line.clone()), 11);
    for (actor, _) in KINDS {
        for layout in [ObsLayout::Paper, ObsLayout::Extended] {
            let (meta, tensors) = fixture(actor, layout, 5);
            let path = dir.join(format!("{}-{}.safetensors", actor.name(), layout.name()));
            write_policy(&path, &meta, &tensors).expect("write");
            let p = NeuralPolicy::load(&path).expect("load");
            assert_eq!(p.meta(), &meta);
            p.check_line(&line).expect("fits its own line");
            assert!(p.same_line(&line));
            let mem = NeuralPolicy::from_bytes(&std::fs::read(&path).unwrap(), "mem").unwrap();
            let mut input = vec![0.0f32; p.input_len()];
            let mut out = vec![0.0f32; line.n_actions()];
            let mut out2 = vec![0.0f32; line.n_actions()];
            for r in 0..line.n_robots() {
                p.build_input(&line, &sim.plant_state(), r, &mut input);
                // Make the input less sparse than the start of a shift.
                for (i, v) in input.iter_mut().enumerate() {
                    *v += (i as f32 * 0.37).sin() * 0.5;
                }
                p.forward(r, &input, &mut out).expect("forward");
                mem.forward(r, &input, &mut out2).expect("forward");
                assert_eq!(out, out2, "file and bytes give the same logits");
                let (mlp, head) = match actor {
                    ActorKind::PerRobot => (r, 0..line.n_actions()),
                    ActorKind::Joint => (0, r * line.n_actions()..(r + 1) * line.n_actions()),
                    ActorKind::QShared => (0, 0..line.n_actions()),
                };
                let want = reference_forward(&tensors, mlp, &input);
                for (a, b) in out.iter().zip(&want[head]) {
                    assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
                }
            }
        }
    }
}

#[test]
fn build_input_lays_out_each_actor_kind() {
    let line = case_study();
    let sim = Sim::new(Arc::new(line.clone()), 3);
    let ps = sim.plant_state();
    let n = ObsLayout::Extended.len(&line);
    let mut obs = vec![vec![0.0f32; n]; line.n_robots()];
    for (r, o) in obs.iter_mut().enumerate() {
        sim.observe(r, ObsLayout::Extended, o);
    }
    for (actor, _) in KINDS {
        let (m, t) = fixture(actor, ObsLayout::Extended, 1);
        let p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
        for r in 0..line.n_robots() {
            let mut input = vec![f32::NAN; p.input_len()];
            p.build_input(&line, &ps, r, &mut input);
            let want: Vec<f32> = match actor {
                ActorKind::PerRobot => obs[r].clone(),
                ActorKind::Joint => obs.concat(),
                ActorKind::QShared => {
                    let mut v: Vec<f32> = (0..line.n_robots())
                        .map(|k| (k == r) as u8 as f32)
                        .collect();
                    v.extend_from_slice(&obs[r]);
                    v
                }
            };
            assert_eq!(input, want, "{} robot {r}", actor.name());
        }
    }
}

// ----- refusals -----

#[test]
fn truncation_at_every_length_is_refused() {
    let bytes = bytes_of(ActorKind::QShared, ObsLayout::Paper);
    for len in 0..bytes.len() {
        refused(&bytes[..len], "not a valid safetensors file");
    }
    let mut longer = bytes.clone();
    longer.push(0);
    refused(&longer, "not a valid safetensors file");
}

/// Every single-bit flip of the length and the JSON header: refused with the
/// file's name, or (a flip inside a free-text value such as `line_name`)
/// loaded as a policy that still fits and decides.
#[test]
fn every_bit_flip_in_the_header_is_handled() {
    let bytes = bytes_of(ActorKind::PerRobot, ObsLayout::Paper);
    let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let line = case_study();
    let sim = Sim::new(Arc::new(line.clone()), 1);
    let (mut refusals, mut loads) = (0usize, 0usize);
    for i in 0..header_end {
        for bit in 0..8 {
            let mut b = bytes.clone();
            b[i] ^= 1 << bit;
            match NeuralPolicy::from_bytes(&b, "flip.safetensors") {
                Err(e) => {
                    let msg = e.to_string();
                    assert!(msg.starts_with("policy flip.safetensors: "), "{msg}");
                    refusals += 1;
                }
                Ok(p) => {
                    if p.check_line(&line).is_ok() {
                        let a = p.decide_plant(&line, &sim.plant_state(), 1).unwrap();
                        assert!(a < line.n_actions());
                    }
                    loads += 1;
                }
            }
        }
    }
    assert_eq!(refusals + loads, 8 * header_end);
    assert!(refusals > 0);
}

#[test]
fn not_safetensors_is_refused() {
    refused(b"", "not a valid safetensors file");
    refused(
        b"hello world, this is not a policy",
        "not a valid safetensors file",
    );
    refused(&u64::MAX.to_le_bytes(), "not a valid safetensors file");
    let e = NeuralPolicy::load(Path::new("/nonexistent/dir/p.safetensors")).unwrap_err();
    assert!(
        e.to_string().contains("/nonexistent/dir/p.safetensors"),
        "{e}"
    );
}

#[test]
fn wrong_dtype_is_refused() {
    let (mut t, meta) = raw_parts();
    let i = t.iter().position(|x| x.0 == "actor.1.l2.bias").unwrap();
    let n: usize = t[i].2.iter().product();
    t[i].1 = Dtype::F64;
    t[i].3 = vec![0u8; n * 8];
    refused(
        &raw_bytes(&t, Some(meta.clone())),
        "tensor actor.1.l2.bias has dtype F64",
    );
    t[i].1 = Dtype::F16;
    t[i].3 = vec![0u8; n * 2];
    refused(&raw_bytes(&t, Some(meta)), "expected F32");
}

#[test]
fn missing_and_unexpected_tensors_are_refused() {
    let (t, meta) = raw_parts();
    for name in ["actor.0.l1.weight", "actor.1.l3.bias", "actor.0.l2.bias"] {
        let fewer: Vec<_> = t.iter().filter(|x| x.0 != name).cloned().collect();
        refused(
            &raw_bytes(&fewer, Some(meta.clone())),
            &format!("tensor {name} is missing"),
        );
    }
    let mut more = t.clone();
    more.push((
        "actor.2.l1.bias".into(),
        Dtype::F32,
        vec![1],
        f32_bytes(&[0.0]),
    ));
    refused(
        &raw_bytes(&more, Some(meta.clone())),
        "unexpected tensor actor.2.l1.bias",
    );
    // A trainer's own tensors outside `actor.` are ignored.
    let mut other = t.clone();
    other.push((
        "critic.0.l1.bias".into(),
        Dtype::F32,
        vec![1],
        f32_bytes(&[0.0]),
    ));
    NeuralPolicy::from_bytes(&raw_bytes(&other, Some(meta)), "mem").expect("ignored");
    // And the writer refuses a missing tensor too.
    let (m, mut pt) = fixture(ActorKind::Joint, ObsLayout::Paper, 1);
    pt.retain(|x| x.name != "actor.0.l2.weight");
    let e = policy_bytes(&m, &pt).unwrap_err().to_string();
    assert!(e.contains("tensor actor.0.l2.weight is missing"), "{e}");
}

#[test]
fn wrong_shapes_are_refused() {
    let (t, meta) = raw_parts();
    let with = |name: &str, shape: Vec<usize>| {
        let mut t = t.clone();
        let i = t.iter().position(|x| x.0 == name).unwrap();
        let n: usize = shape.iter().product();
        t[i].2 = shape;
        t[i].3 = f32_bytes(&vec![0.1; n]);
        raw_bytes(&t, Some(meta.clone()))
    };
    let obs = ObsLayout::Extended.len(&case_study());
    // Transposed first layer.
    refused(&with("actor.0.l1.weight", vec![obs, 16]), "input length");
    // Hidden layers that do not chain.
    refused(&with("actor.1.l2.weight", vec![12, 15]), "does not chain");
    // Wrong bias length.
    refused(&with("actor.0.l2.bias", vec![11]), "expected [12]");
    // Bias of rank 2.
    refused(
        &with("actor.0.l3.bias", vec![1, 17]),
        "actor.0.l3.bias has shape [1, 17]",
    );
    // Weight of rank 1 or 3.
    refused(
        &with("actor.0.l3.weight", vec![17 * 12]),
        "expected [out, in]",
    );
    refused(
        &with("actor.0.l3.weight", vec![17, 12, 1]),
        "expected [out, in]",
    );
    // Last layer with another number of outputs than n_actions.
    let mut t2 = t.clone();
    for (name, shape) in [
        ("actor.0.l3.weight", vec![16, 12]),
        ("actor.0.l3.bias", vec![16]),
    ] {
        let i = t2.iter().position(|x| x.0 == name).unwrap();
        let n: usize = shape.iter().product();
        t2[i].2 = shape;
        t2[i].3 = f32_bytes(&vec![0.1; n]);
    }
    refused(
        &raw_bytes(&t2, Some(meta.clone())),
        "the last layer must have 17 outputs",
    );
}

#[test]
fn non_finite_weights_are_refused() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let (mut t, meta) = raw_parts();
        let i = t.iter().position(|x| x.0 == "actor.1.l2.weight").unwrap();
        t[i].3[40..44].copy_from_slice(&bad.to_le_bytes());
        refused(
            &raw_bytes(&t, Some(meta)),
            "actor.1.l2.weight holds a non-finite value",
        );
        let (m, mut pt) = fixture(ActorKind::PerRobot, ObsLayout::Paper, 2);
        pt[3].data[0] = bad;
        let e = policy_bytes(&m, &pt).unwrap_err().to_string();
        assert!(e.contains("non-finite"), "{e}");
    }
}

#[test]
fn bad_metadata_is_refused() {
    let (t, meta) = raw_parts();
    refused(&raw_bytes(&t, None), "no metadata");
    for key in [
        "format",
        "format_version",
        "algo",
        "actor",
        "layers",
        "activation",
        "obs_layout",
        "action_layout",
        "n_machines",
        "n_products",
        "n_robots",
        "n_actions",
        "obs_len",
        "line_name",
        "line_fingerprint",
        "fmsched_version",
    ] {
        let mut m = meta.clone();
        m.remove(key);
        refused(
            &raw_bytes(&t, Some(m)),
            &format!("metadata key \"{key}\" is missing"),
        );
    }
    let cases: &[(&str, &str, &str)] = &[
        ("format", "something-else", "expected \"fmsched-policy\""),
        (
            "format_version",
            "2",
            "format_version = \"2\" is not supported",
        ),
        ("algo", "ppo", "algo = \"ppo\" is not one of"),
        ("actor", "central", "actor = \"central\""),
        (
            "activation",
            "tanh",
            "activation = \"tanh\" is not supported",
        ),
        ("obs_layout", "compact", "obs_layout = \"compact\""),
        (
            "action_layout",
            "product-major",
            "action_layout = \"product-major\"",
        ),
        (
            "n_machines",
            "four",
            "n_machines = \"four\" is not a decimal integer",
        ),
        ("n_machines", "-4", "is not a decimal integer"),
        ("n_machines", " 4", "is not a decimal integer"),
        ("n_robots", "99999999999999999999999", "out of range"),
        ("n_robots", "3", "tensor actor.2.l1.weight is missing"),
        ("n_machines", "5", "n_actions = 17 does not match"),
        ("n_actions", "18", "n_actions = 18 does not match"),
        (
            "obs_len",
            "32",
            "obs_len = 32 does not match the extended layout",
        ),
        ("obs_layout", "paper", "does not match the paper layout"),
        ("layers", "0", "layers = 0 must be between"),
        ("layers", "2", "the last layer must have 17 outputs"),
        ("layers", "4", "tensor actor.0.l4.weight is missing"),
        (
            "line_fingerprint",
            "ABCDEF0123456789",
            "not 16 lowercase hex digits",
        ),
        ("line_fingerprint", "abc", "not 16 lowercase hex digits"),
        ("trained_episodes", "many", "trained_episodes = \"many\""),
        ("seed", "-1", "seed = \"-1\""),
    ];
    for (key, value, needle) in cases {
        let mut m = meta.clone();
        m.insert(key.to_string(), value.to_string());
        refused(&raw_bytes(&t, Some(m)), needle);
    }
}

#[test]
fn other_lines_are_refused_and_retimed_ones_reported() {
    let line = case_study();
    let (m, t) = fixture(ActorKind::PerRobot, ObsLayout::Extended, 1);
    let p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "p.safetensors").unwrap();
    let three = variant(
        "{count: 2, start: [S1, S1]}",
        "{count: 3, start: [S1, S1, S2]}",
    );
    let e = p.check_line(&three).unwrap_err().to_string();
    assert!(e.starts_with("policy p.safetensors: "), "{e}");
    assert!(e.contains("n_robots = 2") && e.contains("has 3"), "{e}");
    let four_types = {
        let yaml = std::fs::read_to_string(CASE).unwrap();
        let yaml = yaml
            .replace(
                "  - {name: P3, route: [S1, S2, S3, S4]}",
                "  - {name: P3, route: [S1, S2, S3, S4]}\n  - {name: P4, route: [S1, S4]}",
            )
            .replace("mix: [1, 1, 1]", "mix: [1, 1, 1, 1]")
            .replace(
                "delay: [1, 1, 1], surfeit: [0, 0, 0]",
                "delay: [1, 1, 1, 1], surfeit: [0, 0, 0, 0]",
            );
        parse_line(&yaml, "four.yaml").expect("valid")
    };
    let e = p.check_line(&four_types).unwrap_err().to_string();
    assert!(e.contains("n_products = 3"), "{e}");
    let ps = Sim::new(Arc::new(four_types.clone()), 1);
    let e = p
        .decide_plant(&four_types, &ps.plant_state(), 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("n_products = 3"), "{e}");
    // Retimed: same dimensions, another fingerprint: fits, but not the same line.
    let retimed = variant("processing_s: 60,", "processing_s: 62,");
    p.check_line(&retimed).expect("a retimed line fits");
    assert!(!p.same_line(&retimed));
    assert!(p.same_line(&line));
    // Policy::decide on a line that does not fit waits instead of panicking.
    let mut q = p.clone();
    let sim = Sim::new(Arc::new(three.clone()), 1);
    let mut mask = vec![true; three.n_actions()];
    sim.action_mask(0, &mut mask);
    assert_eq!(q.decide(&sim, 0, &mask), three.n_actions() - 1);
}

#[test]
fn bad_arguments_are_errors() {
    let line = case_study();
    let (m, t) = fixture(ActorKind::Joint, ObsLayout::Paper, 1);
    let p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
    let input = vec![0.0f32; p.input_len()];
    let mask = vec![true; line.n_actions()];
    let mut out = vec![0.0f32; line.n_actions()];
    assert!(p
        .forward(2, &input, &mut out)
        .unwrap_err()
        .to_string()
        .contains("robot"));
    assert!(p
        .forward(0, &input[1..], &mut out)
        .unwrap_err()
        .to_string()
        .contains("input"));
    assert!(p
        .forward(0, &input, &mut out[1..])
        .unwrap_err()
        .to_string()
        .contains("out"));
    assert!(p
        .decide_input(0, &input, &mask[1..])
        .unwrap_err()
        .to_string()
        .contains("mask"));
    let mut nan = input.clone();
    nan[3] = f32::NAN;
    assert!(p
        .decide_input(0, &nan, &mask)
        .unwrap_err()
        .to_string()
        .contains("index 3"));
    let sim = Sim::new(Arc::new(line.clone()), 1);
    assert!(p
        .decide_plant(&line, &sim.plant_state(), 2)
        .unwrap_err()
        .to_string()
        .contains("robot"));
    // A state that does not fit the line.
    let ps = sim.plant_state();
    let mut machines = ps.machines.to_vec();
    machines[1].product = 7;
    let bad = PlantState {
        machines: &machines,
        ..ps
    };
    let e = p.decide_plant(&line, &bad, 0).unwrap_err().to_string();
    assert!(e.contains("state.machines[1].product"), "{e}");
}

// ----- decisions -----

/// Whole episodes: at every decision `decide_plant` on the sim's plant state
/// equals `Policy::decide` with the sim's mask, and the action is feasible.
#[test]
fn decide_plant_agrees_with_policy_decide_over_episodes() {
    let line = Arc::new(case_study());
    for (actor, _) in KINDS {
        for layout in [ObsLayout::Paper, ObsLayout::Extended] {
            let (m, t) = fixture(actor, layout, 21);
            let mut p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
            let mut sim = Sim::new(line.clone(), 100);
            let mut mask = vec![false; line.n_actions()];
            let (mut decisions, mut tasks) = (0u64, 0u64);
            while !sim.done() {
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    sim.action_mask(r, &mut mask);
                    let a = p.decide(&sim, r, &mask);
                    let b = p
                        .decide_plant(&line, &sim.plant_state(), r)
                        .expect("decide_plant");
                    assert_eq!(
                        a,
                        b,
                        "{} {} at t = {}",
                        actor.name(),
                        layout.name(),
                        sim.time_s()
                    );
                    assert!(mask[a]);
                    sim.act(r, a).expect("a masked argmax is feasible");
                    decisions += 1;
                    tasks += (a + 1 != line.n_actions()) as u64;
                }
                sim.advance();
            }
            assert!(decisions > 100, "{decisions} decisions");
            assert!(tasks > 0, "the random policy never worked");
        }
    }
}

/// States met along an episode under the fcfs-backlog rule, with a robot.
fn episode_states(line: &Arc<Line>, seed: u64, max: usize) -> Vec<(PlantBuf, usize)> {
    let mut sim = Sim::new(line.clone(), seed);
    let mut rule = fmsched::Rule::new(fmsched::RuleKind::FcfsBacklog);
    rule.reset(seed);
    let mut mask = vec![false; line.n_actions()];
    let mut out = Vec::new();
    while !sim.done() && out.len() < max {
        for k in 0..sim.pending().len() {
            let r = sim.pending()[k] as usize;
            out.push((PlantBuf::of(&sim.plant_state()), r));
            sim.action_mask(r, &mut mask);
            let a = rule.decide(&sim, r, &mask);
            sim.act(r, a).expect("the rule is feasible");
        }
        sim.advance();
    }
    out
}

#[test]
fn many_threads_give_the_same_answers_as_one() {
    let line = Arc::new(case_study());
    let states = episode_states(&line, 5, 600);
    assert!(states.len() >= 300);
    for (actor, _) in KINDS {
        let (m, t) = fixture(actor, ObsLayout::Extended, 9);
        let p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
        let one: Vec<usize> = states
            .iter()
            .map(|(s, r)| p.decide_plant(&line, &s.view(), *r).unwrap())
            .collect();
        let distinct = {
            let mut d = one.clone();
            d.sort();
            d.dedup();
            d.len()
        };
        assert!(distinct > 1, "the fixture always answers the same");
        std::thread::scope(|sc| {
            let hs: Vec<_> = (0..4)
                .map(|k| {
                    let (p, line, states) = (p.clone(), &line, &states);
                    sc.spawn(move || {
                        // Each thread walks the states in its own order, twice.
                        let n = states.len();
                        let mut got = vec![usize::MAX; n];
                        for pass in 0..2 {
                            for i in 0..n {
                                let rot = (i + k * 37 + pass * 101) % n;
                                let j = if k % 2 == 1 { n - 1 - rot } else { rot };
                                let (s, r) = &states[j];
                                got[j] = p.decide_plant(line, &s.view(), *r).unwrap();
                            }
                        }
                        got
                    })
                })
                .collect();
            for h in hs {
                assert_eq!(h.join().expect("thread"), one, "{}", actor.name());
            }
        });
    }
}

#[test]
fn decisions_allocate_nothing_of_their_own() {
    let line = Arc::new(case_study());
    let states = episode_states(&line, 8, 200);
    let (m, t) = fixture(ActorKind::PerRobot, ObsLayout::Extended, 4);
    let p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
    let input = vec![0.25f32; p.input_len()];
    let mask = vec![true; line.n_actions()];
    let mut out = vec![0.0f32; line.n_actions()];
    // Warm up this thread's scratch.
    p.decide_plant(&line, &states[0].0.view(), 0).unwrap();
    p.forward(0, &input, &mut out).unwrap();
    let before = allocs();
    for _ in 0..50 {
        p.forward(1, &input, &mut out).unwrap();
        p.decide_input(0, &input, &mask).unwrap();
    }
    assert_eq!(allocs() - before, 0, "forward and decide_input allocate");
    // decide_plant adds nothing to what the state check itself allocates.
    let before = allocs();
    for (s, _) in &states {
        s.view().check(&line).unwrap();
    }
    let check_allocs = allocs() - before;
    let before = allocs();
    for (s, r) in &states {
        p.decide_plant(&line, &s.view(), *r).unwrap();
    }
    assert_eq!(
        allocs() - before,
        check_allocs,
        "decide_plant allocates beyond the state check"
    );
}

// ----- atomic writes -----

#[test]
fn write_policy_is_atomic() {
    let dir = Scratch::new("neural", "atomic", true);
    let (meta, tensors) = fixture(ActorKind::QShared, ObsLayout::Paper, 3);
    let path = dir.join("policy.safetensors");
    // Refused content: nothing is written.
    let mut bad = tensors.clone();
    bad[0].data[0] = f32::NAN;
    assert!(write_policy(&path, &meta, &bad).is_err());
    assert!(entries(&dir).is_empty(), "{:?}", entries(&dir));
    // A good write, then an overwrite with other weights replaces it whole.
    write_policy(&path, &meta, &tensors).expect("write");
    assert_eq!(entries(&dir), vec!["policy.safetensors".to_string()]);
    let (meta2, tensors2) = fixture(ActorKind::QShared, ObsLayout::Paper, 4);
    write_policy(&path, &meta2, &tensors2).expect("overwrite");
    assert_eq!(
        std::fs::read(&path).unwrap(),
        policy_bytes(&meta2, &tensors2).unwrap()
    );
    // A failed overwrite keeps the old file intact.
    assert!(write_policy(&path, &meta, &bad).is_err());
    assert_eq!(
        std::fs::read(&path).unwrap(),
        policy_bytes(&meta2, &tensors2).unwrap()
    );
    // The rename fails (the target is a non-empty directory): the temp file is removed.
    let target = dir.join("taken");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("x"), b"x").unwrap();
    let e = write_policy(&target, &meta, &tensors)
        .unwrap_err()
        .to_string();
    assert!(e.contains("taken"), "{e}");
    assert_eq!(
        entries(&dir),
        vec!["policy.safetensors".to_string(), "taken".to_string()]
    );
    // A missing directory is an error naming the path.
    let e = write_policy(&dir.join("no/such/p.safetensors"), &meta, &tensors)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no/such/p.safetensors"), "{e}");
}

// ----- properties -----

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Any truncation or bit flip is refused or loads; it never panics, and a
    /// refusal names the file.
    #[test]
    fn damaged_files_never_panic(
        kind in 0usize..3,
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..8), 1..4),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
        header_only in any::<bool>(),
    ) {
        let mut bytes = bytes_of(KINDS[kind].0, ObsLayout::Paper);
        let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        for (at, bit) in &flips {
            let i = if header_only { at.index(header_end) } else { at.index(bytes.len()) };
            bytes[i] ^= 1 << bit;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len()));
        }
        match NeuralPolicy::from_bytes(&bytes, "damaged.safetensors") {
            Err(e) => prop_assert!(e.to_string().starts_with("policy damaged.safetensors: "), "{}", e),
            Ok(p) => {
                // Whatever loads must still decide without panicking.
                let line = case_study();
                let sim = Sim::new(Arc::new(line.clone()), 1);
                if p.check_line(&line).is_ok() {
                    let a = p.decide_plant(&line, &sim.plant_state(), 0).unwrap();
                    prop_assert!(a < line.n_actions());
                }
            }
        }
    }

    /// The masked argmax never picks a masked-out action, and picks the
    /// largest allowed output (ties: the lowest index).
    #[test]
    fn masked_argmax_respects_the_mask(
        kind in 0usize..3,
        robot in 0usize..2,
        input in proptest::collection::vec(-3.0f32..3.0, 32),
        mask in proptest::collection::vec(any::<bool>(), 17),
    ) {
        let (m, t) = fixture(KINDS[kind].0, ObsLayout::Paper, 13);
        let p = NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "mem").unwrap();
        let x: Vec<f32> = input.iter().cycle().take(p.input_len()).copied().collect();
        let a = p.decide_input(robot, &x, &mask).unwrap();
        let wait = mask.len() - 1;
        prop_assert!(a == wait || mask[a]);
        let mut out = vec![0.0f32; mask.len()];
        p.forward(robot, &x, &mut out).unwrap();
        for (b, &ok) in mask.iter().enumerate() {
            if ok || b == wait {
                prop_assert!(out[b] <= out[a]);
                if b < a {
                    prop_assert!(out[b] < out[a]);
                }
            }
        }
    }
}
