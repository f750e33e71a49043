//! The joint decision protocol: every policy assigns the pending robots of an
//! epoch at once (`Policy::decide_epoch`); the workcenter-initiated rules;
//! the per-robot form agreeing with the joint one; a neural policy's joint
//! call over a reported plant state agreeing with the simulator.

mod support;

use fmsched::env::{Action, PlantBuf};
use fmsched::policy::neural::{policy_bytes, random_policy, ActorKind, NeuralPolicy};
use fmsched::policy::rollout::Rollout;
use fmsched::policy::Epoch;
use fmsched::{Line, ObsLayout, Policy, Rule, RuleKind, Sim};
use std::sync::Arc;
use support::{case_study, line};

/// The case study and the shipped random lines, shortened to `hours`.
fn lines(hours: f64) -> Vec<Arc<Line>> {
    let mut out = vec![case_study()];
    for k in 0..5 {
        let path = format!("examples/lines/random/line-{k:03}.yaml");
        out.push(Arc::new(
            fmsched::config::load_line(&path).expect("shipped line"),
        ));
    }
    out.into_iter()
        .map(|l| {
            let mut l = (*l).clone();
            l.horizon_s = hours * 3600.0;
            Arc::new(l)
        })
        .collect()
}

fn neural(line: &Line, layout: ObsLayout, seed: u64) -> NeuralPolicy {
    let (m, t) = random_policy(
        line,
        "modified-maddpg",
        ActorKind::PerRobot,
        layout,
        &[16, 12],
        seed,
    );
    NeuralPolicy::from_bytes(&policy_bytes(&m, &t).unwrap(), "fixture").unwrap()
}

/// Run an episode with strict epochs; after each joint decision check that
/// no machine got two robots, that every assigned robot was pending, and the
/// simulator's invariants. Returns (epochs, tasks assigned).
fn check_episode(line: &Arc<Line>, policy: &mut dyn Policy, seed: u64) -> (u64, u64) {
    let mut sim = Sim::new(line.clone(), seed);
    policy.reset(seed);
    let mut mask = Vec::new();
    let wait = line.n_actions() - 1;
    let (mut epochs, mut tasks) = (0, 0);
    while !sim.done() {
        let pending: Vec<u32> = sim.pending().to_vec();
        policy
            .decide_epoch(&mut Epoch::strict(&mut sim, &mut mask))
            .unwrap_or_else(|e| panic!("{}: {e}", policy.name()));
        let acts = sim.epoch_actions().to_vec();
        let mut taken = vec![false; line.n_machines()];
        for (r, &a) in acts.iter().enumerate() {
            if a as usize == wait {
                continue;
            }
            assert!(pending.contains(&(r as u32)), "robot {r} was not pending");
            let Some(Action::Task { machine, .. }) = Action::decode(line, a as usize) else {
                panic!("action {a} does not decode");
            };
            assert!(
                !taken[machine],
                "{}: two robots on machine {machine}",
                policy.name()
            );
            taken[machine] = true;
            tasks += 1;
        }
        sim.check_invariants().unwrap();
        epochs += 1;
        sim.advance();
    }
    (epochs, tasks)
}

#[test]
fn joint_assignments_are_feasible_and_never_share_a_machine() {
    for line in lines(2.0) {
        for kind in RuleKind::ALL {
            let (epochs, tasks) = check_episode(&line, &mut Rule::new(kind), 11);
            assert!(
                epochs > 50 && tasks > 50,
                "{} on {}",
                kind.name(),
                line.name
            );
        }
        let mut p = neural(&line, ObsLayout::Team, 3);
        check_episode(&line, &mut p, 12);
    }
    // The planner, on a short look-ahead (strict: its choices are feasible).
    let line = &lines(1.0)[0];
    let mut p = Rollout::new(RuleKind::NearestRobot, 300.0, 2);
    check_episode(line, &mut p, 13);
}

