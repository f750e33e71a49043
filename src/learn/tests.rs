//! Unit tests of the learning internals on the case study (a two-hour shift
//! to keep them short): masks, critic loss, actor movement through the
//! critic, and the agreement of the candle actor with the light path.

use super::trainer::Trainer;
use super::*;
use crate::config;
use crate::policy::neural::{policy_bytes, NeuralPolicy};
use crate::policy::rules::{Rule, RuleKind};
use crate::policy::Policy;
use crate::sim::Sim;

fn short_case() -> Arc<Line> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/lines/paper-case-study.yaml"
    );
    let mut line = config::load_line(Path::new(path)).unwrap();
    line.horizon_s = 2.0 * 3600.0;
    Arc::new(line)
}

fn small() -> HyperParams {
    HyperParams {
        // The rule is fast in a debug build; the planner has a test of its own.
        demo: "fcfs-backlog".into(),
        hidden: vec![32, 32],
        demand_hidden: 16,
        batch: 32,
        replay: 4000,
        warmup: 150,
        update_every: 8,
        ..HyperParams::default()
    }
}

/// An empty folder of this process's own under the system's temporary
/// one, `fmsched-{name}-{pid}` (whatever an earlier run left there is
/// removed).
fn fresh_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("fmsched-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The two trainers' policies are the same tensors, byte for byte.
fn assert_same_policy(a: &Trainer, b: &Trainer) {
    let (_, a) = a.policy().unwrap();
    let (_, b) = b.policy().unwrap();
    assert!(a.len() == b.len() && a.iter().zip(&b).all(|(x, y)| x.data == y.data));
}

/// Every algorithm, and modified MADDPG with one critic for every robot,
/// with one actor for every robot, and with both:
/// `(algo, shared_critic, share_actors)`.
fn variants() -> Vec<(Algo, bool, bool)> {
    let mut v: Vec<(Algo, bool, bool)> = Algo::ALL.iter().map(|&a| (a, false, false)).collect();
    v.push((Algo::ModifiedMaddpg, true, false));
    v.push((Algo::ModifiedMaddpg, false, true));
    v.push((Algo::Maddpg, true, true));
    v
}

fn all_records(t: &Trainer) -> super::replay::Batch {
    let idx: Vec<usize> = (0..t.replay.len - 1).collect();
    t.replay.gather(&idx)
}

#[test]
fn behaviour_and_target_actions_never_break_the_mask() {
    let line = short_case();
    for algo in Algo::ALL {
        let mut t = Trainer::new(&line, algo, ObsLayout::Extended, &small(), 11).unwrap();
        t.run_episode().unwrap();
        t.run_episode().unwrap();
        assert!(t.updates > 0, "{}: no updates", algo.name());
        let b = all_records(&t);
        let (k_n, a_n) = (t.dims.k, t.dims.a);
        let mut tasks = 0;
        for k in 0..k_n {
            for i in 0..b.n {
                let a = b.act[k][i];
                assert_eq!(
                    b.mask[k][i * a_n + a],
                    1.0,
                    "{}: behaviour broke the mask",
                    algo.name()
                );
                tasks += (a != a_n - 1) as usize;
            }
        }
        assert!(tasks > 100, "{}: only {tasks} tasks", algo.name());
        let ta = t.learner.target_actions(&b).unwrap();
        for (k, acts) in ta.iter().enumerate() {
            for (i, &a) in acts.iter().enumerate() {
                assert_eq!(
                    b.next_mask[k][i * a_n + a],
                    1.0,
                    "{}: target broke the mask",
                    algo.name()
                );
            }
        }
    }
}

#[test]
fn critic_loss_falls_on_a_fixed_batch() {
    let line = short_case();
    for (algo, shared_critic, share_actors) in variants() {
        // Slow targets, so that the regression problem barely moves.
        let h = HyperParams {
            warmup: 1_000_000,
            tau: 0.001,
            reward_scale: 0.1,
            shared_critic,
            share_actors,
            ..small()
        };
        let mut t = Trainer::new(&line, algo, ObsLayout::Extended, &h, 5).unwrap();
        t.run_episode().unwrap();
        assert_eq!(t.updates, 0);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        let batch = t.replay.sample(64, &mut rng);
        let first = t.learner.update(&batch, &mut rng).unwrap().critic;
        let mut last = first;
        for _ in 0..300 {
            last = t.learner.update(&batch, &mut rng).unwrap().critic;
        }
        assert!(
            last.is_finite() && last < 0.3 * first,
            "{}: critic loss {first} -> {last}",
            algo.name()
        );
    }
}

#[test]
fn the_actor_moves_through_the_critic() {
    let line = short_case();
    for (algo, shared_critic, share_actors) in variants() {
        // No logit penalty and no imitation: any movement comes from the
        // critic's gradient.
        let h = HyperParams {
            warmup: 1_000_000,
            actor_reg: 0.0,
            bc_weight: 0.0,
            shared_critic,
            share_actors,
            ..small()
        };
        let mut t = Trainer::new(&line, algo, ObsLayout::Extended, &h, 8).unwrap();
        t.run_episode().unwrap();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(2);
        let batch = t.replay.sample(64, &mut rng);
        let before: Vec<Vec<f32>> = t
            .learner
            .actor_params()
            .iter()
            .map(|(_, v)| super::nets::values(v).unwrap())
            .collect();
        t.learner.update(&batch, &mut rng).unwrap();
        let after: Vec<Vec<f32>> = t
            .learner
            .actor_params()
            .iter()
            .map(|(_, v)| super::nets::values(v).unwrap())
            .collect();
        let names: Vec<String> = t
            .learner
            .actor_params()
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        for ((n, b), a) in names.iter().zip(&before).zip(&after) {
            let moved = b.iter().zip(a).filter(|(x, y)| x != y).count();
            // First-layer weights of inputs that are always zero in the
            // batch get no gradient; every tensor must still move.
            assert!(moved > 0, "{}: {n} did not move", algo.name());
        }
    }
}

#[test]
fn the_light_path_gives_the_candle_actors_outputs() {
    let line = short_case();
    for algo in Algo::ALL {
        for obs in [ObsLayout::Extended, ObsLayout::Paper] {
            let mut t = Trainer::new(&line, algo, obs, &small(), 3).unwrap();
            t.run_episode().unwrap();
            let (meta, tensors) = t.policy().unwrap();
            let bytes = policy_bytes(&meta, &tensors).unwrap();
            let p = NeuralPolicy::from_bytes(&bytes, "test").unwrap();
            let dm = t.dims;
            let mut sim = Sim::new(line.clone(), 77);
            let mut rule = Rule::new(RuleKind::Random);
            let mut mask = vec![false; dm.a];
            let mut obs_all = vec![0.0f32; dm.k * dm.o];
            let mut input = vec![0.0f32; p.input_len()];
            let mut out = vec![0.0f32; dm.a];
            let mut checked = 0;
            let mut worst = 0.0f32;
            while !sim.done() {
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    for j in 0..dm.k {
                        sim.observe(j, obs, &mut obs_all[j * dm.o..(j + 1) * dm.o]);
                    }
                    for robot in 0..dm.k {
                        let want = t.learner.actor_output(robot, &obs_all).unwrap();
                        p.build_input(&line, &sim.plant_state(), robot, &mut input);
                        p.forward(robot, &input, &mut out).unwrap();
                        for (x, y) in out.iter().zip(&want) {
                            worst = worst.max((x - y).abs() / (1.0 + y.abs()));
                        }
                        checked += 1;
                    }
                    sim.action_mask(r, &mut mask);
                    let a = rule.decide(&sim, r, &mask);
                    sim.act(r, a).unwrap();
                }
                sim.advance();
            }
            assert!(checked >= 500, "only {checked} observations");
            assert!(
                worst <= 1e-5,
                "{} {}: light path differs by {worst}",
                algo.name(),
                obs.name()
            );
        }
    }
}

