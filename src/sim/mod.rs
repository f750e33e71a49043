//! The discrete-event simulator of docs/model.md §1-4.
//!
//! Time runs from event to event (a processing, unloading or loading end, a
//! failure or repair, a robot's arrival, an order, the end of the shift) and
//! stops at every decision epoch: whenever an idle robot has a feasible task
//! other than wait. The robots to decide are [`Sim::pending`]; each is given
//! an action with [`Sim::act`] in robot order, every action checked against
//! the state the robots before it left; [`Sim::advance`] then runs to the
//! next epoch and returns the reward of Eq. 6 for the interval.
//!
//! ```
//! use std::sync::Arc;
//! let line = Arc::new(fmsched::config::load_line("examples/lines/paper-case-study.yaml").unwrap());
//! let mut sim = fmsched::Sim::new(line.clone(), 7);
//! let mut mask = vec![false; line.n_actions()];
//! while !sim.done() {
//!     for k in 0..sim.pending().len() {
//!         let r = sim.pending()[k] as usize;
//!         sim.action_mask(r, &mut mask);
//!         let a = mask.iter().position(|&ok| ok).unwrap(); // first feasible
//!         sim.act(r, a).unwrap();
//!     }
//!     sim.advance();
//! }
//! assert!(sim.metrics().produced.iter().sum::<f64>() > 0.0);
//! ```
//!
//! Memory is fixed when the simulator is made: nothing in `act` or `advance`
//! allocates, whatever the horizon.

mod budget;
mod metrics;
pub mod rng;
pub mod trace;

pub use metrics::{EpisodeMetrics, MachineTimes, RobotTimes};
pub use trace::{TraceEvent, TraceKind};

use crate::config::schema::DemandProcess;
use crate::env::{self, Action, MachineState, ObsLayout, PlantState};
use crate::error::{Error, Result};
use crate::line::{Dest, Line};
use rng::Stream;
use std::sync::Arc;
use trace::Recorder;

const INF: f64 = f64::INFINITY;

/// Lanes of the event scan ([`Sim::next_event`]).
const LANES: usize = 4;

/// The bits `0 .. n` set (`n <= 64`): every machine's or robot's bit.
#[inline]
pub(crate) fn bits_below(n: usize) -> u64 {
    if n >= 64 {
        u64::MAX
    } else {
        (1u64 << n) - 1
    }
}

/// The events one episode may handle unless [`Sim::set_event_budget`] says
/// otherwise: twice the most a valid line may need by the validation's
/// estimate (`config::MAX_EPISODE_EVENTS`, 5e7), so a valid line never
/// meets it, and about ten seconds of simulation at the simulator's speed,
/// so no `advance` runs for hours should the estimate be wrong.
pub const DEFAULT_EVENT_BUDGET: u64 = 100_000_000;

/// What a machine is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Op {
    /// Nothing: empty, or holding a finished part.
    Idle,
    /// A robot is on its way to serve it.
    AwaitRobot,
    /// The robot has arrived but the machine is down: service starts at
    /// the repair (nothing is unloaded or loaded on a down machine).
    AwaitRepair,
    Unloading,
    Loading,
    Processing,
}

impl Op {
    #[inline]
    fn timed(self) -> bool {
        matches!(self, Op::Unloading | Op::Loading | Op::Processing)
    }
}

/// How a machine spends time, for the metrics (docs/model.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MachineStatus {
    /// Processing, or being loaded or unloaded, while up.
    Busy = 0,
    Down = 1,
    /// Up, empty, and no unclaimed part for it upstream.
    Starved = 2,
    /// Up, holding a finished part whose destination buffer is full.
    Blocked = 3,
    /// Up, could work, but no robot has arrived yet.
    Waiting = 4,
}

/// The result of [`Sim::advance`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Simulation time at the new epoch (or the horizon), seconds.
    pub time_s: f64,
    /// Reward of Eq. 6 for the interval since the previous epoch.
    pub reward: f64,
    /// The shift has ended.
    pub done: bool,
}

/// A machine's state besides its [`MachineState`] (which the plant state
/// borrows as one slice).
#[derive(Debug, Clone, Copy)]
struct Mach {
    op: Op,
    was_ready: bool,
    status: MachineStatus,
    /// The robot of the task in progress, and the type it loads (`-1`:
    /// none).
    task_robot: u32,
    task_load: i32,
    /// Time left of a timed operation held by a failure.
    op_left: f64,
    ready_since: f64,
    status_since: f64,
    time_in: [f64; 5],
}

impl Default for Mach {
    fn default() -> Mach {
        Mach {
            op: Op::Idle,
            was_ready: false,
            status: MachineStatus::Starved,
            task_robot: 0,
            task_load: -1,
            op_left: 0.0,
            ready_since: 0.0,
            status_since: 0.0,
            time_in: [0.0; 5],
        }
    }
}

/// A robot's time statistics.
#[derive(Debug, Clone, Copy, Default)]
struct RobotStat {
    busy_s: f64,
    travel_s: f64,
    busy_since: f64,
    travel_since: f64,
}

#[derive(Debug, Clone, Copy)]
enum Event {
    OpEnd(usize),
    Toggle(usize),
    Arrive(usize),
    Order,
    Horizon,
}

/// One episode of a line. Cheap to [`reset`](Sim::reset); not `Sync` in use
/// (one thread at a time), but `Send`.
#[derive(Debug, Clone)]
pub struct Sim {
    line: Arc<Line>,
    seed: u64,
    t: f64,
    done: bool,
    // Machines (plant-state layout).
    ms: Vec<MachineState>,
    /// Per machine, the rest of its state (one array: the status refresh
    /// and the event handlers read one pointer, not one per field).
    mach: Vec<Mach>,
    /// When each pending event happens (`INF`: none), in the order
    /// simultaneous events take: operation ends by machine, then failures and
    /// repairs by machine (from `toggles`), robot arrivals by robot (from
    /// `travels`), orders (from `orders`: one slot for Poisson demand, one
    /// per type for deterministic demand), then `INF` up to a whole number
    /// of [`LANES`]. One array, so the next event is one scan.
    times: Vec<f64>,
    /// The end of the order slots in `times` (the padding follows).
    orders_end: usize,
    toggles: usize,
    travels: usize,
    orders: usize,
    fail_rng: Vec<Stream>,
    // Buffers: unclaimed parts, physical parts, unclaimed free slots.
    buf_parts: Vec<u32>,
    buf_phys: Vec<u32>,
    buf_free: Vec<u32>,
    /// Unclaimed parts per buffer, all types.
    buf_parts_total: Vec<u32>,
    // Robots.
    robot_machine: Vec<u32>,
    robot_busy: Vec<u8>,
    robot_task: Vec<u32>,
    /// Per robot: when its current task is expected to end (travel plus
    /// service at decision time, failures not foreseen).
    robot_free_at: Vec<f64>,
    // Demand and production.
    demand: Vec<f64>,
    produced: Vec<f64>,
    released: Vec<f64>,
    demand_rng: Stream,
    next_order_type: usize,
    // Statistics.
    /// Machines whose status may have changed since the last refresh.
    dirty: u64,
    /// Machines with a feasible task (as of the last refresh).
    task_bits: u64,
    /// Per buffer: the machines whose finished part may go into it (a
    /// change of its free slots can block or unblock them).
    feeders: Vec<u64>,
    /// `routes[j * L + l]`: type `l` is routed through machine `j` (the
    /// line's routing by machine, for the masks). Shared by the copies.
    routes: Arc<[bool]>,
    /// Per robot, the time statistics.
    rstat: Vec<RobotStat>,
    d_sc: f64,
    ppl_unit_s: f64,
    d_sc_at_epoch: f64,
    total_reward: f64,
    decisions: u64,
    events: u64,
    // The epoch.
    pending: Vec<u32>,
    /// Bit `r`: robot `r` has acted in this epoch.
    acted: u64,
    /// Bit `r`: robot `r` is pending and has not acted yet in this epoch
    /// ([`Sim::awaits`]).
    waiting: u64,
    /// Bit `r`: robot `r` is idle (`robot_busy[r] == 0`), kept with it so
    /// that an epoch opens and checks for idle robots without a scan.
    idle: u64,
    /// Per robot: the action applied in this epoch (wait until it acts).
    epoch_action: Vec<u32>,
    /// Decision epochs opened so far in the episode.
    epochs: u64,
    /// The event trace, when recording (see [`trace`]).
    trace: Recorder,
    /// Most events the episode may handle ([`Sim::set_event_budget`]).
    event_budget: u64,
    /// The episode stopped at its event budget (it is `done` too).
    out_of_events: bool,
    /// The earliest of `times` and its slot, as the scan gives them
    /// ([`earliest`]), kept from the scan that ended the last run of events
    /// at an epoch and updated by the writes to `times` made while the
    /// robots act ([`Sim::set_time`]); `next_slot` is [`STALE`] when it is
    /// not known.
    next_at: f64,
    next_slot: usize,
}

