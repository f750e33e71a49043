//! End-to-end tests of training (feature `train`): a short run on a small
//! line beats `random` on paired seeds; same seed, same policy bytes; a
//! resumed run ends where an uninterrupted one does (with the demonstrator
//! its checkpoint names, not checked again); cancelling saves first;
//! bad `training:` keys are refused by name; transfer copies what fits; the
//! curve files are written.
#![cfg(feature = "train")]

mod support;

use fmsched::config::parse_line;
use fmsched::eval::run_episodes;
use fmsched::learn::{train, Algo, EpisodeReport, HyperParams, TrainOptions, TrainPhase};
use fmsched::policy::neural::NeuralPolicy;
use fmsched::{Error, Line, ObsLayout, Rule, RuleKind};
use std::path::Path;
use std::sync::Arc;
use support::{entries, Scratch};

/// Two machines, two types with a skewed demand mix: a scheduler that
/// releases the type in demand clearly beats uniform choices.
fn tiny(robots: usize, machines: usize, training: &str) -> Arc<Line> {
    let mut ms = String::new();
    let mut route = Vec::new();
    for j in 0..machines {
        ms.push_str(&format!(
            "  - {{name: S{}, processing_s: 40, load_s: 10, unload_s: 10, mtbf_min: 30, mttr_min: 2}}\n",
            j + 1
        ));
        route.push(format!("S{}", j + 1));
    }
    let bufs = (1..machines)
        .map(|_| "  - {capacity: 8}\n")
        .collect::<String>();
    let yaml = format!(
        "name: tiny\nhorizon_h: 2\ntravel_s: 5\nrobots: {{count: {robots}}}\nmachines:\n{ms}buffers:\n{bufs}\
products:\n  - {{name: A, route: [{r}]}}\n  - {{name: B, route: [{r}]}}\n\
demand: {{process: poisson, rate_per_h: 50, mix: [0.85, 0.15]}}\n\
reward: {{ppl: 1.0, delay: [1, 1], surfeit: [0, 0]}}\n{training}",
        r = route.join(", ")
    );
    Arc::new(parse_line(&yaml, "tiny.yaml").unwrap())
}

fn hyper() -> HyperParams {
    HyperParams {
        demo: "fcfs-backlog".into(),
        demo_episodes: 10,
        hidden: vec![32, 32],
        demand_hidden: 16,
        batch: 64,
        replay: 20_000,
        warmup: 300,
        update_every: 2,
        eps_episodes: 5,
        ..HyperParams::default()
    }
}

fn opts(algo: Algo, episodes: usize, seed: u64) -> TrainOptions {
    TrainOptions {
        algo,
        episodes,
        seed,
        obs: ObsLayout::Extended,
        init: None,
        resume: false,
        hyper: hyper(),
    }
}

/// The scratch directory of test `name` (see `support::Scratch`).
fn dir(name: &str) -> Scratch {
    Scratch::new("learn", name, false)
}

fn run(line: &Arc<Line>, o: &TrainOptions, out: &Path) -> fmsched::learn::TrainSummary {
    train(line, o, out, &mut |_: &EpisodeReport| true).unwrap()
}

fn policy_bytes(out: &Path) -> Vec<u8> {
    std::fs::read(out.join("policy.safetensors")).unwrap()
}