#[test]
fn demonstration_episodes_are_the_rules_episodes_kept_apart() {
    let line = short_case();
    // No exploration: the demonstration episode is exactly fcfs-backlog's.
    let h = HyperParams {
        demo_episodes: 1,
        eps_start: 0.0,
        eps_end: 0.0,
        ..small()
    };
    let mut t = Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 4).unwrap();
    let row = t.run_episode().unwrap();
    let mut sim = Sim::new(line.clone(), 0);
    let mut rule = Rule::new(RuleKind::FcfsBacklog);
    let mut mask = Vec::new();
    crate::eval::run_episode(&mut sim, &mut rule, episode_seed(4, 0), &mut mask).unwrap();
    let m = sim.metrics_without_bound();
    assert_eq!(row.produced, m.produced);
    assert_eq!(row.satisfaction, m.satisfaction);
    assert_eq!(t.demos.len, t.replay.len);
    let b = all_records(&t);
    let a_n = t.dims.a;
    let mut flagged = 0;
    for k in 0..t.dims.k {
        for i in 0..b.n {
            let asked_with_task = b.mask[k][i * a_n..(i + 1) * a_n - 1]
                .iter()
                .any(|&x| x > 0.5)
                && b.act[k][i] != a_n - 1;
            // A demonstrated action is a task the robot chose; idle robots
            // and waits carry no flag.
            if b.demo[k][i] > 0.5 {
                assert!(asked_with_task, "flag on a non-task at {i}");
                flagged += 1;
            }
        }
    }
    assert!(
        flagged as u64 >= m.decisions / 2,
        "{flagged} flags for {} decisions",
        m.decisions
    );
    // The learner's own episode: the store keeps the demonstrations only.
    let demos = t.demos.len;
    t.run_episode().unwrap();
    assert_eq!(t.demos.len, demos);
    assert!(t.replay.len > demos);
    let idx: Vec<usize> = (demos..t.replay.len - 1).collect();
    let own = t.replay.gather(&idx);
    assert!(own.demo.iter().flatten().all(|&f| f == 0.0));
}