/// Machine `mc`'s status becomes `status` at time `t` (a refresh's record
/// of a change: the time in the old status, `D_sc` for the bottleneck
/// standing still, the time of the change); nothing when it is the same.
#[inline(always)]
fn set_status(mc: &mut Mach, status: MachineStatus, t: f64, bottleneck: bool, d_sc: &mut f64) {
    let old = mc.status;
    if status != old {
        let dt = t - mc.status_since;
        mc.time_in[old as usize] += dt;
        if bottleneck && old != MachineStatus::Busy {
            *d_sc += dt;
        }
        mc.status_since = t;
        mc.status = status;
    }
}

/// [`Sim::next_slot`] when the earliest event is not known.
const STALE: usize = usize::MAX;

/// Machine `j`'s status and whether it is ready, from its state `ms` and
/// operation `op` and the buffers' free slots and unclaimed parts.
#[inline(always)]
fn status_of(
    line: &Line,
    ms: MachineState,
    op: Op,
    buf_free: &[u32],
    buf_parts_total: &[u32],
    j: usize,
) -> (MachineStatus, bool) {
    let status = if ms.up == 0 {
        MachineStatus::Down
    } else if op.timed() {
        MachineStatus::Busy
    } else if op != Op::Idle {
        // A robot is on its way (or waits for a repair).
        MachineStatus::Waiting
    } else if ms.finished == 1 {
        let unload = match line.dest(ms.product as usize, j) {
            Dest::Sink => true,
            Dest::Buffer(b) => buf_free[b] > 0,
        };
        if unload {
            MachineStatus::Waiting
        } else {
            MachineStatus::Blocked
        }
    } else if ms.product < 0 && j > 0 && buf_parts_total[j - 1] == 0 {
        MachineStatus::Starved
    } else {
        MachineStatus::Waiting
    };
    // Ready: up, unassigned, empty or finished.
    let ready = ms.up == 1 && ms.assigned == 0 && (ms.product < 0 || ms.finished == 1);
    (status, ready)
}

impl Sim {
    /// A simulator of `line` for the episode `seed`, run to its first epoch.
    pub fn new(line: Arc<Line>, seed: u64) -> Sim {
        let (m, n_l, nb, n) = (
            line.n_machines(),
            line.n_products(),
            line.n_buffers(),
            line.n_robots(),
        );
        let n_orders = match line.demand.process {
            DemandProcess::Poisson => 1,
            DemandProcess::Deterministic => n_l,
        };
        let mut sim = Sim {
            seed,
            t: 0.0,
            done: false,
            ms: vec![MachineState::default(); m],
            mach: vec![Mach::default(); m],
            // Padded with never-set slots to whole lanes of `next_event`.
            times: vec![INF; (2 * m + n + n_orders).next_multiple_of(LANES)],
            orders_end: 2 * m + n + n_orders,
            toggles: m,
            travels: 2 * m,
            orders: 2 * m + n,
            fail_rng: (0..m)
                .map(|j| Stream::new(seed, rng::machine_stream(j)))
                .collect(),
            buf_parts: vec![0; nb * n_l],
            buf_phys: vec![0; nb * n_l],
            buf_free: vec![0; nb],
            buf_parts_total: vec![0; nb],
            robot_machine: vec![0; n],
            robot_busy: vec![0; n],
            robot_task: vec![0; n],
            robot_free_at: vec![0.0; n],
            demand: vec![0.0; n_l],
            produced: vec![0.0; n_l],
            released: vec![0.0; n_l],
            demand_rng: Stream::new(seed, rng::DEMAND_STREAM),
            next_order_type: 0,
            dirty: 0,
            task_bits: 0,
            routes: (0..m)
                .flat_map(|j| (0..n_l).map(move |l| (l, j)))
                .map(|(l, j)| line.routed(l, j))
                .collect(),
            feeders: (0..nb)
                .map(|b| {
                    (0..m)
                        .filter(|&j| {
                            (0..n_l)
                                .any(|l| line.routed(l, j) && line.dest(l, j) == Dest::Buffer(b))
                        })
                        .fold(0u64, |acc, j| acc | 1 << j)
                })
                .collect(),
            rstat: vec![RobotStat::default(); n],
            d_sc: 0.0,
            ppl_unit_s: line.ppl_unit_s(),
            d_sc_at_epoch: 0.0,
            total_reward: 0.0,
            decisions: 0,
            events: 0,
            pending: Vec::with_capacity(n),
            acted: 0,
            waiting: 0,
            idle: 0,
            epoch_action: vec![0; n],
            epochs: 0,
            trace: Recorder(None),
            event_budget: DEFAULT_EVENT_BUDGET,
            out_of_events: false,
            next_at: INF,
            next_slot: STALE,
            line,
        };
        sim.reset(seed);
        sim
    }

    /// Start a new episode with `seed`, reusing all memory.
    pub fn reset(&mut self, seed: u64) {
        self.next_slot = STALE;
        let line = self.line.clone();
        let n_l = line.n_products();
        self.seed = seed;
        self.t = 0.0;
        self.done = false;
        self.out_of_events = false;
        for j in 0..line.n_machines() {
            self.ms[j] = MachineState {
                up: 1,
                assigned: 0,
                finished: 0,
                product: -1,
            };
            self.mach[j].op = Op::Idle;
            self.times[j] = INF;
            self.mach[j].op_left = 0.0;
            self.fail_rng[j] = Stream::new(seed, rng::machine_stream(j));
            self.times[self.toggles + j] = match line.machines[j].mtbf_s {
                Some(mtbf) => self.fail_rng[j].exponential(mtbf),
                None => INF,
            };
            self.mach[j].task_load = -1;
            self.mach[j].ready_since = 0.0;
            self.mach[j].was_ready = false;
            self.mach[j].time_in = [0.0; 5];
            self.mach[j].status_since = 0.0;
        }
        for b in 0..line.n_buffers() {
            let mut sum = 0;
            for l in 0..n_l {
                let x = line.buffers[b].initial[l];
                self.buf_parts[b * n_l + l] = x;
                self.buf_phys[b * n_l + l] = x;
                sum += x;
            }
            self.buf_free[b] = line.buffers[b].capacity - sum;
            self.buf_parts_total[b] = sum;
        }
        for r in 0..line.n_robots() {
            self.robot_machine[r] = line.robot_start[r] as u32;
            self.robot_task[r] = line.robot_start[r] as u32;
            self.robot_free_at[r] = 0.0;
            self.robot_busy[r] = 0;
            self.times[self.travels + r] = INF;
            self.rstat[r].busy_s = 0.0;
            self.rstat[r].travel_s = 0.0;
        }
        self.acted = 0;
        self.waiting = 0;
        self.idle = bits_below(line.n_robots());
        self.demand.fill(0.0);
        self.produced.fill(0.0);
        // `released` counts parts that entered the line: the initial ones
        // and those taken from the source.
        for l in 0..n_l {
            self.released[l] = line.buffers.iter().map(|b| b.initial[l] as f64).sum();
        }
        self.demand_rng = Stream::new(seed, rng::DEMAND_STREAM);
        match line.demand.process {
            DemandProcess::Poisson => {
                let o = self.orders;
                self.times[o..].fill(INF);
                self.schedule_order();
            }
            DemandProcess::Deterministic => {
                self.times[self.orders] = INF;
                for l in 0..n_l {
                    let rate = line.demand.rate_per_h * line.demand.mix[l];
                    self.times[self.orders + l] = if rate > 0.0 { 3600.0 / rate } else { INF };
                }
            }
        }
        self.d_sc = 0.0;
        self.d_sc_at_epoch = 0.0;
        self.total_reward = 0.0;
        self.decisions = 0;
        self.events = 0;
        self.epochs = 0;
        self.pending.clear();
        self.dirty = bits_below(line.n_machines());
        // The trace opens with every machine's status at t = 0, not with the
        // changes from the placeholder statuses above.
        let mut trace = self.trace.0.take();
        self.refresh();
        if let Some(rec) = trace.as_deref_mut() {
            rec.events.clear();
            rec.status.clear();
            rec.status.extend(self.mach.iter().map(|mc| mc.status));
            for (machine, status) in self.mach.iter().map(|mc| mc.status).enumerate() {
                rec.events.push(TraceEvent {
                    time_s: 0.0,
                    kind: TraceKind::Status { machine, status },
                });
            }
        }
        self.trace.0 = trace;
        self.run_events_dispatch(false);
        self.open_epoch();
    }

    /// Replace every future random draw of the episode (failures, repairs,
    /// orders) with draws from `seed`'s streams: the residual up or down time
    /// of every machine and the time to the next order are drawn afresh.
    /// They are exponential, so memoryless: given the past the new future has
    /// the episode's own distribution, and a lookahead from a clone that
    /// called this does not know the episode's real future. Deterministic
    /// demand has no random future and is left as it is.
    pub fn resample_future(&mut self, seed: u64) {
        self.next_slot = STALE;
        let line = &*self.line;
        let poisson = line.demand.process == DemandProcess::Poisson;
        for j in 0..line.n_machines() {
            self.fail_rng[j] = Stream::new(seed, rng::machine_stream(j));
            let mc = &line.machines[j];
            self.times[self.toggles + j] = if self.ms[j].up == 1 {
                match mc.mtbf_s {
                    Some(mtbf) => self.t + self.fail_rng[j].exponential(mtbf),
                    None => INF,
                }
            } else {
                self.t + self.fail_rng[j].exponential(mc.mttr_s)
            };
        }
        self.demand_rng = Stream::new(seed, rng::DEMAND_STREAM);
        if poisson {
            self.schedule_order();
        }
    }