/// The header of `out`'s checkpoint, and its metadata entry.
fn checkpoint_header(out: &Path) -> (serde_json::Value, serde_json::Value) {
    let ckpt = std::fs::read(out.join("checkpoint.safetensors")).unwrap();
    let n = u64::from_le_bytes(ckpt[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&ckpt[8..8 + n]).unwrap();
    let meta = serde_json::from_str(
        header["__metadata__"]["fmsched.checkpoint"]
            .as_str()
            .unwrap(),
    )
    .unwrap();
    (header, meta)
}

/// The segment files the checkpoint in `out` names, sorted.
fn named_segments(out: &Path) -> Vec<String> {
    let (_, meta) = checkpoint_header(out);
    let mut named: Vec<String> = ["replay", "demos"]
        .iter()
        .flat_map(|ring| meta[format!("{ring}_segments")].as_array().unwrap().clone())
        .map(|s| s["file"].as_str().unwrap().to_string())
        .collect();
    named.sort();
    named
}

/// The files in `out/replay`, as paths relative to `out`, sorted.
fn replay_files(out: &Path) -> Vec<String> {
    entries(&out.join("replay"))
        .into_iter()
        .map(|f| format!("replay/{f}"))
        .collect()
}

#[test]
fn a_short_run_beats_random_on_paired_seeds() {
    let line = tiny(1, 2, "");
    let out = dir("beats");
    // Reinforcement learning alone: no demonstrations to imitate, no
    // selection on validation shifts.
    let mut o = opts(Algo::ModifiedMaddpg, 25, 1);
    o.hyper.demo = "none".into();
    o.hyper.select_every = 0;
    run(&line, &o, &out);
    let p = NeuralPolicy::load(&out.join("policy.safetensors")).unwrap();
    let n = 40;
    let seed = 7_000;
    let learned = run_episodes(&line, || Ok(p.clone()), n, seed, 2, &|| {}).unwrap();
    let random = run_episodes(
        &line,
        || Ok(Rule::new(RuleKind::Random)),
        n,
        seed,
        2,
        &|| {},
    )
    .unwrap();
    let diffs: Vec<f64> = learned
        .iter()
        .zip(&random)
        .map(|(a, b)| a.satisfaction - b.satisfaction)
        .collect();
    let mean = diffs.iter().sum::<f64>() / n as f64;
    let wins = diffs.iter().filter(|&&d| d > 0.0).count();
    assert!(
        mean > 0.0 && wins * 2 > n,
        "learned - random satisfaction: mean {mean:.4}, wins {wins}/{n}"
    );
}

#[test]
fn same_seed_gives_the_same_policy_bytes() {
    let line = tiny(2, 2, "");
    for algo in Algo::ALL {
        let (a, b, c) = (dir("same-a"), dir("same-b"), dir("same-c"));
        run(&line, &opts(algo, 2, 5), &a);
        run(&line, &opts(algo, 2, 5), &b);
        run(&line, &opts(algo, 2, 6), &c);
        assert_eq!(policy_bytes(&a), policy_bytes(&b), "{}", algo.name());
        assert_ne!(policy_bytes(&a), policy_bytes(&c), "{}", algo.name());
    }
    // The default demonstrator, the rollout planner, is deterministic too,
    // and a run resumed between its demonstration episodes ends the same.
    let mut o = opts(Algo::ModifiedMaddpg, 2, 5);
    o.hyper.demo = "rollout".into();
    let (a, b, r) = (dir("roll-a"), dir("roll-b"), dir("roll-r"));
    run(&line, &o, &a);
    run(&line, &o, &b);
    run(
        &line,
        &TrainOptions {
            episodes: 1,
            ..o.clone()
        },
        &r,
    );
    // The resumed run takes the demonstrator its checkpoint names: it does
    // not check the planner against the line's rules again.
    let checks = |o: &TrainOptions, out: &Path| {
        let mut n = 0;
        train(&line, o, out, &mut |r: &EpisodeReport| {
            n += usize::from(matches!(r.phase, TrainPhase::Demonstrator { .. }));
            true
        })
        .unwrap();
        n
    };
    let resumed = TrainOptions {
        resume: true,
        ..o.clone()
    };
    assert_eq!(checks(&resumed, &r), 0);
    assert_eq!(policy_bytes(&a), policy_bytes(&b));
    assert_eq!(policy_bytes(&a), policy_bytes(&r));
    // A new run in that directory checks (the planner's check simulates
    // shifts, each reported before it runs).
    let fresh = dir("roll-f");
    assert!(checks(&o, &fresh) > 0);
    assert_eq!(policy_bytes(&a), policy_bytes(&fresh));
    let mut f = o.clone();
    f.hyper.demo = "fcfs-backlog".into();
    let c = dir("roll-c");
    run(&line, &f, &c);
    assert_ne!(policy_bytes(&a), policy_bytes(&c));
}

#[test]
fn resume_ends_where_an_uninterrupted_run_does() {
    let line = tiny(2, 2, "");
    for algo in [Algo::ModifiedMaddpg, Algo::Dqn] {
        let (straight, split) = (dir("straight"), dir("split"));
        run(&line, &opts(algo, 4, 9), &straight);
        run(&line, &opts(algo, 2, 9), &split);
        // The checkpoint is in place when `train` returns (its flush and
        // rename run beside the next episode, and the run's end waits).
        let names = entries(&split);
        assert!(!names.iter().any(|n| n.contains(".tmp.")), "{names:?}");
        let ckpt = std::fs::read(split.join("checkpoint.safetensors")).unwrap();
        let n = u64::from_le_bytes(ckpt[..8].try_into().unwrap()) as usize;
        let header = String::from_utf8_lossy(&ckpt[8..8 + n]);
        assert!(header.contains(r#"\"episode\":\"2\""#), "{header:.300}");
        let mut o = opts(algo, 4, 9);
        o.resume = true;
        let s = run(&line, &o, &split);
        assert_eq!(s.episodes_done, 4);
        assert_eq!(
            policy_bytes(&straight),
            policy_bytes(&split),
            "{}",
            algo.name()
        );
        let csv = std::fs::read_to_string(split.join("curve.csv")).unwrap();
        assert_eq!(csv.lines().count(), 5, "{csv}");
        // A resumed run must be the same run.
        let mut other = opts(algo, 6, 10);
        other.resume = true;
        let e = train(&line, &other, &split, &mut |_| true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("seed"), "{e}");
    }
}

/// With rings smaller than an episode's records (they wrap inside an
/// episode and between saves), a resumed run still ends at the bytes of
/// an uninterrupted one, and the run's `replay` folder holds exactly the
/// segment files its checkpoint names, fewer records than two rings' worth
/// more than the rings hold.
#[test]
fn a_resume_after_the_rings_wrapped_ends_where_an_uninterrupted_run_does() {
    let line = tiny(2, 2, "");
    let small = |episodes| {
        let mut o = opts(Algo::ModifiedMaddpg, episodes, 5);
        o.hyper.replay = 320;
        o
    };
    let (straight, split) = (dir("wrap-straight"), dir("wrap-split"));
    run(&line, &small(4), &straight);
    run(&line, &small(2), &split);
    let mut o = small(4);
    o.resume = true;
    run(&line, &o, &split);
    assert_eq!(policy_bytes(&straight), policy_bytes(&split));
    for out in [&straight, &split] {
        let (header, meta) = checkpoint_header(out);
        assert!(
            !header
                .as_object()
                .unwrap()
                .keys()
                .any(|k| k.ends_with(".data")),
            "the rings are not inside the checkpoint"
        );
        let num = |k: &str| meta[k].as_str().unwrap().parse::<u64>().unwrap();
        assert_eq!(num("replay_len"), 320);
        assert!(num("replay_pushed") > 320, "the ring has wrapped");
        for ring in ["replay", "demos"] {
            let list = meta[format!("{ring}_segments")].as_array().unwrap();
            let count =
                |s: &serde_json::Value| s["count"].as_str().unwrap().parse::<u64>().unwrap();
            let held: u64 = list.iter().map(count).sum();
            // Only the oldest segment may hold records the ring has lost.
            let len = num(&format!("{ring}_len"));
            assert!(
                held >= len && held - len < list.first().map_or(1, count),
                "{ring}"
            );
        }
        assert_eq!(replay_files(out), named_segments(out));
    }
}

/// A copy of the run folder `from` (its files and its `replay` folder).
fn copy_run(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.join("replay")).unwrap();
    for sub in [from.to_path_buf(), from.join("replay")] {
        for e in std::fs::read_dir(&sub).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_file() {
                let rel = e.path().strip_prefix(from).unwrap().to_path_buf();
                std::fs::copy(e.path(), to.join(rel)).unwrap();
            }
        }
    }
}

/// The tag in the names of the segment files of the checkpoint in `out`.
fn segment_tag(out: &Path) -> String {
    checkpoint_header(out).1["segment_tag"]
        .as_str()
        .unwrap()
        .to_string()
}

/// A run started over another one in its folder (`--overwrite`, or any
/// run of the library, the C ABI or Python there) and killed after its
/// segment files were in place but before its checkpoint was does not
/// spoil the old run: no file it writes is one the old checkpoint names,
/// the old run resumes to the bytes of an uninterrupted one, and its next
/// save removes the other run's files. That holds for a run of another
/// seed and for the same run again, whose records fall into other
/// segments under the same first numbers (it saves at other episodes);
/// a run from other starting weights (`--init`) is named apart too.
#[test]
fn a_run_killed_over_another_before_its_checkpoint_leaves_the_old_one_resumable() {
    let line = tiny(2, 2, "");
    let a = |episodes, seed| {
        let mut o = opts(Algo::ModifiedMaddpg, episodes, seed);
        o.hyper.checkpoint_every = 2;
        o
    };
    let (straight, out) = (dir("over-straight"), dir("over-out"));
    run(&line, &a(4, 5), &straight);
    run(&line, &a(2, 5), &out);
    let before = replay_files(&out);
    assert_eq!(before, named_segments(&out));
    // The same seed in another folder: the same tag (nothing else goes in).
    assert_eq!(segment_tag(&out), segment_tag(&straight));
    // Runs B, each as a kill between its segments' renames and its
    // checkpoint's would leave it in `out`: B runs in a copy of `out` (so
    // it starts over A's checkpoint, as `--overwrite` does), then its
    // segment files go into `out`, beside A's checkpoint still in place.
    for (name, b_opts) in [("other-seed", a(1, 6)), ("same-run", a(1, 5))] {
        let b = dir(&format!("over-b-{name}"));
        copy_run(&out, &b);
        run(&line, &b_opts, &b);
        assert_ne!(segment_tag(&b), segment_tag(&out), "{name}");
        let written = replay_files(&b);
        assert_eq!(written, named_segments(&b), "{name}");
        assert!(written.len() >= 2, "{name}: {written:?}");
        for f in &written {
            assert!(!before.contains(f), "{name}: run B writes run A's {f}");
            std::fs::copy(b.join(f), out.join(f)).unwrap();
        }
    }
    let mut o = a(4, 5);
    o.resume = true;
    run(&line, &o, &out);
    assert_eq!(policy_bytes(&straight), policy_bytes(&out));
    assert_eq!(
        replay_files(&out),
        named_segments(&out),
        "the resumed run's save removes runs B's files"
    );
    // From other starting weights, in a folder of its own: another tag.
    let init = dir("over-init");
    let mut i = a(1, 5);
    i.init = Some(straight.to_path_buf());
    run(&line, &i, &init);
    assert_ne!(segment_tag(&init), segment_tag(&straight));
    for f in replay_files(&init) {
        assert!(!before.contains(&f), "a run from other weights writes {f}");
    }
}

/// A run with one critic for both robots resumes to the bytes of an
/// uninterrupted one, is not the per-robot critics' run (which may not
/// resume it), and the algorithms without per-robot critics refuse it.
#[test]
fn a_shared_critic_run_resumes_and_is_a_run_of_its_own() {
    let line = tiny(2, 2, "");
    // The last policy (not the best validated, which may come from before
    // the first update), so that the two kinds of critic show.
    let last = |shared_critic, episodes| {
        let mut o = opts(Algo::ModifiedMaddpg, episodes, 9);
        o.hyper.shared_critic = shared_critic;
        o.hyper.select_every = 0;
        o
    };
    let shared = |episodes| last(true, episodes);
    let (straight, split) = (dir("shared-straight"), dir("shared-split"));
    run(&line, &shared(4), &straight);
    run(&line, &shared(2), &split);
    let mut o = shared(4);
    o.resume = true;
    assert_eq!(run(&line, &o, &split).episodes_done, 4);
    assert_eq!(policy_bytes(&straight), policy_bytes(&split));
    let per = dir("shared-per");
    run(&line, &last(false, 4), &per);
    assert_ne!(policy_bytes(&per), policy_bytes(&straight));
    let mut p = last(false, 6);
    p.resume = true;
    let e = train(&line, &p, &split, &mut |_| true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("shared_critic"), "{e}");
    for algo in [Algo::Ddpg, Algo::Dqn] {
        let mut d = opts(algo, 1, 9);
        d.hyper.shared_critic = true;
        let e = train(&line, &d, &dir("shared-other"), &mut |_| true)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("shared_critic") && e.contains(algo.name()),
            "{e}"
        );
    }
}