/// Two robots, one at S4 and one at S1; S1 and S4 both have a task at t = 0
/// (S4 has parts waiting in B3), both ready since 0.
fn two_ready_machines() -> Arc<Line> {
    line(
        "name: hand-built\nhorizon_h: 1\ntravel_s: 5\n\
         robots: {count: 2, start: [S4, S1]}\n\
         machines:\n\
         - {name: S1, processing_s: 60, load_s: 15, unload_s: 10}\n\
         - {name: S2, processing_s: 60, load_s: 15, unload_s: 10}\n\
         - {name: S3, processing_s: 60, load_s: 15, unload_s: 10}\n\
         - {name: S4, processing_s: 60, load_s: 15, unload_s: 10}\n\
         buffers: [{capacity: 5}, {capacity: 5}, {capacity: 5, initial: {P1: 2}}]\n\
         products: [{name: P1, route: [S1, S2, S3, S4]}]\n\
         demand: {process: deterministic, rate_per_h: 30, mix: [1]}\n",
    )
}

fn first_epoch(line: &Arc<Line>, policy: &mut dyn Policy) -> Vec<u32> {
    let mut sim = Sim::new(line.clone(), 1);
    assert_eq!(sim.pending(), &[0, 1]);
    let mut mask = Vec::new();
    policy
        .decide_epoch(&mut Epoch::strict(&mut sim, &mut mask))
        .unwrap();
    sim.epoch_actions().to_vec()
}

#[test]
fn nearest_robot_sends_the_nearer_robot() {
    let line = two_ready_machines();
    let lp1 = line.n_products() as u32 + 1;
    // S1 (index 0) and S4 (index 3), each loading P1.
    let (s1, s4) = (0, 3 * lp1);
    // fcfs-backlog: robot 0 (at S4) takes the first ready machine, S1, and
    // robot 1 (at S1) goes to S4: both travel the length of the line.
    assert_eq!(
        first_epoch(&line, &mut Rule::new(RuleKind::FcfsBacklog)),
        [s1, s4]
    );
    // nearest-robot: S1 is first in ready order and calls robot 1, which
    // stands there; S4 gets robot 0. Nobody travels.
    for kind in [
        RuleKind::NearestRobot,
        RuleKind::BottleneckNearestRobot,
        RuleKind::ShortestTask,
    ] {
        assert_eq!(
            first_epoch(&line, &mut Rule::new(kind)),
            [s4, s1],
            "{}",
            kind.name()
        );
    }
}

#[test]
fn nearest_robot_leaves_the_farther_robot_waiting_for_a_single_task() {
    // Only S1 has a task (B3 empty): robot 1 stands at S1 and takes it.
    let line = line(
        "name: one-task\nhorizon_h: 1\ntravel_s: 5\n\
         robots: {count: 2, start: [S3, S1]}\n\
         machines:\n\
         - {name: S1, processing_s: 60, load_s: 15, unload_s: 10}\n\
         - {name: S2, processing_s: 60, load_s: 15, unload_s: 10}\n\
         - {name: S3, processing_s: 60, load_s: 15, unload_s: 10}\n\
         buffers: [{capacity: 5}, {capacity: 5}]\n\
         products: [{name: P1, route: [S1, S2, S3]}]\n\
         demand: {process: deterministic, rate_per_h: 30, mix: [1]}\n",
    );
    let wait = line.n_actions() as u32 - 1;
    assert_eq!(
        first_epoch(&line, &mut Rule::new(RuleKind::NearestRobot)),
        [wait, 0]
    );
    assert_eq!(
        first_epoch(&line, &mut Rule::new(RuleKind::FcfsBacklog)),
        [0, wait]
    );
}

/// Along whole episodes: asking `decide` for every pending robot in robot
/// order on the live simulator gives what `decide_epoch` gives on a copy.
/// Returns (decisions compared, disagreements).
fn agreement(line: &Arc<Line>, make: &dyn Fn() -> Box<dyn Policy>, seed: u64) -> (u64, u64) {
    let (mut joint, mut single) = (make(), make());
    joint.reset(seed);
    single.reset(seed);
    let mut sim = Sim::new(line.clone(), seed);
    let mut mask = vec![false; line.n_actions()];
    let mut scratch = Vec::new();
    let (mut n, mut differ) = (0, 0);
    while !sim.done() {
        let mut copy = sim.clone();
        joint
            .decide_epoch(&mut Epoch::strict(&mut copy, &mut scratch))
            .unwrap();
        let plan = copy.epoch_actions().to_vec();
        for k in 0..sim.pending().len() {
            let r = sim.pending()[k] as usize;
            sim.action_mask(r, &mut mask);
            let a = single.decide(&sim, r, &mask);
            sim.act(r, a).expect("the per-robot answer is feasible");
            n += 1;
            differ += (a as u32 != plan[r]) as u64;
        }
        // Continue from the joint assignment's state when they differ, so
        // the two runs stay on one trajectory.
        if sim.epoch_actions() != plan.as_slice() {
            sim = copy;
        }
        sim.advance();
    }
    (n, differ)
}