    /// Make `self` the same episode state as `other` (of the same line),
    /// reusing `self`'s memory: after the first copy between two simulators
    /// of one line this allocates nothing. A lookahead copies the live
    /// simulator into a scratch one this way at every candidate.
    pub fn copy_from(&mut self, other: &Sim) {
        macro_rules! copy {
            ($($f:ident),* $(,)?) => { $( self.$f.clone_from(&other.$f); )* };
        }
        // What only the line decides is copied only from another line's
        // simulator.
        if !Arc::ptr_eq(&self.line, &other.line) {
            copy!(line, orders_end, toggles, travels, orders, feeders, routes, ppl_unit_s);
        }
        copy!(
            seed,
            t,
            done,
            ms,
            mach,
            times,
            fail_rng,
            buf_parts,
            buf_phys,
            buf_free,
            buf_parts_total,
            robot_machine,
            robot_busy,
            robot_task,
            robot_free_at,
            demand,
            produced,
            released,
            demand_rng,
            next_order_type,
            dirty,
            task_bits,
            rstat,
            d_sc,
            d_sc_at_epoch,
            total_reward,
            decisions,
            events,
            pending,
            acted,
            waiting,
            idle,
            epoch_action,
            epochs,
            event_budget,
            out_of_events,
            next_at,
            next_slot,
        );
        // `trace` is not copied: a copy does not record.
    }

    fn schedule_order(&mut self) {
        let mean = 3600.0 / self.line.demand.rate_per_h;
        self.times[self.orders] = self.t + self.demand_rng.exponential(mean);
        self.next_order_type = self.demand_rng.categorical(&self.line.demand.mix);
    }

    // ----- queries -----