#[test]
fn cancelling_saves_the_files_first() {
    let line = tiny(1, 2, "");
    let out = dir("cancel");
    let mut calls = 0;
    let r = train(&line, &opts(Algo::Ddpg, 10, 3), &out, &mut |rep| {
        calls += 1;
        assert_eq!(rep.episode, calls);
        false
    });
    assert!(matches!(r, Err(Error::Cancelled)), "{r:?}");
    assert_eq!(calls, 1);
    let p = NeuralPolicy::load(&out.join("policy.safetensors")).unwrap();
    assert_eq!(
        p.meta().extra.get("trained_episodes").map(String::as_str),
        Some("1")
    );
    let png = std::fs::read(out.join("curve.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    assert!(out.join("checkpoint.safetensors").exists());
}

/// The callback is called from inside a validation, so a cancel there is
/// seen within a shift or two even with the largest validation budget:
/// the run stops, the episode done is saved, its validation is not.
#[test]
fn a_cancel_inside_a_huge_validation_stops_the_run_there() {
    use fmsched::learn::TrainPhase;
    let line = tiny(1, 2, "");
    let out = dir("cancel-validation");
    let mut o = opts(Algo::Ddpg, 10, 3);
    o.hyper.select_every = 1;
    o.hyper.select_episodes = 200;
    let mut phases = Vec::new();
    let r = train(&line, &o, &out, &mut |rep| {
        phases.push(rep.phase);
        !matches!(rep.phase, TrainPhase::Validation { .. })
    });
    assert!(matches!(r, Err(Error::Cancelled)), "{r:?}");
    // No episode-end call: the first call came from inside the validation
    // after episode 1, which it cancelled before its 200 shifts ended.
    assert_eq!(phases.len(), 1, "{phases:?}");
    match phases[0] {
        TrainPhase::Validation { done, of } => assert!(done >= 1 && done < of, "{done} of {of}"),
        p => panic!("{p:?}"),
    }
    let p = NeuralPolicy::load(&out.join("policy.safetensors")).unwrap();
    assert_eq!(
        p.meta().extra.get("trained_episodes").map(String::as_str),
        Some("1")
    );
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    assert_eq!(curve.lines().count(), 2, "{curve}");
}

#[test]
fn bad_training_keys_are_refused_by_name() {
    for (yaml, key) in [
        ("training: {taux: 0.1}\n", "training.taux"),
        ("training: {batch: -4}\n", "training.batch"),
        ("training: {gamma: 1.5}\n", "training.gamma"),
        ("training: {hidden: [64, 0]}\n", "training.hidden"),
        ("training: {no_idle: 3}\n", "training.no_idle"),
        ("training: {demo: fifo}\n", "training.demo"),
        ("training: {demo: random}\n", "training.demo"),
        ("training: {demo: \"rollout:random\"}\n", "training.demo"),
        ("training: {demo: \"rollout:fifo\"}\n", "training.demo"),
        ("training: {demo_frac: 1.5}\n", "training.demo_frac"),
        (
            "training: {select_episodes: 0}\n",
            "training.select_episodes",
        ),
        ("training: {select_seed: -1}\n", "training.select_seed"),
        ("training: {wait_hold: -2}\n", "training.wait_hold"),
    ] {
        let line = tiny(1, 2, yaml);
        let e = HyperParams::from_line(&line).unwrap_err().to_string();
        assert!(e.contains(key), "{yaml}: {e}");
    }
    let line = tiny(1, 2, "training: {tau: 0.05, hidden: [16, 16]}\n");
    let h = HyperParams::from_line(&line).unwrap();
    assert_eq!((h.tau, h.hidden.clone()), (0.05, vec![16, 16]));
}

#[test]
fn transfer_copies_the_tensors_that_fit() {
    let small = tiny(1, 2, "");
    let src = dir("transfer-src");
    run(&small, &opts(Algo::ModifiedMaddpg, 1, 2), &src);
    let big = tiny(3, 3, "");
    let out = dir("transfer-dst");
    let mut o = opts(Algo::ModifiedMaddpg, 1, 2);
    o.init = Some(src.to_path_buf());
    let s = run(&big, &o, &out);
    for k in 0..3 {
        for t in ["l2.weight", "l2.bias"] {
            let want = format!("actor.{k}.{t} <- actor.0.{t}");
            assert!(
                s.transferred.contains(&want),
                "{want} missing: {:?}",
                s.transferred
            );
        }
        // The first layer sees observations of another size and the last
        // one has other actions: their weights stay fresh.
        for t in ["l1.weight", "l3.weight", "l3.bias"] {
            let name = format!("actor.{k}.{t} ");
            assert!(
                !s.transferred.iter().any(|x| x.starts_with(&name)),
                "{name}"
            );
        }
    }
}

/// `--share-actors`: one actor for every robot, written as each robot's
/// (so the file is the usual per-robot layout), which seeds a line with
/// another number of robots whole (the observations and actions do not
/// depend on the robots); algorithms without an actor per robot refuse it.
#[test]
fn shared_actors_are_every_robots_and_seed_another_robot_count() {
    let tensors = |out: &Path| -> Vec<(String, Vec<u8>)> {
        let bytes = policy_bytes(out);
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut v: Vec<(String, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .filter(|(n, _)| n.starts_with("actor."))
            .map(|(n, t)| (n, t.data().to_vec()))
            .collect();
        v.sort();
        v
    };
    let same_for_every_robot = |out: &Path, robots: usize| {
        let t = tensors(out);
        let of = |k: usize| -> Vec<(String, &Vec<u8>)> {
            let p = format!("actor.{k}.");
            t.iter()
                .filter_map(|(n, d)| Some((n.strip_prefix(&p)?.to_string(), d)))
                .collect()
        };
        assert_eq!(of(0).len(), 6, "three layers, weight and bias");
        for k in 1..robots {
            assert_eq!(of(k), of(0), "robot {k}'s actor is not robot 0's");
        }
    };
    let mut o = opts(Algo::ModifiedMaddpg, 2, 4);
    o.hyper.share_actors = true;
    let two = tiny(2, 2, "");
    let src = dir("share-src");
    run(&two, &o, &src);
    same_for_every_robot(&src, 2);
    // Without sharing, the robots' actors differ.
    let per = dir("share-per");
    run(&two, &opts(Algo::ModifiedMaddpg, 2, 4), &per);
    let t = tensors(&per);
    assert_ne!(t[0].1, t[6].1, "{} against {}", t[0].0, t[6].0);
    // Three robots from the two-robot policy: every tensor of the one actor.
    let three = tiny(3, 2, "");
    let out = dir("share-dst");
    let mut o3 = opts(Algo::ModifiedMaddpg, 1, 4);
    o3.hyper.share_actors = true;
    o3.init = Some(src.to_path_buf());
    let s = run(&three, &o3, &out);
    let mut got = s.transferred.clone();
    got.sort();
    let want: Vec<String> = [
        "l1.bias",
        "l1.weight",
        "l2.bias",
        "l2.weight",
        "l3.bias",
        "l3.weight",
    ]
    .iter()
    .map(|t| format!("actor.0.{t} <- actor.0.{t}"))
    .collect();
    assert_eq!(got, want);
    same_for_every_robot(&out, 3);
    for algo in [Algo::Ddpg, Algo::Dqn] {
        let mut o = opts(algo, 1, 4);
        o.hyper.share_actors = true;
        let e = train(&two, &o, &dir("share-refused"), &mut |_: &EpisodeReport| {
            true
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("share_actors"), "{}: {e}", algo.name());
    }
}
