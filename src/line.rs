//! The validated, immutable description of a line: machines, buffers, product
//! routes, robots, demand and reward weights, with everything the simulator
//! needs precomputed (route successors, cycle times, the bottleneck).
//!
//! A [`Line`] is made only by [`crate::config`], which checks every field, so
//! the rest of the crate may index it without further checks.

use crate::config::schema::DemandProcess;

/// One machine `S_j`.
#[derive(Debug, Clone, PartialEq)]
pub struct Machine {
    pub name: String,
    /// Processing time per product type, seconds (0 for types not routed here).
    pub processing_s: Vec<f64>,
    pub load_s: f64,
    pub unload_s: f64,
    /// Mean time between failures, seconds; `None` when the machine never fails.
    pub mtbf_s: Option<f64>,
    /// Mean time to repair, seconds (0 when the machine never fails).
    pub mttr_s: f64,
}

impl Machine {
    /// Long-run fraction of time the machine is up, `e = MTBF / (MTBF + MTTR)`.
    pub fn efficiency(&self) -> f64 {
        match self.mtbf_s {
            Some(mtbf) => mtbf / (mtbf + self.mttr_s),
            None => 1.0,
        }
    }
}

/// Buffer `B_b`, standing in front of machine `b + 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Buffer {
    pub capacity: u32,
    /// Parts per product type in the buffer when the shift starts.
    pub initial: Vec<u32>,
}

/// A product type and its route (machine indices, increasing, first to last).
#[derive(Debug, Clone, PartialEq)]
pub struct Product {
    pub name: String,
    pub route: Vec<usize>,
}

/// How orders arrive.
#[derive(Debug, Clone, PartialEq)]
pub struct Demand {
    pub process: DemandProcess,
    /// Total orders per hour over all types.
    pub rate_per_h: f64,
    /// Share of each type, normalised to sum to 1.
    pub mix: Vec<f64>,
}

impl Demand {
    /// Expected orders of type `l` over `seconds`.
    pub fn expected(&self, l: usize, seconds: f64) -> f64 {
        self.rate_per_h * self.mix[l] * seconds / 3600.0
    }
}

/// Weights of the reward, Eq. 6.
#[derive(Debug, Clone, PartialEq)]
pub struct RewardWeights {
    pub ppl: f64,
    pub delay: Vec<f64>,
    pub surfeit: Vec<f64>,
}

/// Where a part goes when it is unloaded from a machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dest {
    /// Into buffer `b`, in front of machine `b + 1`.
    Buffer(usize),
    /// Out of the line: one unit of production.
    Sink,
}

/// A validated line. Build one with [`crate::config::parse_line`] or
/// [`crate::config::load_line`].
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    pub name: String,
    pub horizon_s: f64,
    pub travel_s: f64,
    pub machines: Vec<Machine>,
    pub buffers: Vec<Buffer>,
    pub products: Vec<Product>,
    /// Starting machine of each robot; its length is the number of robots.
    pub robot_start: Vec<usize>,
    pub demand: Demand,
    pub reward: RewardWeights,
    /// The slowest critical machine `S_sc`.
    pub bottleneck: usize,
    /// `next[l * M + j]`: the machine after `j` on route `l`; `SINK` after the
    /// last machine, `OFF_ROUTE` when `j` is not on route `l`.
    next: Vec<u32>,
    /// The raw `training:` section, for the learning code.
    pub training: Option<std::collections::BTreeMap<String, serde_json::Value>>,
}

/// Largest number of machines a line may have (fixed-size scratch space in
/// the hot paths depends on it).
pub const MAX_MACHINES: usize = 64;

const SINK: u32 = u32::MAX;
const OFF_ROUTE: u32 = u32::MAX - 1;