#[test]
fn imitation_pulls_every_actor_to_the_demonstrator() {
    let line = short_case();
    for algo in Algo::ALL {
        let h = HyperParams {
            warmup: 1_000_000,
            demo_episodes: 1,
            eps_start: 0.0,
            eps_end: 0.0,
            bc_weight: 20.0,
            ..small()
        };
        let mut t = Trainer::new(&line, algo, ObsLayout::Extended, &h, 9).unwrap();
        t.run_episode().unwrap();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
        let probe = t.demos.sample(256, &mut rng);
        let agree = |t: &Trainer| -> f64 {
            let (mut hit, mut n) = (0usize, 0usize);
            let o = t.dims.o;
            let a_n = t.dims.a;
            for k in 0..t.dims.k {
                for i in 0..probe.n {
                    if probe.demo[k][i] < 0.5 {
                        continue;
                    }
                    let mut obs_all = Vec::new();
                    for j in 0..t.dims.k {
                        obs_all.extend_from_slice(&probe.obs[j][i * o..(i + 1) * o]);
                    }
                    let out = t.learner.actor_output(k, &obs_all).unwrap();
                    let m = &probe.mask[k][i * a_n..(i + 1) * a_n];
                    let a = super::nets::masked_argmax(&out, |x| m[x] > 0.5);
                    hit += (a == probe.act[k][i]) as usize;
                    n += 1;
                }
            }
            hit as f64 / n as f64
        };
        let before = agree(&t);
        for _ in 0..400 {
            let b = t.demos.sample(64, &mut rng);
            t.learner.update(&b, &mut rng).unwrap();
        }
        let after = agree(&t);
        assert!(
            after > 0.8 && after > before,
            "{}: agreement with the demonstrator {before:.3} -> {after:.3}",
            algo.name()
        );
    }
}