    /// The line being simulated.
    pub fn line(&self) -> &Arc<Line> {
        &self.line
    }
    /// The episode's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Simulation time, seconds since the shift began.
    pub fn time_s(&self) -> f64 {
        self.t
    }
    /// Whether the shift has ended.
    pub fn done(&self) -> bool {
        self.done
    }
    /// Robots to decide at this epoch, in robot order (empty when done).
    pub fn pending(&self) -> &[u32] {
        &self.pending
    }
    /// Whether `robot` is pending and has not acted yet in this epoch.
    pub fn awaits(&self, robot: usize) -> bool {
        robot < 64 && self.waiting >> robot & 1 == 1
    }
    /// Bit `r` set for every robot that [`awaits`](Sim::awaits).
    pub(crate) fn waiting_robots(&self) -> u64 {
        self.waiting
    }
    /// The actions applied in this epoch so far, per robot (wait for a robot
    /// that has not acted or is not pending): the epoch's joint assignment
    /// once every pending robot has acted.
    pub fn epoch_actions(&self) -> &[u32] {
        &self.epoch_action
    }
    /// Bit `j` set for every machine with a feasible task for an idle robot
    /// (the machines whose rows of [`action_mask`](Sim::action_mask) may
    /// have a flag set), as of the last event or action. No bit at or
    /// above the number of machines is set.
    pub(crate) fn task_machines(&self) -> u64 {
        debug_assert_eq!(self.dirty, 0);
        self.task_bits
    }
    /// When machine `j` last became ready (docs/model.md §9, fcfs-backlog), seconds.
    pub fn ready_since(&self, j: usize) -> f64 {
        self.mach[j].ready_since
    }
    /// Parts of type `l` in the line (initial parts included): in, not yet out.
    pub fn wip(&self, l: usize) -> f64 {
        self.released[l] - self.produced[l]
    }
    /// Per type: the demand so far, the parts produced, and the parts
    /// released into the line (initial parts included): `wip(l)` is
    /// `released[l] - produced[l]`.
    pub(crate) fn type_counts(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.demand, &self.produced, &self.released)
    }
    /// Cumulative PPL (Eq. 7) so far.
    pub fn ppl(&self) -> f64 {
        self.d_sc_now() / self.ppl_unit_s
    }

    /// `D_sc` so far: time the bottleneck stood still while it could work.
    fn d_sc_now(&self) -> f64 {
        let sc = self.line.bottleneck;
        if self.mach[sc].status == MachineStatus::Busy {
            self.d_sc
        } else {
            self.d_sc + (self.t - self.mach[sc].status_since)
        }
    }

    /// Seconds machine `j` has spent in each [`MachineStatus`] so far.
    pub fn time_in_status(&self, j: usize) -> [f64; 5] {
        let mut t = self.mach[j].time_in;
        t[self.mach[j].status as usize] += self.t - self.mach[j].status_since;
        t
    }

    /// Seconds robot `r` has spent on tasks, and travelling, so far.
    pub fn robot_times(&self, r: usize) -> (f64, f64) {
        let mut busy = self.rstat[r].busy_s;
        let mut travel = self.rstat[r].travel_s;
        if self.robot_busy[r] == 1 {
            busy += self.t - self.rstat[r].busy_since;
            if self.times[self.travels + r] < INF {
                travel += self.t - self.rstat[r].travel_since;
            }
        }
        (busy, travel)
    }
    /// How machine `j` spends the current moment.
    pub fn machine_status(&self, j: usize) -> MachineStatus {
        self.mach[j].status
    }
    /// The current decision epoch, counted from 0 over the episode (the
    /// `epoch` of a trace's decisions).
    pub fn epoch(&self) -> u64 {
        self.epochs.saturating_sub(1)
    }
    /// Decisions asked so far in this episode (one per robot per epoch).
    pub fn decisions(&self) -> u64 {
        self.decisions
    }
    /// Sum of the rewards returned by [`advance`](Sim::advance) so far.
    pub fn total_reward(&self) -> f64 {
        self.total_reward
    }

    /// Record the event trace ([`trace`]) from now on (`true`), or stop
    /// recording and drop it (`false`). Every [`reset`](Sim::reset) clears
    /// the trace and opens it with the machines' statuses, so turn it on
    /// before a reset to record a whole episode. Recording does not change
    /// the episode; off, it costs one branch per `advance` and per decision,
    /// and nothing in `act` or `advance` allocates.
    pub fn record_trace(&mut self, on: bool) {
        match (on, self.trace.0.is_some()) {
            (true, false) => self.trace.0 = Some(Box::default()),
            (false, true) => self.trace.0 = None,
            _ => {}
        }
    }
    /// Whether the trace is being recorded.
    pub fn records_trace(&self) -> bool {
        self.trace.0.is_some()
    }
    /// The events of the episode so far, in order (empty when not recording).
    pub fn trace(&self) -> &[TraceEvent] {
        self.trace
            .0
            .as_deref()
            .map_or(&[], |rec| rec.events.as_slice())
    }

    /// Record `kind` at the current time in the recording copy (`T`) of the
    /// event code; nothing at all in the other (the recording itself is out
    /// of line, off the hot path).
    #[inline(always)]
    fn note<const T: bool>(&mut self, kind: impl FnOnce(&Sim) -> TraceKind) {
        if T {
            let kind = kind(self);
            self.record(kind);
        }
    }

    #[cold]
    #[inline(never)]
    fn record(&mut self, kind: TraceKind) {
        if let Some(rec) = self.trace.0.as_deref_mut() {
            rec.events.push(TraceEvent {
                time_s: self.t,
                kind,
            });
        }
    }

    #[cold]
    #[inline(never)]
    fn record_decision(&mut self, robot: usize, a: Action) {
        let (machine, load) = match a {
            Action::Wait => (None, None),
            Action::Task { machine, load } => (Some(machine), load),
        };
        self.record(TraceKind::Decision {
            epoch: self.epoch(),
            robot,
            action: a.encode(&self.line),
            machine,
            load,
        });
    }

    /// [`refresh`](Sim::refresh), then (recording) record the statuses that
    /// changed, compared with the last ones recorded, so that `refresh`
    /// itself has no trace code.
    #[inline(always)]
    fn refresh_noted<const T: bool>(&mut self) {
        self.refresh();
        if T {
            self.record_statuses();
        }
    }

    #[cold]
    #[inline(never)]
    fn record_statuses(&mut self) {
        let t = self.t;
        if let Some(rec) = self.trace.0.as_deref_mut() {
            rec.status.resize(self.mach.len(), MachineStatus::Starved);
            let now = self.mach.iter().map(|mc| mc.status);
            for (machine, (now, last)) in now.zip(&mut rec.status).enumerate() {
                if now != *last {
                    *last = now;
                    rec.events.push(TraceEvent {
                        time_s: t,
                        kind: TraceKind::Status {
                            machine,
                            status: now,
                        },
                    });
                }
            }
        }
    }

    /// Record the start of `op` on machine `j`.
    #[cold]
    #[inline(never)]
    fn record_start(&mut self, j: usize, op: Op) {
        let (robot, product) = (
            self.mach[j].task_robot as usize,
            self.ms[j].product as usize,
        );
        self.record(match op {
            Op::Unloading => TraceKind::UnloadStart {
                machine: j,
                robot,
                product,
            },
            Op::Loading => TraceKind::LoadStart {
                machine: j,
                robot,
                product,
            },
            _ => TraceKind::ProcessingStart {
                machine: j,
                product,
            },
        });
    }

    /// The plant in the terms a gateway uses; borrowed until the sim changes.
    pub fn plant_state(&self) -> PlantState<'_> {
        PlantState {
            time_s: self.t,
            machines: &self.ms,
            buffer_parts: &self.buf_parts,
            buffer_free: &self.buf_free,
            robot_machine: &self.robot_machine,
            robot_busy: &self.robot_busy,
            robot_dest: &self.robot_task,
            robot_free_at: &self.robot_free_at,
            demand: &self.demand,
            produced: &self.produced,
        }
    }

    /// Physical parts in buffer `b` (claimed ones included), per type.
    pub fn buffer_contents(&self, b: usize) -> &[u32] {
        let n_l = self.line.n_products();
        &self.buf_phys[b * n_l..(b + 1) * n_l]
    }

    /// Write `robot`'s observation in `layout` into `out`.
    pub fn observe(&self, robot: usize, layout: ObsLayout, out: &mut [f32]) {
        env::observe(&self.line, &self.plant_state(), robot, layout, out)
    }
    /// Write the global state (Eq. 4) into `out`.
    pub fn global_state(&self, out: &mut [f32]) {
        env::global_state(&self.line, &self.plant_state(), out)
    }
    /// Write the demand input of the modified critic into `out`.
    pub fn demand_input(&self, out: &mut [f32]) {
        env::demand_input(&self.line, &self.plant_state(), out)
    }
    /// Write `robot`'s action mask into `out` (length `A`). A robot that is
    /// not pending, or has acted in this epoch, may only wait.
    pub fn action_mask(&self, robot: usize, out: &mut [bool]) {
        let line = &*self.line;
        out.fill(false);
        out[line.n_actions() - 1] = true;
        if !self.awaits(robot) {
            return;
        }
        // Only machines with a feasible task have a non-empty row (the
        // statuses are fresh: every act and epoch ends with a refresh).
        // Such a machine is ready and, holding a finished part, can unload
        // it (its status is waiting, not blocked): its row is what
        // `env::machine_mask_row` writes, each type it can load (routed
        // through it, an unclaimed part upstream) and unload only when it
        // holds a finished part.
        debug_assert_eq!(self.dirty, 0);
        let lp1 = line.n_products() + 1;
        let mut bits = self.task_bits;
        while bits != 0 {
            let j = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            self.write_task_row(j, &mut out[j * lp1..(j + 1) * lp1]);
        }
    }

    /// Write machine `j`'s row of the mask of a robot that awaits into
    /// `row` (length `L + 1`), for a machine with a task
    /// ([`task_machines`](Sim::task_machines)): each type it can load
    /// (routed through it, an unclaimed part upstream), and the unload when
    /// it holds a finished part. The row has a flag set: a machine with a
    /// task holds a finished part it can unload, or is the first machine
    /// (every route starts there), or has an unclaimed part upstream (a
    /// buffer holds only parts routed through the machine after it; the
    /// line's validation checks both).
    fn write_task_row(&self, j: usize, row: &mut [bool]) {
        let n_l = self.line.n_products();
        let (loads, unload) = row.split_at_mut(n_l);
        let routes = &self.routes[j * n_l..(j + 1) * n_l];
        if j == 0 {
            loads.copy_from_slice(routes);
        } else {
            let parts = &self.buf_parts[(j - 1) * n_l..j * n_l];
            for ((slot, &routed), &x) in loads.iter_mut().zip(routes).zip(parts) {
                *slot = routed && x > 0;
            }
        }
        unload[0] = self.ms[j].finished == 1;
    }

    /// `action`'s flag in the mask of a robot that awaits
    /// ([`action_mask`](Sim::action_mask)), read off the state for this
    /// one action: the wait always, a task only on a machine with a task
    /// ([`task_machines`](Sim::task_machines)) and as [`task_flag`](Sim::task_flag)
    /// says; `false` for an index out of range.
    pub(crate) fn awaiting_flag(&self, action: usize) -> bool {
        debug_assert_eq!(self.dirty, 0);
        let line = &*self.line;
        let wait = line.n_actions() - 1;
        if action >= wait {
            return action == wait;
        }
        let lp1 = line.n_products() + 1;
        let j = action / lp1;
        self.task_bits >> j & 1 == 1 && self.task_flag(j, action % lp1)
    }

    /// Flag `k` of machine `j`'s row of the mask of a robot that awaits,
    /// for a machine with a task: what [`write_task_row`](Sim::write_task_row)
    /// writes at `k` (type `k` can load: routed through the machine and, past
    /// the first, an unclaimed part upstream; `k = L`: the unload, when it
    /// holds a finished part).
    #[inline]
    pub(crate) fn task_flag(&self, j: usize, k: usize) -> bool {
        let n_l = self.line.n_products();
        if k == n_l {
            self.ms[j].finished == 1
        } else {
            self.routes[j * n_l + k] && (j == 0 || self.buf_parts[(j - 1) * n_l + k] > 0)
        }
    }

    /// What machine `j`'s row of the mask of a robot that awaits is read
    /// from, for a machine with a task ([`task_flag`](Sim::task_flag) reads
    /// one flag of it): per type whether it is routed through the machine
    /// and (past the first machine; empty at the first) the unclaimed parts
    /// in the buffer before it, both of length `L`; and whether it holds a
    /// finished part.
    #[inline(always)]
    pub(crate) fn task_row(&self, j: usize) -> (&[bool], &[u32], bool) {
        let n_l = self.line.n_products();
        let parts = match j {
            0 => &[][..],
            _ => &self.buf_parts[(j - 1) * n_l..j * n_l],
        };
        (
            &self.routes[j * n_l..(j + 1) * n_l],
            parts,
            self.ms[j].finished == 1,
        )
    }

    // ----- acting -----

    /// Apply `action` for `robot` (strict): an infeasible action is an error
    /// and changes nothing.
    pub fn act(&mut self, robot: usize, action: usize) -> Result<()> {
        let n = self.line.n_robots();
        if robot >= n {
            return Err(Error::arg(
                "robot",
                format!("{robot} is not a robot index below {n}"),
            ));
        }
        let a = Action::decode(&self.line, action).ok_or_else(|| {
            Error::arg(
                "action",
                format!(
                    "{action} is not an action index below {}",
                    self.line.n_actions()
                ),
            )
        })?;
        if self.done {
            return Err(Error::Infeasible {
                robot,
                action,
                reason: "the shift has ended".into(),
            });
        }
        if !self.awaits(robot) {
            return Err(Error::Infeasible {
                robot,
                action,
                reason: if robot < 64 && self.acted >> robot & 1 == 1 {
                    "the robot has already acted in this epoch".into()
                } else {
                    "the robot is not waiting for a decision".into()
                },
            });
        }
        if let Some(reason) = env::infeasibility(&self.line, &self.plant_state(), robot, a) {
            return Err(Error::Infeasible {
                robot,
                action,
                reason: reason.into(),
            });
        }
        self.apply_dispatch(robot, a);
        Ok(())
    }

    /// Apply `action` for `robot`, turning an infeasible one into a wait (the
    /// training rule). Returns the action actually applied.
    pub fn act_or_wait(&mut self, robot: usize, action: usize) -> usize {
        // `awaits` is false for a robot out of range.
        let feasible = !self.done
            && self.awaits(robot)
            && Action::decode(&self.line, action).is_some_and(|a| {
                env::infeasibility(&self.line, &self.plant_state(), robot, a).is_none()
            });
        self.act_masked(robot, action, feasible)
    }

    /// As [`act_or_wait`](Sim::act_or_wait), for a caller that has read
    /// the action's flag in the mask of a robot that awaits, for this
    /// state (the mask is the same for every robot that awaits: what
    /// [`action_mask`](Sim::action_mask) writes, or
    /// [`awaiting_flag`](Sim::awaiting_flag) for the one action): `feasible`
    /// is that flag, so the action is not checked again.
    /// [`crate::policy::Epoch`] assigns this way.
    pub(crate) fn act_masked(&mut self, robot: usize, action: usize, feasible: bool) -> usize {
        let wait = self.line.n_actions() - 1;
        if robot >= self.line.n_robots() || self.done || !self.awaits(robot) {
            return wait;
        }
        match Action::decode(&self.line, action) {
            Some(a) if feasible => {
                debug_assert!(
                    env::infeasibility(&self.line, &self.plant_state(), robot, a).is_none()
                );
                self.apply_dispatch(robot, a);
                action
            }
            _ => {
                self.apply_dispatch(robot, Action::Wait);
                wait
            }
        }
    }

    /// Apply `a` for `robot`, an action its caller read as feasible for a
    /// robot that awaits off the state ([`task_row`](Sim::task_row)), with
    /// neither a check (but in debug builds) nor an index to decode.
    pub(crate) fn act_feasible(&mut self, robot: usize, a: Action) {
        debug_assert!(!self.done && self.awaits(robot));
        debug_assert!(env::infeasibility(&self.line, &self.plant_state(), robot, a).is_none());
        self.apply_dispatch(robot, a);
    }

    /// [`apply`](Sim::apply), recording or not: the one branch on the
    /// recorder per decision; below it the code is compiled twice, and the
    /// copy without a trace has no trace code at all.
    #[inline]
    fn apply_dispatch(&mut self, robot: usize, a: Action) {
        if self.trace.0.is_some() {
            self.apply::<true>(robot, a)
        } else {
            self.apply::<false>(robot, a)
        }
    }

    fn apply<const T: bool>(&mut self, robot: usize, a: Action) {
        self.acted |= 1 << robot;
        self.waiting &= !(1 << robot);
        self.decisions += 1;
        self.epoch_action[robot] = a.encode(&self.line) as u32;
        if T {
            self.record_decision(robot, a);
        }
        let (j, load) = match a {
            Action::Wait => return,
            Action::Task { machine, load } => (machine, load),
        };
        // A borrow of the field, not a clone of the `Arc` (an atomic
        // increment and decrement per decision).
        let line = &*self.line;
        let n_l = line.n_products();
        self.ms[j].assigned = 1;
        self.mach[j].task_robot = robot as u32;
        self.mach[j].task_load = load.map_or(-1, |l| l as i32);
        // What a refresh would find: the machine (ready and waiting, as
        // every machine with a task) is no longer ready, and its status
        // stays waiting while the robot travels (`begin_service` sets it
        // busy when the robot is there at once).
        self.mach[j].was_ready = false;
        self.task_bits &= !(1 << j);
        if self.ms[j].finished == 1 {
            if let Dest::Buffer(b) = line.dest(self.ms[j].product as usize, j) {
                self.buf_free[b] -= 1;
                // The other feeders' statuses read only whether the buffer
                // has a free slot (blocked or not).
                if self.buf_free[b] == 0 {
                    self.dirty |= self.feeders[b];
                }
            }
        }
        if let Some(l) = load {
            if j == 0 {
                self.released[l] += 1.0;
            } else {
                self.buf_parts[(j - 1) * n_l + l] -= 1;
                self.buf_parts_total[j - 1] -= 1;
            }
        }
        self.robot_busy[robot] = 1;
        self.idle &= !(1 << robot);
        self.rstat[robot].busy_since = self.t;
        self.robot_task[robot] = j as u32;
        let dist =
            (self.robot_machine[robot] as i64 - j as i64).unsigned_abs() as f64 * line.travel_s;
        let mc = &line.machines[j];
        self.robot_free_at[robot] = self.t
            + dist
            + if self.ms[j].finished == 1 {
                mc.unload_s
            } else {
                0.0
            }
            + if load.is_some() { mc.load_s } else { 0.0 };
        if dist > 0.0 {
            self.note::<T>(|s| TraceKind::TravelStart {
                robot,
                from: s.robot_machine[robot] as usize,
                to: j,
            });
            self.mach[j].op = Op::AwaitRobot;
            self.set_time(self.travels + robot, self.t + dist);
            self.rstat[robot].travel_since = self.t;
        } else {
            self.begin_service::<T>(j);
        }
        self.refresh_noted::<T>();
    }

    // ----- time -----

    /// Run to the next decision epoch or the end of the shift. Robots of this
    /// epoch that have not acted wait. Always lets at least one event happen.
    pub fn advance(&mut self) -> Step {
        if self.done {
            return Step {
                time_s: self.t,
                reward: 0.0,
                done: true,
            };
        }
        self.run_events_dispatch(true);
        let d_sc = self.d_sc_now();
        let d_ppl = (d_sc - self.d_sc_at_epoch) / self.ppl_unit_s;
        self.d_sc_at_epoch = d_sc;
        let reward = env::reward(&self.line, d_ppl, &self.demand, &self.produced);
        self.total_reward += reward;
        self.open_epoch();
        Step {
            time_s: self.t,
            reward,
            done: self.done,
        }
    }

    /// [`advance`](Sim::advance) for a look-ahead that reads only the
    /// state it ends in (the planner's): no epoch's reward is computed. The
    /// episode's total reward and every later epoch's reward become NaN
    /// until a [`reset`](Sim::reset) or [`copy_from`](Sim::copy_from).
    pub(crate) fn advance_lookahead(&mut self) {
        if self.done {
            return;
        }
        self.run_events_dispatch(true);
        self.total_reward = f64::NAN;
        self.d_sc_at_epoch = f64::NAN;
        self.open_epoch();
    }

    /// Let events happen until the state, after every event at the current
    /// time, is a decision epoch, or the shift ends. With `at_least_one`,
    /// the current state does not count (the robots have just been asked).
    fn run_events_dispatch(&mut self, at_least_one: bool) {
        if self.trace.0.is_some() {
            self.run_events::<true>(at_least_one)
        } else {
            self.run_events::<false>(at_least_one)
        }
    }

    fn run_events<const T: bool>(&mut self, at_least_one: bool) {
        let mut progressed = !at_least_one;
        loop {
            let scan = if self.next_slot != STALE {
                // Known since the last epoch (the robots' acts kept it).
                let known = (self.next_at, self.next_slot);
                self.next_slot = STALE;
                known
            } else {
                earliest(&self.times)
            };
            let (t, e) = self.event_of(scan);
            if t > self.t {
                if progressed {
                    // Every event at self.t has happened: is this an epoch?
                    self.refresh_noted::<T>();
                    if self.epoch_ready() {
                        // The next run starts from this scan.
                        (self.next_at, self.next_slot) = scan;
                        return;
                    }
                }
                self.t = t;
            }
            if self.events >= self.event_budget {
                return self.stop_out_of_events();
            }
            self.events += 1;
            self.handle::<T>(e);
            progressed = true;
            if self.done {
                self.refresh_noted::<T>();
                self.note::<T>(|_| TraceKind::End);
                return;
            }
        }
    }

    fn open_epoch(&mut self) {
        self.epochs += 1;
        self.pending.clear();
        self.acted = 0;
        self.waiting = 0;
        self.epoch_action.fill((self.line.n_actions() - 1) as u32);
        if self.done {
            return;
        }
        let mut idle = self.idle;
        while idle != 0 {
            self.pending.push(idle.trailing_zeros());
            idle &= idle - 1;
        }
        self.waiting = self.idle;
    }

    fn epoch_ready(&self) -> bool {
        self.task_bits != 0 && self.idle != 0
    }

    /// The next event, from the scan of the event slots: the least time
    /// `best` and its first slot `k` ([`earliest`]). Simultaneous events
    /// happen in this order: operation ends (by machine), failures and
    /// repairs (by machine), robot arrivals (by robot), orders; the end of
    /// the shift last.
    #[inline(always)]
    fn event_of(&self, (best, k): (f64, usize)) -> (f64, Event) {
        // An event at the horizon still happens before the shift ends.
        if best > self.line.horizon_s {
            return (self.line.horizon_s, Event::Horizon);
        }
        debug_assert!(k < self.times.len(), "the minimum is in the array");
        let e = if k < self.toggles {
            Event::OpEnd(k)
        } else if k < self.travels {
            Event::Toggle(k - self.toggles)
        } else if k < self.orders {
            Event::Arrive(k - self.travels)
        } else {
            Event::Order
        };
        (best, e)
    }

    /// Recompute each machine's status, ready time and whether any task is
    /// feasible, after a change.
    #[inline]
    fn refresh(&mut self) {
        // Most calls find nothing changed since the last one.
        if self.dirty != 0 {
            self.refresh_dirty();
        }
    }

    // Inlined into its two callers (the event loop and `apply`): a call
    // saved and restored six registers on each of about 2.5 refreshes a
    // decision.
    #[inline(always)]
    fn refresh_dirty(&mut self) {
        // The fields read once, into locals: the loop reads each machine's
        // state through one pointer and keeps the flags and D_sc in registers.
        let Sim {
            line,
            t,
            ms,
            mach,
            buf_free,
            buf_parts_total,
            dirty,
            task_bits,
            d_sc,
            ..
        } = self;
        let line = &**line;
        let t = *t;
        // Only machines' bits are ever set.
        debug_assert_eq!(*dirty & !bits_below(ms.len()), 0);
        let mut dirty = std::mem::take(dirty);
        let bottleneck = line.bottleneck;
        let mut bits = *task_bits;
        while dirty != 0 {
            let j = dirty.trailing_zeros() as usize;
            dirty &= dirty - 1;
            let mc = &mut mach[j];
            let (status, ready) = status_of(line, ms[j], mc.op, buf_free, buf_parts_total, j);
            if ready && !mc.was_ready {
                mc.ready_since = t;
            }
            mc.was_ready = ready;
            // A ready machine has a task unless it is blocked or starved.
            if ready && status == MachineStatus::Waiting {
                bits |= 1 << j;
            } else {
                bits &= !(1 << j);
            }
            set_status(mc, status, t, j == bottleneck, d_sc);
        }
        *task_bits = bits;
    }

    /// Machine `j`'s status and whether it is ready, from the state alone.
    fn compute_status(&self, j: usize) -> (MachineStatus, bool) {
        status_of(
            &self.line,
            self.ms[j],
            self.mach[j].op,
            &self.buf_free,
            &self.buf_parts_total,
            j,
        )
    }

    fn handle<const T: bool>(&mut self, e: Event) {
        match e {
            Event::Horizon => {
                self.done = true;
            }
            Event::OpEnd(j) => self.op_end_at::<T>(j),
            Event::Toggle(j) => self.toggle::<T>(j),
            Event::Arrive(r) => {
                self.times[self.travels + r] = INF;
                self.rstat[r].travel_s += self.t - self.rstat[r].travel_since;
                let j = self.robot_task[r] as usize;
                self.robot_machine[r] = j as u32;
                self.note::<T>(|_| TraceKind::Arrival {
                    robot: r,
                    machine: j,
                });
                self.begin_service::<T>(j);
            }
            Event::Order => self.order::<T>(),
        }
    }

    fn order<const T: bool>(&mut self) {
        let product = match self.line.demand.process {
            DemandProcess::Poisson => {
                let l = self.next_order_type;
                self.demand[l] += 1.0;
                self.schedule_order();
                l
            }
            DemandProcess::Deterministic => {
                // The earliest type due now (lowest index on ties).
                let mut l = 0;
                for k in 1..self.orders_end - self.orders {
                    if self.times[self.orders + k] < self.times[self.orders + l] {
                        l = k;
                    }
                }
                self.demand[l] += 1.0;
                let rate = self.line.demand.rate_per_h * self.line.demand.mix[l];
                self.times[self.orders + l] = (self.demand[l] + 1.0) * 3600.0 / rate;
                l
            }
        };
        self.note::<T>(|_| TraceKind::Order { product });
    }

    fn toggle<const T: bool>(&mut self, j: usize) {
        self.dirty |= 1 << j;
        let (mtbf, mttr) = {
            let mc = &self.line.machines[j];
            (mc.mtbf_s.unwrap_or(INF), mc.mttr_s)
        };
        if self.ms[j].up == 1 {
            self.ms[j].up = 0;
            self.note::<T>(|_| TraceKind::Failure { machine: j });
            if self.mach[j].op.timed() {
                self.mach[j].op_left = self.times[j] - self.t;
                self.times[j] = INF;
            }
            self.times[self.toggles + j] = self.t + self.fail_rng[j].exponential(mttr);
        } else {
            self.ms[j].up = 1;
            self.note::<T>(|_| TraceKind::Repair { machine: j });
            self.times[self.toggles + j] = self.t + self.fail_rng[j].exponential(mtbf);
            if self.mach[j].op.timed() {
                self.times[j] = self.t + self.mach[j].op_left;
            } else if self.mach[j].op == Op::AwaitRepair {
                self.begin_service::<T>(j);
            }
        }
    }

    /// Write event slot `i`, keeping the known earliest event
    /// ([`Sim::next_slot`]) what a scan would give: a time before it (or
    /// equal, in a lower slot) is the new earliest; a later time in its slot
    /// makes it unknown.
    #[inline(always)]
    fn set_time(&mut self, i: usize, v: f64) {
        self.times[i] = v;
        if self.next_slot != STALE {
            if v < self.next_at || (v == self.next_at && i < self.next_slot) {
                (self.next_at, self.next_slot) = (v, i);
            } else if i == self.next_slot {
                self.next_slot = STALE;
            }
        }
    }

    #[inline]
    fn start_op<const T: bool>(&mut self, j: usize, op: Op, duration: f64) {
        if T {
            self.record_start(j, op);
        }
        self.mach[j].op = op;
        if self.ms[j].up == 1 {
            self.set_time(j, self.t + duration);
        } else {
            self.mach[j].op_left = duration;
            self.set_time(j, INF);
        }
    }

    /// The robot is at machine `j`: unload if needed, else load. The
    /// machine's status is set here, as a refresh would set it: a machine
    /// that is up becomes busy until its operation's end, later than now
    /// (else it is marked for the refresh), a down one stays down; neither
    /// is ready (assigned) before or after, so its task bit stays clear.
    fn begin_service<const T: bool>(&mut self, j: usize) {
        if self.ms[j].up == 0 {
            self.mach[j].op = Op::AwaitRepair;
            return;
        }
        if self.ms[j].finished == 1 {
            let d = self.line.machines[j].unload_s;
            self.start_op::<T>(j, Op::Unloading, d);
        } else {
            self.start_load::<T>(j);
        }
        if self.times[j] > self.t {
            let is_bottleneck = j == self.line.bottleneck;
            set_status(
                &mut self.mach[j],
                MachineStatus::Busy,
                self.t,
                is_bottleneck,
                &mut self.d_sc,
            );
        } else {
            // An operation too short to move the clock (`t + unload_s ==
            // t`) ends at this same instant, and the machine may be back in
            // the status it had:
            // a refresh at the instant's end records that as no change,
            // where setting it busy now would split the time in it in two
            // sums (which can round otherwise).
            self.dirty |= 1 << j;
        }
    }

    fn start_load<const T: bool>(&mut self, j: usize) {
        let l = self.mach[j].task_load;
        debug_assert!(l >= 0);
        let n_l = self.line.n_products();
        if j > 0 {
            self.buf_phys[(j - 1) * n_l + l as usize] -= 1;
            // The part leaves the buffer: its slot frees up.
            self.buf_free[j - 1] += 1;
            if self.buf_free[j - 1] == 1 {
                self.dirty |= self.feeders[j - 1];
            }
        }
        self.ms[j].product = l;
        self.ms[j].finished = 0;
        let d = self.line.machines[j].load_s;
        self.start_op::<T>(j, Op::Loading, d);
    }

    fn finish_task<const T: bool>(&mut self, j: usize) {
        let r = self.mach[j].task_robot as usize;
        self.note::<T>(|_| TraceKind::TaskEnd {
            robot: r,
            machine: j,
        });
        self.robot_busy[r] = 0;
        self.idle |= 1 << r;
        self.rstat[r].busy_s += self.t - self.rstat[r].busy_since;
        self.ms[j].assigned = 0;
        self.mach[j].task_load = -1;
    }

    fn op_end_at<const T: bool>(&mut self, j: usize) {
        self.times[j] = INF;
        // Marked for a refresh where its status or readiness may change: a
        // load's end starts the processing at once, and an unload's end the
        // task's load, on a machine that is up (a down machine's operation
        // has no end time), busy and not ready before and after.
        let next_op_at_once = match self.mach[j].op {
            Op::Loading => true,
            Op::Unloading => self.mach[j].task_load >= 0,
            _ => false,
        };
        if !next_op_at_once {
            self.dirty |= 1 << j;
        }
        match self.mach[j].op {
            Op::Processing => {
                self.note::<T>(|s| TraceKind::ProcessingEnd {
                    machine: j,
                    product: s.ms[j].product as usize,
                });
                self.ms[j].finished = 1;
                self.mach[j].op = Op::Idle;
            }
            Op::Unloading => {
                let l = self.ms[j].product as usize;
                self.note::<T>(|s| TraceKind::UnloadEnd {
                    machine: j,
                    robot: s.mach[j].task_robot as usize,
                    product: l,
                });
                match self.line.dest(l, j) {
                    Dest::Buffer(b) => {
                        self.note::<T>(|_| TraceKind::IntoBuffer {
                            buffer: b,
                            product: l,
                            from: j,
                        });
                        let n_l = self.line.n_products();
                        self.buf_phys[b * n_l + l] += 1;
                        self.buf_parts[b * n_l + l] += 1;
                        self.buf_parts_total[b] += 1;
                        // Machine b + 1 is no longer starved (its status
                        // reads only whether the buffer has a part).
                        if self.buf_parts_total[b] == 1 {
                            self.dirty |= 1 << (b + 1);
                        }
                    }
                    Dest::Sink => {
                        self.produced[l] += 1.0;
                        self.note::<T>(|_| TraceKind::Produced {
                            product: l,
                            machine: j,
                        });
                    }
                }
                self.ms[j].product = -1;
                self.ms[j].finished = 0;
                self.mach[j].op = Op::Idle;
                if self.mach[j].task_load >= 0 {
                    self.start_load::<T>(j);
                } else {
                    self.finish_task::<T>(j);
                }
            }
            Op::Loading => {
                let l = self.ms[j].product as usize;
                self.note::<T>(|s| TraceKind::LoadEnd {
                    machine: j,
                    robot: s.mach[j].task_robot as usize,
                    product: l,
                });
                let d = self.line.machines[j].processing_s[l];
                self.finish_task::<T>(j);
                self.start_op::<T>(j, Op::Processing, d);
            }
            Op::Idle | Op::AwaitRobot | Op::AwaitRepair => {}
        }
    }

    /// Check the simulator's invariants; `Err` names the first one broken.
    /// Used by the property tests; cheap enough to call after every step.
    pub fn check_invariants(&self) -> std::result::Result<(), String> {
        let line = &self.line;
        // Event times are the clock plus a duration or a draw, never NaN
        // nor below zero.
        if let Some(k) = self.times.iter().position(|t| t.is_nan() || *t < 0.0) {
            return Err(format!("event slot {k} holds {:?}", self.times[k]));
        }
        if self.next_slot != STALE {
            let (best, k) = earliest(&self.times);
            if (self.next_at.to_bits(), self.next_slot) != (best.to_bits(), k) {
                return Err(format!(
                    "the known earliest event ({}, slot {}) is not the scan's ({best}, slot {k})",
                    self.next_at, self.next_slot
                ));
            }
        }
        for r in 0..line.n_robots() {
            let want = self.acted >> r & 1 == 0 && self.pending.contains(&(r as u32));
            if self.awaits(r) != want {
                return Err(format!(
                    "robot {r}: waiting {} but pending-and-not-acted is {want}",
                    self.awaits(r)
                ));
            }
            if (self.idle >> r & 1 == 1) != (self.robot_busy[r] == 0) {
                return Err(format!(
                    "robot {r}: idle bit {} but busy flag {}",
                    self.idle >> r & 1,
                    self.robot_busy[r]
                ));
            }
        }
        if self.dirty == 0 {
            for j in 0..line.n_machines() {
                let (status, ready) = self.compute_status(j);
                if status != self.mach[j].status || ready != self.mach[j].was_ready {
                    return Err(format!(
                        "machine {j}: status {:?} (ready {}) is stale, the state says {status:?} (ready {ready})",
                        self.mach[j].status, self.mach[j].was_ready
                    ));
                }
                let task = ready && status == MachineStatus::Waiting;
                if task != (self.task_bits >> j & 1 == 1) {
                    return Err(format!("machine {j}: task flag stale"));
                }
            }
        }
        let (m, n_l) = (line.n_machines(), line.n_products());
        for b in 0..line.n_buffers() {
            let phys: u32 = self.buf_phys[b * n_l..(b + 1) * n_l].iter().sum();
            let claimed_out: u32 = (0..n_l)
                .map(|l| self.buf_phys[b * n_l + l] - self.buf_parts[b * n_l + l])
                .sum();
            let _ = claimed_out;
            // Incoming claims: machines assigned with a finished part headed to b.
            let incoming = (0..m)
                .filter(|&j| {
                    self.ms[j].assigned == 1
                        && self.ms[j].finished == 1
                        && line.dest(self.ms[j].product as usize, j) == Dest::Buffer(b)
                })
                .count() as u32;
            if phys + incoming + self.buf_free[b] != line.buffers[b].capacity {
                return Err(format!(
                    "buffer {b}: {phys} parts + {incoming} incoming + {} free != capacity {}",
                    self.buf_free[b], line.buffers[b].capacity
                ));
            }
            let total: u32 = self.buf_parts[b * n_l..(b + 1) * n_l].iter().sum();
            if total != self.buf_parts_total[b] {
                return Err(format!(
                    "buffer {b}: unclaimed total {} != sum {total}",
                    self.buf_parts_total[b]
                ));
            }
            for l in 0..n_l {
                if self.buf_parts[b * n_l + l] > self.buf_phys[b * n_l + l] {
                    return Err(format!(
                        "buffer {b} type {l}: more unclaimed than physical parts"
                    ));
                }
                if self.buf_phys[b * n_l + l] > 0 && !line.routed(l, b + 1) {
                    return Err(format!(
                        "buffer {b} holds type {l}, not routed to machine {}",
                        b + 1
                    ));
                }
            }
        }
        for j in 0..m {
            if self.ms[j].up == 0 && self.times[j] < INF {
                return Err(format!("machine {j} is down but its operation is running"));
            }
            let robots_here = (0..line.n_robots())
                .filter(|&r| self.robot_busy[r] == 1 && self.robot_task[r] as usize == j)
                .count();
            if robots_here != self.ms[j].assigned as usize {
                return Err(format!(
                    "machine {j}: {robots_here} robots on it, assigned = {}",
                    self.ms[j].assigned
                ));
            }
            if self.ms[j].product >= 0 && !line.routed(self.ms[j].product as usize, j) {
                return Err(format!(
                    "machine {j} holds type {}, not routed through it",
                    self.ms[j].product
                ));
            }
        }
        // Conservation: entered (initial + released) = produced + in buffers + on machines
        // (claimed parts still count where they physically are).
        for l in 0..n_l {
            let in_bufs: u32 = (0..line.n_buffers())
                .map(|b| self.buf_phys[b * n_l + l])
                .sum();
            let on_machines = self.ms.iter().filter(|s| s.product == l as i32).count();
            // A part claimed from the source but not yet loaded is in neither.
            let from_source_pending = (self.ms[0].assigned == 1
                && self.mach[0].task_load == l as i32
                && matches!(
                    self.mach[0].op,
                    Op::AwaitRobot | Op::AwaitRepair | Op::Unloading
                )) as usize;
            let lhs = self.released[l];
            let rhs =
                self.produced[l] + in_bufs as f64 + on_machines as f64 + from_source_pending as f64;
            if lhs != rhs {
                return Err(format!(
                    "type {l}: {lhs} entered the line != {rhs} produced + in the line"
                ));
            }
        }
        Ok(())
    }
}