impl Line {
    /// Assemble a line from parts that [`crate::config`] has validated.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        name: String,
        horizon_s: f64,
        travel_s: f64,
        machines: Vec<Machine>,
        buffers: Vec<Buffer>,
        products: Vec<Product>,
        robot_start: Vec<usize>,
        demand: Demand,
        reward: RewardWeights,
        bottleneck: Option<usize>,
        training: Option<std::collections::BTreeMap<String, serde_json::Value>>,
    ) -> Line {
        let m = machines.len();
        let mut next = vec![OFF_ROUTE; products.len() * m];
        for (l, p) in products.iter().enumerate() {
            for (k, &j) in p.route.iter().enumerate() {
                next[l * m + j] = p.route.get(k + 1).map_or(SINK, |&n| n as u32);
            }
        }
        let mut line = Line {
            name,
            horizon_s,
            travel_s,
            machines,
            buffers,
            products,
            robot_start,
            demand,
            reward,
            bottleneck: 0,
            next,
            training,
        };
        line.bottleneck = bottleneck.unwrap_or_else(|| line.derived_bottleneck());
        line
    }

    /// Number of machines `M`.
    pub fn n_machines(&self) -> usize {
        self.machines.len()
    }
    /// Number of buffers, `M - 1`.
    pub fn n_buffers(&self) -> usize {
        self.buffers.len()
    }
    /// Number of product types `L`.
    pub fn n_products(&self) -> usize {
        self.products.len()
    }
    /// Number of robots.
    pub fn n_robots(&self) -> usize {
        self.robot_start.len()
    }
    /// Size of each robot's action space, `M * (L + 1) + 1`.
    pub fn n_actions(&self) -> usize {
        self.n_machines() * (self.n_products() + 1) + 1
    }

    /// Whether machine `j` is on the route of type `l`.
    #[inline]
    pub fn routed(&self, l: usize, j: usize) -> bool {
        self.next[l * self.n_machines() + j] != OFF_ROUTE
    }

    /// Where a part of type `l` goes when unloaded from machine `j`
    /// (`j` must be on its route).
    #[inline]
    pub fn dest(&self, l: usize, j: usize) -> Dest {
        match self.next[l * self.n_machines() + j] {
            SINK | OFF_ROUTE => Dest::Sink,
            n => Dest::Buffer(n as usize - 1),
        }
    }

    /// Cycle time `T_p + T_l + T_u` of machine `j` for type `l`.
    pub fn cycle_time(&self, j: usize, l: usize) -> f64 {
        let mc = &self.machines[j];
        mc.processing_s[l] + mc.load_s + mc.unload_s
    }

    /// Cycle time of machine `j` averaged over the types routed through it,
    /// weighted by the demand mix.
    pub fn mean_cycle_time(&self, j: usize) -> f64 {
        let (mut w, mut ct) = (0.0, 0.0);
        for l in 0..self.n_products() {
            if self.routed(l, j) {
                w += self.demand.mix[l];
                ct += self.demand.mix[l] * self.cycle_time(j, l);
            }
        }
        if w > 0.0 {
            ct / w
        } else {
            // No demand for any type routed here: plain mean.
            let ts: Vec<f64> = (0..self.n_products())
                .filter(|&l| self.routed(l, j))
                .map(|l| self.cycle_time(j, l))
                .collect();
            ts.iter().sum::<f64>() / ts.len().max(1) as f64
        }
    }

    /// Load of machine `j`: `(sum of mix over types routed through j) * CT_j / e_j`.
    pub fn load(&self, j: usize) -> f64 {
        let share: f64 = (0..self.n_products())
            .filter(|&l| self.routed(l, j))
            .map(|l| self.demand.mix[l])
            .sum();
        share * self.mean_cycle_time(j) / self.machines[j].efficiency()
    }

    fn derived_bottleneck(&self) -> usize {
        let mut best = 0;
        for j in 1..self.n_machines() {
            if self.load(j) > self.load(best) {
                best = j;
            }
        }
        best
    }

    /// `CT_sc`, the bottleneck's mean cycle time.
    pub fn ct_sc(&self) -> f64 {
        self.mean_cycle_time(self.bottleneck)
    }

    /// The divisor of Eq. 7: `CT_sc + T_travel`.
    pub fn ppl_unit_s(&self) -> f64 {
        self.ct_sc() + self.travel_s
    }

    /// Index of a machine by name.
    pub fn machine_index(&self, name: &str) -> Option<usize> {
        self.machines.iter().position(|m| m.name == name)
    }

    /// A 64-bit fingerprint of everything that shapes the line's dynamics and
    /// its decision interface (names included, the `training` section not).
    /// Policies record it so that a policy trained on one line is recognised.
    pub fn fingerprint(&self) -> u64 {
        let mut h = Fnv::new();
        h.str(&self.name);
        h.f64(self.horizon_s);
        h.f64(self.travel_s);
        for m in &self.machines {
            h.str(&m.name);
            m.processing_s.iter().for_each(|&t| h.f64(t));
            h.f64(m.load_s);
            h.f64(m.unload_s);
            h.f64(m.mtbf_s.unwrap_or(-1.0));
            h.f64(m.mttr_s);
        }
        for b in &self.buffers {
            h.u64(b.capacity as u64);
            b.initial.iter().for_each(|&n| h.u64(n as u64));
        }
        for p in &self.products {
            h.str(&p.name);
            p.route.iter().for_each(|&j| h.u64(j as u64));
            h.u64(u64::MAX);
        }
        self.robot_start.iter().for_each(|&j| h.u64(j as u64));
        h.u64(self.demand.process as u64);
        h.f64(self.demand.rate_per_h);
        self.demand.mix.iter().for_each(|&x| h.f64(x));
        h.f64(self.reward.ppl);
        self.reward.delay.iter().for_each(|&x| h.f64(x));
        self.reward.surfeit.iter().for_each(|&x| h.f64(x));
        h.u64(self.bottleneck as u64);
        h.0
    }

    /// Parts of type `l` that start the shift in a buffer past machine `j`
    /// (`I_jl` of the bound): they need no time on `j`.
    pub fn initial_past(&self, j: usize, l: usize) -> u32 {
        (j..self.n_buffers())
            .map(|b| self.buffers[b].initial[l])
            .sum()
    }
}

struct Fnv(u64);
impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn str(&mut self, s: &str) {
        self.u64(s.len() as u64);
        self.bytes(s.as_bytes());
    }
}