#[test]
fn per_robot_answers_agree_with_the_joint_assignment() {
    for line in lines(4.0) {
        for kind in RuleKind::ALL {
            let (n, differ) = agreement(&line, &|| Box::new(Rule::new(kind)), 5);
            assert!(n > 100);
            if kind.workcenter_initiated() {
                // The per-robot form answers from the joint assignment of the
                // state it is given; it waits only where that answer relies on
                // a part an earlier assignment freed at once. Rare.
                assert!(
                    differ * 200 <= n,
                    "{} on {}: {differ} of {n} differ",
                    kind.name(),
                    line.name
                );
            } else {
                assert_eq!(differ, 0, "{} on {}", kind.name(), line.name);
            }
        }
        for layout in [ObsLayout::Extended, ObsLayout::Team] {
            let p = neural(&line, layout, 9);
            let (n, differ) = agreement(&line, &|| Box::new(p.clone()), 6);
            assert!(n > 100);
            assert_eq!(differ, 0, "neural {} on {}", layout.name(), line.name);
        }
    }
}

/// `PlantBuf::assign` makes exactly the plant-state changes the simulator
/// makes at a decision, and `decide_epoch_plant` on the simulator's state at
/// the start of an epoch is the simulator's own joint assignment.
#[test]
fn joint_call_over_a_plant_state_matches_the_simulator() {
    let mut tasks_of = [0u64; 3];
    for line in lines(3.0) {
        for (li, layout) in [ObsLayout::Paper, ObsLayout::Extended, ObsLayout::Team]
            .into_iter()
            .enumerate()
        {
            let mut p = neural(&line, layout, 21);
            let mut sim = Sim::new(line.clone(), 8);
            p.reset(8);
            let mut mask = Vec::new();
            let mut out = vec![0usize; line.n_robots()];
            let (mut buf, mut after) = (PlantBuf::default(), PlantBuf::default());
            let mut tasks = 0;
            while !sim.done() {
                p.decide_epoch_plant(&line, &sim.plant_state(), &mut out)
                    .unwrap();
                buf.copy_from(&sim.plant_state());
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    mask.resize(line.n_actions(), false);
                    sim.action_mask(r, &mut mask);
                    let a = p.decide(&sim, r, &mask);
                    sim.act(r, a).unwrap();
                    buf.assign(&line, r, Action::decode(&line, a).unwrap());
                    after.copy_from(&sim.plant_state());
                    assert_eq!(
                        buf,
                        after,
                        "{} on {} at t = {}",
                        layout.name(),
                        line.name,
                        sim.time_s()
                    );
                    tasks += (a + 1 != line.n_actions()) as u64;
                }
                let acts: Vec<usize> = sim.epoch_actions().iter().map(|&a| a as usize).collect();
                assert_eq!(out, acts, "{} on {}", layout.name(), line.name);
                sim.advance();
            }
            tasks_of[li] += tasks;
        }
    }
    // Random actors may prefer waiting on some lines; over all lines each
    // layout must have assigned real tasks for the comparison to mean anything.
    assert!(
        tasks_of.iter().all(|&t| t > 100),
        "tasks per layout: {tasks_of:?}"
    );
}

/// Policy files of the earlier layouts (session 2's shipped extended-layout
/// policy, kept as a fixture) still load and decide.
#[test]
fn old_policy_files_load_and_decide() {
    let line = case_study();
    let p = NeuralPolicy::load(std::path::Path::new(
        "tests/fixtures/paper-case-study-extended.safetensors",
    ))
    .expect("the session-2 policy loads");
    assert_eq!(p.meta().obs_layout, ObsLayout::Extended);
    p.check_line(&line).unwrap();
    let m = fmsched::eval::run_episodes(&line, || Ok(p.clone()), 2, 1_000_000, 1, &|| {}).unwrap();
    assert!(m.iter().all(|e| e.satisfaction > 0.5));
}