#[test]
fn the_policy_file_holds_the_best_validated_actors() {
    let line = short_case();
    // Validation seeds that wrap around u64::MAX.
    let first = u64::MAX - 1;
    let h = HyperParams {
        select_every: 1,
        select_episodes: 3,
        select_seed: first,
        ..small()
    };
    let mut t = Trainer::new(&line, Algo::Maddpg, ObsLayout::Extended, &h, 6).unwrap();
    let mut rows = Vec::new();
    for _ in 0..4 {
        rows.push(t.run_episode().unwrap());
    }
    let vals: Vec<f64> = rows.iter().map(|r| r.validation.unwrap()).collect();
    let best = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let first_best = vals.iter().position(|&v| v == best).unwrap() + 1;
    assert_eq!(t.selected(), Some((first_best, best)));
    let (meta, tensors) = t.policy().unwrap();
    assert_eq!(meta.extra["selected_episode"], first_best.to_string());
    assert_eq!(meta.extra["validation_seeds"], format!("{first}..1"));
    // The file's actors score exactly the recorded validation.
    let bytes = policy_bytes(&meta, &tensors).unwrap();
    let ms = crate::eval::run_episodes(
        &line,
        || NeuralPolicy::from_bytes(&bytes, "test"),
        3,
        first,
        1,
        &|| {},
    )
    .unwrap();
    let score = ms.iter().map(|m| m.satisfaction).sum::<f64>() / 3.0;
    assert_eq!(score, best);
    // Without validation the file holds the last actors.
    let h0 = HyperParams {
        select_every: 0,
        ..h
    };
    let mut t0 = Trainer::new(&line, Algo::Maddpg, ObsLayout::Extended, &h0, 6).unwrap();
    assert!(t0.run_episode().unwrap().validation.is_none());
    assert_eq!(t0.selected(), None);
}

#[test]
fn exploratory_waits_are_held_when_asked() {
    let line = short_case();
    let waits = |hold: f64| -> f64 {
        let h = HyperParams {
            no_idle: false,
            demo: "none".into(),
            warmup: 1_000_000,
            wait_hold: hold,
            ..small()
        };
        let mut t = Trainer::new(&line, Algo::Dqn, ObsLayout::Extended, &h, 2).unwrap();
        t.run_episode().unwrap();
        let b = all_records(&t);
        let a_n = t.dims.a;
        let (mut w, mut n) = (0usize, 0usize);
        for k in 0..t.dims.k {
            for i in 0..b.n {
                if b.mask[k][i * a_n..(i + 1) * a_n - 1]
                    .iter()
                    .any(|&x| x > 0.5)
                {
                    n += 1;
                    w += (b.act[k][i] == a_n - 1) as usize;
                }
            }
        }
        w as f64 / n as f64
    };
    let (single, held) = (waits(0.0), waits(5.0));
    assert!(single > 0.05, "uniform exploration waits {single:.3}");
    assert!(
        held > 1.5 * single,
        "held waits {held:.3} vs single {single:.3}"
    );
}

/// A checkpoint written before the agents were split into groups (every
/// agent in one stack) is refused with an error that says why.
#[test]
fn a_checkpoint_with_one_stack_of_agents_is_refused_with_the_reason() {
    use super::checkpoint::{with_tensors_renamed, write_atomic};
    let line = short_case();
    let h = HyperParams {
        demo: "none".into(),
        ..small()
    };
    let mut t = Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 3).unwrap();
    let bytes = t.checkpoint_bytes().unwrap();
    // Group 0's tensors under the names of the single stack.
    let old = with_tensors_renamed(&bytes, |name| {
        (!name.starts_with("stack.g1.")).then(|| name.replace("stack.g0.", "stack."))
    });
    let dir = fresh_dir("ckpt-groups");
    let file = dir.join("checkpoint.safetensors");
    write_atomic(&file, &old).unwrap();
    let e = t.restore(&file).expect_err("refused").to_string();
    assert!(e.contains("one stack"), "{e}");
    assert!(e.contains("stack.g0.actor.l1.w"), "{e}");
    assert!(e.contains("Start it afresh"), "{e}");
    write_atomic(&file, &bytes).unwrap();
    t.restore(&file).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn every_episode_records_where_its_time_went() {
    let line = short_case();
    // Two demonstration episodes (the second played ahead while the first
    // is learnt from), then the learner's own; validation every other one.
    let h = HyperParams {
        demo_episodes: 2,
        select_every: 2,
        select_episodes: 2,
        ..small()
    };
    let mut t = Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 3).unwrap();
    t.planned = 4;
    let (mut prev_wall, mut prev_updates) = (0.0, 0);
    for e in 1..=4 {
        let row = t.run_episode().unwrap();
        let p = row.phases.expect("recorded");
        assert_eq!(p.demo_s.is_some(), e <= 2, "episode {e}: {p:?}");
        // The first is played while the training thread waits; the
        // learner's own never wait.
        assert!(e > 1 || p.demo_wait_s > 0.0, "episode {e}: {p:?}");
        assert!(e <= 2 || p.demo_wait_s == 0.0, "episode {e}: {p:?}");
        assert_eq!(p.update_s > 0.0, row.updates > prev_updates, "{e}: {p:?}");
        assert_eq!(p.validation_s > 0.0, e % 2 == 0, "episode {e}: {p:?}");
        // The play ends at the row's wall time; before it since the last
        // row's came that row's validation (and no save: `Trainer::save`
        // is not called here).
        let play = p.env_s + p.update_s + p.demo_wait_s;
        assert!(
            play <= row.wall_s - prev_wall + 1e-6,
            "episode {e}: {play} s of play in {} s",
            row.wall_s - prev_wall
        );
        assert_eq!(p.save_s, Some(0.0));
        (prev_wall, prev_updates) = (row.wall_s + p.validation_s, row.updates);
    }
}