/// The earliest of `times` (whole [`LANES`]) and its first slot (ties go
/// to the lower slot; NaN is never the earliest; `times.len()` when no
/// slot equals it: an empty array, or NaN everywhere). `LANES` independent minima over whole
/// lanes, so that the scan is not one chain of dependent compares and
/// compiles to vector minima, then the first lane that holds it.
#[inline(always)]
fn earliest_in(times: &[f64]) -> (f64, usize) {
    let mut lanes = [INF; LANES];
    for c in times.chunks_exact(LANES) {
        for k in 0..LANES {
            lanes[k] = if c[k] < lanes[k] { c[k] } else { lanes[k] };
        }
    }
    let best = lanes.iter().fold(INF, |a, &b| if b < a { b } else { a });
    for (i, c) in times.chunks_exact(LANES).enumerate() {
        let hits = (0..LANES).fold(0u32, |m, k| m | ((c[k] == best) as u32) << k);
        if hits != 0 {
            return (best, i * LANES + hits.trailing_zeros() as usize);
        }
    }
    (best, times.len())
}

/// [`earliest_in`] on AVX2: the same slot always, and the same least time
/// but for the sign of a zero (the lanes' minima are compared in another
/// order, and `-0.0 < 0.0` is false both ways), which nothing reads: the
/// time is only compared, and becomes the clock only when it is later than
/// the clock, which is never negative. The least of the lanes is taken in
/// two steps, not four in a row, and the first slot that holds it from one
/// bit mask over every chunk (up to 16; longer arrays take `earliest_in`),
/// without a branch per chunk that would go whichever way the simulation
/// went: on session 20's Zen 5, 3.7% more fcfs-backlog decisions a second
/// than `earliest_in` compiled for AVX2, for 2% more instructions.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn earliest_avx2(times: &[f64]) -> (f64, usize) {
    use std::arch::x86_64::*;
    let chunks = times.len() / LANES;
    if chunks == 0 || chunks > 16 {
        return earliest_in(times);
    }
    let p = times.as_ptr();
    // SAFETY: every load reads one whole chunk of `times`.
    unsafe {
        // `min(c, m)` is `c < m ? c : m`, per lane as in `earliest_in`.
        let mut m = _mm256_set1_pd(INF);
        for i in 0..chunks {
            m = _mm256_min_pd(_mm256_loadu_pd(p.add(i * LANES)), m);
        }
        // The least of the four lanes into every lane, in two steps.
        let m = _mm256_min_pd(m, _mm256_permute2f128_pd::<1>(m, m));
        let m = _mm256_min_pd(m, _mm256_permute_pd::<0b0101>(m));
        let mut hits = 0u64;
        for i in 0..chunks {
            let eq = _mm256_cmp_pd::<_CMP_EQ_OQ>(_mm256_loadu_pd(p.add(i * LANES)), m);
            hits |= (_mm256_movemask_pd(eq) as u64) << (i * LANES);
        }
        let k = if hits == 0 {
            times.len()
        } else {
            hits.trailing_zeros() as usize
        };
        (_mm256_cvtsd_f64(m), k)
    }
}