#[test]
fn the_save_time_is_known_in_the_csv_and_missing_only_from_its_own_checkpoint() {
    let line = short_case();
    let dir = std::env::temp_dir().join(format!("fmsched-phases-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = |episodes, resume| TrainOptions {
        algo: Algo::Dqn,
        episodes,
        seed: 2,
        obs: ObsLayout::Extended,
        init: None,
        resume,
        hyper: HyperParams {
            demo_episodes: 0,
            select_every: 0,
            ..small()
        },
    };
    let save_s = |csv: &str| -> Vec<String> {
        let mut lines = csv.lines();
        let col = lines
            .next()
            .unwrap()
            .split(',')
            .position(|c| c == "save_s")
            .expect("a save_s column");
        lines
            .map(|l| l.split(',').nth(col).unwrap().to_string())
            .collect()
    };
    train(&line, &opts(2, false), &dir, &mut |_| true).unwrap();
    let csv = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let saves = save_s(&csv);
    assert_eq!(saves.len(), 2, "{csv}");
    assert!(saves.iter().all(|s| s.parse::<f64>().is_ok()), "{csv}");
    // The checkpoint was written before its own writing was timed: the
    // row it ends with has no save time once resumed; the others keep it.
    train(&line, &opts(3, true), &dir, &mut |_| true).unwrap();
    let csv = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let after = save_s(&csv);
    assert_eq!(after.len(), 3, "{csv}");
    assert_eq!(after[0], saves[0], "{csv}");
    assert_eq!(after[1], "", "{csv}");
    assert!(after[2].parse::<f64>().is_ok(), "{csv}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A checkpoint keeps the demonstrator the run chose; one written before
/// checkpoints kept it resumes by checking again, and one naming a
/// demonstrator the run's `demo` cannot give is refused by name.
#[test]
fn a_checkpoint_names_its_demonstrator_and_a_resume_checks_only_without_it() {
    use super::checkpoint::{with_meta_edited, write_atomic, Loaded};
    use super::trainer::CHECKPOINT_KEY;
    use crate::policy::rollout::Teacher;
    let line = short_case();
    let dir = std::env::temp_dir().join(format!("fmsched-demo-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = |episodes, resume| TrainOptions {
        algo: Algo::Dqn,
        episodes,
        seed: 4,
        obs: ObsLayout::Extended,
        init: None,
        resume,
        hyper: HyperParams {
            demo: "rollout".into(),
            demo_episodes: 1,
            select_every: 0,
            ..small()
        },
    };
    let checks = |o: &TrainOptions| {
        let mut n = 0;
        train(&line, o, &dir, &mut |r| {
            n += usize::from(matches!(r.phase, TrainPhase::Demonstrator { .. }));
            true
        })
        .unwrap();
        n
    };
    assert!(checks(&opts(1, false)) > 0);
    let file = dir.join("checkpoint.safetensors");
    let bytes = std::fs::read(&file).unwrap();
    let head = Loaded::read_head(&file, CHECKPOINT_KEY).unwrap();
    let named = head
        .meta
        .get("demonstrator")
        .and_then(|v| v.as_str())
        .map(String::from);
    let named = named.expect("the checkpoint names the demonstrator");
    assert!(Teacher::from_spec(&named).is_some(), "{named}");
    // As an older version wrote it: the check runs again, same run.
    let older = with_meta_edited(&bytes, |m| {
        m.remove("demonstrator");
    });
    write_atomic(&file, &older).unwrap();
    assert!(checks(&opts(2, true)) > 0);
    let two = std::fs::read(dir.join("policy.safetensors")).unwrap();
    // A demonstrator `rollout` never gives.
    let odd = with_meta_edited(&bytes, |m| {
        m.insert("demonstrator".into(), serde_json::Value::from("random"));
    });
    write_atomic(&file, &odd).unwrap();
    let e = train(&line, &opts(2, true), &dir, &mut |_| true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("demonstrator") && e.contains("random"), "{e}");
    assert!(e.contains("checkpoint.safetensors"), "{e}");
    // The stored one: no check, the same policy as the checked resume.
    write_atomic(&file, &bytes).unwrap();
    assert_eq!(checks(&opts(2, true)), 0);
    assert_eq!(std::fs::read(dir.join("policy.safetensors")).unwrap(), two);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A save leaves the checkpoint's flush and rename to a thread of its own;
/// waiting puts the file in place, and the next save waits first.
#[test]
fn a_save_finishes_the_checkpoint_beside_the_next_episode() {
    use super::checkpoint::Loaded;
    use super::trainer::CHECKPOINT_KEY;
    let line = short_case();
    let h = HyperParams {
        demo: "none".into(),
        select_every: 0,
        ..small()
    };
    let dir = fresh_dir("async-save");
    let mut t = Trainer::new(&line, Algo::Dqn, ObsLayout::Extended, &h, 1).unwrap();
    let file = dir.join("checkpoint.safetensors");
    for episode in 1..=2 {
        let row = t.play_episode().unwrap();
        t.curve.push(row);
        t.save(&dir).unwrap();
        assert!(
            t.finishing.is_some(),
            "the checkpoint's finish is left to a thread"
        );
        t.wait_saved().unwrap();
        assert!(t.finishing.is_none());
        let c = Loaded::read_head(&file, CHECKPOINT_KEY).unwrap();
        assert_eq!(c.u64("episode").unwrap(), episode);
        let temps = std::fs::read_dir(&dir)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .contains(".tmp.")
            })
            .count();
        assert_eq!(temps, 0);
    }
    drop(t);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A checkpoint with the rings inside (before they went into segment
/// files) still resumes: the rings come back position by position, the
/// next save writes every record they hold as segments, and the run goes
/// on to the bytes of the run that never stopped.
#[test]
fn a_checkpoint_with_the_rings_inside_resumes_and_saves_them_as_segments() {
    let line = short_case();
    // A ring smaller than two episodes' records, so that it has wrapped.
    let h = HyperParams {
        replay: 200,
        select_every: 0,
        ..small()
    };
    let dir = fresh_dir("rings-inside");
    let file = dir.join("checkpoint.safetensors");
    let mut straight =
        Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 4).unwrap();
    for _ in 0..2 {
        let row = straight.play_episode().unwrap();
        straight.curve.push(row);
    }
    assert_eq!(straight.replay.len, 200, "the ring has wrapped");
    assert!(straight.demos.len > 0);
    super::checkpoint::write_atomic(&file, &straight.checkpoint_bytes_rings_inside().unwrap())
        .unwrap();
    let same_rings = |a: &Trainer, b: &Trainer| {
        for (x, y) in [(&a.replay, &b.replay), (&a.demos, &b.demos)] {
            assert_eq!((x.len, x.pos), (y.len, y.pos));
            assert_eq!(y.pushed % y.cap as u64, y.pos as u64);
            assert!(x.data == y.data);
        }
    };
    let mut old = Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 4).unwrap();
    old.restore(&file).unwrap();
    same_rings(&straight, &old);
    assert!(!dir.join(super::segments::DIR).exists());
    old.save(&dir).unwrap();
    old.wait_saved().unwrap();
    let mut new = Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 4).unwrap();
    new.restore(&file).unwrap();
    same_rings(&straight, &new);
    let segments = std::fs::read_dir(dir.join(super::segments::DIR))
        .unwrap()
        .count();
    assert!(segments >= 2, "{segments} segment files");
    for t in [&mut straight, &mut new] {
        let row = t.play_episode().unwrap();
        t.curve.push(row);
    }
    assert_same_policy(&straight, &new);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Whether `name` (in the `replay` folder) has the form of segment names
/// before runs had tags: `{ring}-{first:012}.safetensors`.
fn untagged(name: &str) -> bool {
    let first = ["replay-", "demos-"]
        .iter()
        .find_map(|r| name.strip_prefix(r))
        .and_then(|n| n.strip_suffix(".safetensors"));
    first.is_some_and(|n| n.len() == 12 && n.bytes().all(|b| b.is_ascii_digit()))
}

/// A checkpoint of the layout before runs had tags (segment files
/// `replay/{ring}-{first}.safetensors`, no `segment_tag` in its metadata)
/// resumes to the bytes of the run that never stopped, and its run goes on
/// writing names of that form (the checkpoint names them as they are).
#[test]
fn a_checkpoint_of_untagged_segments_resumes_and_keeps_their_names() {
    use super::checkpoint::{with_meta_edited, write_atomic, Loaded};
    use super::trainer::CHECKPOINT_KEY;
    let line = short_case();
    let h = HyperParams {
        replay: 200,
        select_every: 0,
        ..small()
    };
    let dir = fresh_dir("untagged");
    let file = dir.join("checkpoint.safetensors");
    let on_disk = || {
        let mut names: Vec<String> = std::fs::read_dir(dir.join(super::segments::DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    let named = || {
        let c = Loaded::read_head(&file, CHECKPOINT_KEY).unwrap();
        let mut names: Vec<String> = super::segments::RINGS
            .iter()
            .flat_map(|r| c.meta[&format!("{r}_segments")].as_array().unwrap().clone())
            .map(|s| {
                s["file"]
                    .as_str()
                    .unwrap()
                    .trim_start_matches("replay/")
                    .to_string()
            })
            .collect();
        names.sort();
        names
    };
    let new = || Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 4).unwrap();
    let mut straight = new();
    for _ in 0..2 {
        let row = straight.play_episode().unwrap();
        straight.curve.push(row);
    }
    // The first episode saved as fmsched wrote it before the tags.
    let mut old = new();
    let row = old.play_episode().unwrap();
    old.curve.push(row);
    old.segment_tag = None;
    old.save(&dir).unwrap();
    old.wait_saved().unwrap();
    drop(old);
    let bytes = std::fs::read(&file).unwrap();
    write_atomic(
        &file,
        &with_meta_edited(&bytes, |m| {
            m.remove("segment_tag").expect("the key is written");
        }),
    )
    .unwrap();
    let c = Loaded::read_head(&file, CHECKPOINT_KEY).unwrap();
    assert!(!c.meta.contains_key("segment_tag"));
    let before = on_disk();
    assert!(
        before.len() >= 2 && before.iter().all(|n| untagged(n)),
        "{before:?}"
    );
    assert_eq!(before, named());
    // Resumed: the names stay of that form, the bytes those of `straight`.
    let mut resumed = new();
    assert!(resumed.segment_tag.is_some(), "a fresh run has a tag");
    resumed.restore(&file).unwrap();
    assert_eq!(resumed.segment_tag, None);
    let row = resumed.play_episode().unwrap();
    resumed.curve.push(row);
    resumed.save(&dir).unwrap();
    resumed.wait_saved().unwrap();
    let after = on_disk();
    assert!(after.iter().all(|n| untagged(n)), "{after:?}");
    assert!(after.iter().any(|n| !before.contains(n)), "{after:?}");
    assert_eq!(after, named());
    assert_same_policy(&straight, &resumed);
    // And that checkpoint, now with `segment_tag: null`, resumes too.
    let mut again = new();
    again.restore(&file).unwrap();
    assert_eq!(again.segment_tag, None);
    std::fs::remove_dir_all(&dir).unwrap();
}