/// [`earliest_in`] on the widest vectors this CPU has (checked once, then
/// a load of the cached answer).
#[inline(always)]
fn earliest(times: &[f64]) -> (f64, usize) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, the only feature `earliest_avx2` needs.
        return unsafe { earliest_avx2(times) };
    }
    earliest_in(times)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::path::Path;

    /// The earliest event's scan gives what a plain scan gives (the least
    /// time, bit for bit, at its first slot) with the vector code of every
    /// width this CPU runs, on arrays with ties, zeros, `INF` padding, NaN
    /// and the minimum anywhere, of up to 25 chunks (past the 16 the AVX2
    /// code takes itself).
    #[test]
    fn the_earliest_slot_is_the_first_least_time() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for len in (0..=100).step_by(LANES) {
            for trial in 0..200 {
                let mut times: Vec<f64> = (0..len)
                    .map(|_| match rng.random_range(0..7) {
                        0 => INF,
                        1 => 0.0,
                        2 => 7.5,
                        // Never an event time, but never the earliest either.
                        3 if trial % 2 == 0 => f64::NAN,
                        _ => rng.random_range(0.0..100.0),
                    })
                    .collect();
                if len > 0 && trial % 3 == 0 {
                    let k = rng.random_range(0..len);
                    times[k] = -1.0 + trial as f64 * 1e-3;
                }
                let best = times.iter().copied().fold(INF, f64::min);
                let want = (best, times.iter().position(|&t| t == best).unwrap_or(len));
                let at = format!("{times:?}");
                let got = earliest_in(&times);
                assert_eq!((got.0.to_bits(), got.1), (want.0.to_bits(), want.1), "{at}");
                let got = earliest(&times);
                assert_eq!((got.0.to_bits(), got.1), (want.0.to_bits(), want.1), "{at}");
            }
        }
    }

    /// The mask from the task flags, and each action's flag read off the
    /// state, are the full check's (`env::action_mask` on the plant state),
    /// for every pending robot
    /// at every epoch of whole shifts on every example line, with the
    /// invariants checked after every action, on copies and resampled
    /// futures too.
    #[test]
    fn the_mask_from_the_task_flags_is_the_full_check() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/lines");
        let mut files: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
            .collect();
        files.sort();
        assert!(files.len() >= 3);
        let check = |sim: &mut Sim, at: &str| {
            sim.check_invariants()
                .unwrap_or_else(|e| panic!("{at}: {e}"));
        };
        for (i, file) in files.iter().enumerate() {
            let mut line = crate::config::load_line(Path::new(file)).unwrap();
            line.horizon_s = line.horizon_s.min(4.0 * 3600.0);
            let line = Arc::new(line);
            let mut sim = Sim::new(line.clone(), 11 + i as u64);
            let mut copy = Sim::new(line.clone(), 0);
            let mut mask = vec![false; line.n_actions()];
            let mut want = vec![false; line.n_actions()];
            let mut step = 0u64;
            while !sim.done() {
                check(&mut sim, &format!("{file:?} step {step}"));
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    sim.action_mask(r, &mut mask);
                    // The mask from the task flags is the full check's.
                    env::action_mask(&line, &sim.plant_state(), r, &mut want);
                    assert_eq!(mask, want, "{file:?} step {step} robot {r}");
                    // And so is each action's flag read off the state (one
                    // index past the end included).
                    let flags: Vec<bool> = (0..=mask.len()).map(|a| sim.awaiting_flag(a)).collect();
                    assert_eq!(
                        flags[..mask.len()],
                        want[..],
                        "{file:?} step {step} robot {r}"
                    );
                    assert!(!flags[mask.len()], "{file:?} step {step}: past the end");
                    // Rotate through the feasible actions (waits included).
                    let ok: Vec<usize> = (0..mask.len()).filter(|&a| mask[a]).collect();
                    sim.act(r, ok[(step as usize + k) % ok.len()]).unwrap();
                    check(&mut sim, &format!("{file:?} step {step} robot {r}"));
                }
                if step % 50 == 7 {
                    copy.copy_from(&sim);
                    check(&mut copy, &format!("{file:?} step {step} copy"));
                    copy.resample_future(step);
                    check(&mut copy, &format!("{file:?} step {step} resampled"));
                    copy.advance();
                    check(
                        &mut copy,
                        &format!("{file:?} step {step} resampled, advanced"),
                    );
                }
                sim.advance();
                step += 1;
            }
            assert!(step > 100, "{file:?}: only {step} epochs");
        }
    }

    /// The bundled case-study line.
    fn case_study() -> Line {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        );
        crate::config::load_line(Path::new(path)).unwrap()
    }

    /// The invariants refuse an event time that is NaN or below zero (a
    /// draw of zero may give `-0.0`, which they take).
    #[test]
    fn an_event_time_is_never_nan_or_negative() {
        let sim = Sim::new(Arc::new(case_study()), 1);
        sim.check_invariants().unwrap();
        for bad in [f64::NAN, -1.0, -f64::MIN_POSITIVE] {
            let mut s = sim.clone();
            let k = s.times.len() - 1;
            s.times[k] = bad;
            let e = s.check_invariants().unwrap_err();
            assert!(e.contains(&format!("event slot {k}")), "{e}");
        }
        let mut s = sim.clone();
        let k = s.times.len() - 1;
        s.times[k] = -0.0;
        s.next_slot = STALE;
        s.check_invariants().unwrap();
    }

    /// A machine's status is recorded as changed only when a refresh finds
    /// it changed, however many times it changed within the instant: each
    /// machine's `status_since` is the time of its last status event in
    /// the trace (which the refresh writes), on a line whose first machine
    /// unloads in a time too short to move the clock (an unload-only task
    /// there leaves it waiting, as it was when the robot arrived, within
    /// the instant), every task tried in turn.
    #[test]
    fn a_status_changes_only_where_a_refresh_sees_it_changed() {
        let line = crate::config::parse_line(
            "name: instant-unload\nhorizon_h: 4\ntravel_s: 5\n\
             robots: {count: 2, start: [S2, S3]}\n\
             machines:\n\
             - {name: S1, processing_s: 50, load_s: 10, unload_s: 1e-300, mtbf_min: 30, mttr_min: 3}\n\
             - {name: S2, processing_s: 40, load_s: 10, unload_s: 1e-300}\n\
             - {name: S3, processing_s: 45, load_s: 10, unload_s: 5}\n\
             buffers: [{capacity: 3}, {capacity: 3}]\n\
             products: [{name: P1, route: [S1, S2, S3]}, {name: P2, route: [S1, S3]}]\n\
             demand: {process: poisson, rate_per_h: 60, mix: [0.5, 0.5]}\n",
            "test",
        )
        .unwrap();
        let line = Arc::new(line);
        let n_l = line.n_products();
        let mut mask = vec![false; line.n_actions()];
        let mut unload_only = 0;
        for seed in 0..4 {
            let mut sim = Sim::new(line.clone(), seed);
            sim.record_trace(true);
            let mut step = 0;
            while !sim.done() {
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    sim.action_mask(r, &mut mask);
                    // S1's unload alone when it can, else the tasks in turn.
                    let a = if mask[n_l] {
                        unload_only += 1;
                        n_l
                    } else {
                        let ok: Vec<usize> = (0..mask.len()).filter(|&a| mask[a]).collect();
                        ok[(step + k) % ok.len()]
                    };
                    sim.act(r, a).unwrap();
                }
                sim.advance();
                step += 1;
                for j in 0..line.n_machines() {
                    let last = sim
                        .trace()
                        .iter()
                        .rev()
                        .find_map(|e| match e.kind {
                            TraceKind::Status { machine, .. } if machine == j => Some(e.time_s),
                            _ => None,
                        })
                        .unwrap_or(0.0);
                    let since = sim.mach[j].status_since;
                    assert_eq!(
                        since.to_bits(),
                        last.to_bits(),
                        "seed {seed} step {step} machine {j}"
                    );
                }
            }
        }
        assert!(unload_only > 20, "only {unload_only} unload-only tasks");
    }

    /// A look-ahead's advance reaches the states `advance` reaches, with no
    /// reward: at every epoch of a shift the plant state, the time and the
    /// epoch match; the rewards are NaN until a copy puts them back.
    #[test]
    fn a_lookahead_advance_is_advance_without_the_reward() {
        let mut line = case_study();
        line.horizon_s = 2.0 * 3600.0;
        let line = Arc::new(line);
        let mut sim = Sim::new(line.clone(), 5);
        let mut look = sim.clone();
        let mut mask = vec![false; line.n_actions()];
        let mut epochs = 0;
        while !sim.done() {
            // Both take the same feasible actions, waits included.
            for k in 0..sim.pending().len() {
                let r = sim.pending()[k] as usize;
                sim.action_mask(r, &mut mask);
                let ok: Vec<usize> = (0..mask.len()).filter(|&a| mask[a]).collect();
                let a = ok[(epochs + k) % ok.len()];
                sim.act(r, a).unwrap();
                look.act(r, a).unwrap();
            }
            sim.advance();
            look.advance_lookahead();
            epochs += 1;
            let at = format!("epoch {epochs}");
            assert_eq!(
                format!("{:?}", look.plant_state()),
                format!("{:?}", sim.plant_state()),
                "{at}"
            );
            assert_eq!(look.time_s().to_bits(), sim.time_s().to_bits(), "{at}");
            assert_eq!((look.pending(), look.done()), (sim.pending(), sim.done()));
            assert!(look.total_reward().is_nan(), "{at}");
            look.check_invariants().unwrap();
        }
        assert!(epochs > 100, "only {epochs} epochs");
        let (want, mut got) = (sim.metrics_without_bound(), look.metrics_without_bound());
        assert!(got.reward.is_nan());
        got.reward = want.reward;
        // Compared as text: the bound is NaN in both (not computed).
        assert_eq!(format!("{got:?}"), format!("{want:?}"));
        look.copy_from(&sim);
        assert_eq!(look.total_reward().to_bits(), sim.total_reward().to_bits());
    }

    /// A copy into a simulator of another line is that simulator's clone,
    /// with the line's own constants (which a copy within one line skips).
    #[test]
    fn a_copy_from_another_line_runs_as_a_clone() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/lines/");
        let load =
            |f: &str| Arc::new(crate::config::load_line(Path::new(&(dir.to_owned() + f))).unwrap());
        let (a, b) = (
            load("paper-case-study.yaml"),
            load("ten-machines-six-robots.yaml"),
        );
        let wait_all = |sim: &mut Sim| {
            while !sim.done() {
                sim.advance();
            }
            sim.metrics()
        };
        for (from, into) in [(&a, &b), (&b, &a)] {
            let src = Sim::new(from.clone(), 3);
            let mut copy = Sim::new(into.clone(), 4);
            copy.copy_from(&src);
            copy.check_invariants().unwrap();
            let mut clone = src.clone();
            assert_eq!(wait_all(&mut copy), wait_all(&mut clone));
        }
    }
}
