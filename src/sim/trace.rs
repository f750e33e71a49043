//! The event trace of an episode: what happened, when, to which machine,
//! robot, buffer and product.
//!
//! Recording is off by default and then costs nothing but one branch per
//! `advance` and per decision: the simulator's event code is compiled twice
//! (a const generic), and the copy it runs without a recorder has no trace
//! code at all. Turn it on with
//! [`Sim::record_trace`](super::Sim::record_trace) before a
//! [`reset`](super::Sim::reset), read it with
//! [`Sim::trace`](super::Sim::trace). Recording never changes the episode:
//! the same seed and decisions give the same state and metrics with or
//! without it. Clones of a simulator (a planner's lookahead copies) do not
//! record.
//!
//! Within one instant the events come in the order the simulator handled
//! them (docs/model.md, "Simultaneous events"); a decision's consequences
//! (travel start, or the service starting at once) follow the decision.

use super::MachineStatus;
use crate::line::Line;
use serde_json::{json, Map, Value};

/// One event of the trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceEvent {
    /// Seconds since the shift began.
    pub time_s: f64,
    pub kind: TraceKind,
}

/// What happened. Indices are 0-based: machines and products in the line's
/// order, robots by number, buffer `b` in front of machine `b + 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TraceKind {
    /// A unit of `product` was ordered (its demand rose by one).
    Order {
        product: usize,
    },
    /// `machine` went down (its operation, if any, is suspended).
    Failure {
        machine: usize,
    },
    /// `machine` was repaired (a suspended operation resumes).
    Repair {
        machine: usize,
    },
    /// `robot` was given `action` (the action index of `docs/policy-format.md`)
    /// at the decision epoch `epoch` (0-based, counted over the episode):
    /// serve `machine` and load `load`, or wait when `machine` is `None`.
    Decision {
        epoch: u64,
        robot: usize,
        action: usize,
        machine: Option<usize>,
        load: Option<usize>,
    },
    /// `robot` left `from` for `to`.
    TravelStart {
        robot: usize,
        from: usize,
        to: usize,
    },
    /// `robot` arrived at `machine` (a down machine: service starts at the repair).
    Arrival {
        robot: usize,
        machine: usize,
    },
    UnloadStart {
        machine: usize,
        robot: usize,
        product: usize,
    },
    UnloadEnd {
        machine: usize,
        robot: usize,
        product: usize,
    },
    LoadStart {
        machine: usize,
        robot: usize,
        product: usize,
    },
    LoadEnd {
        machine: usize,
        robot: usize,
        product: usize,
    },
    ProcessingStart {
        machine: usize,
        product: usize,
    },
    ProcessingEnd {
        machine: usize,
        product: usize,
    },
    /// An unloaded part of `product` from `from` entered `buffer`.
    IntoBuffer {
        buffer: usize,
        product: usize,
        from: usize,
    },
    /// A unit of `product` left the line from `machine` (production rose by one).
    Produced {
        product: usize,
        machine: usize,
    },
    /// `robot`'s task at `machine` ended: it is free there.
    TaskEnd {
        robot: usize,
        machine: usize,
    },
    /// `machine`'s status (the metrics' busy, down, starved, blocked,
    /// waiting) is `status` from now on. Every machine's status at the start
    /// of the shift opens the trace.
    Status {
        machine: usize,
        status: MachineStatus,
    },
    /// The shift ended.
    End,
}

impl TraceKind {
    /// The `kind` field of the JSON form.
    pub fn name(&self) -> &'static str {
        match self {
            TraceKind::Order { .. } => "order",
            TraceKind::Failure { .. } => "failure",
            TraceKind::Repair { .. } => "repair",
            TraceKind::Decision { .. } => "decision",
            TraceKind::TravelStart { .. } => "travel_start",
            TraceKind::Arrival { .. } => "arrival",
            TraceKind::UnloadStart { .. } => "unload_start",
            TraceKind::UnloadEnd { .. } => "unload_end",
            TraceKind::LoadStart { .. } => "load_start",
            TraceKind::LoadEnd { .. } => "load_end",
            TraceKind::ProcessingStart { .. } => "processing_start",
            TraceKind::ProcessingEnd { .. } => "processing_end",
            TraceKind::IntoBuffer { .. } => "into_buffer",
            TraceKind::Produced { .. } => "produced",
            TraceKind::TaskEnd { .. } => "task_end",
            TraceKind::Status { .. } => "status",
            TraceKind::End => "end",
        }
    }
}

impl MachineStatus {
    /// The status's name in metrics and traces.
    pub fn name(self) -> &'static str {
        match self {
            MachineStatus::Busy => "busy",
            MachineStatus::Down => "down",
            MachineStatus::Starved => "starved",
            MachineStatus::Blocked => "blocked",
            MachineStatus::Waiting => "waiting",
        }
    }
}

/// A robot's name in traces, tables and JSON: `R1`, `R2`, ...
pub fn robot_name(robot: usize) -> String {
    format!("R{}", robot + 1)
}

/// A buffer's name: `B1` (in front of the second machine), `B2`, ...
pub fn buffer_name(buffer: usize) -> String {
    format!("B{}", buffer + 1)
}

impl TraceEvent {
    /// The event as one JSON object with names from `line`: `t` (seconds),
    /// `kind`, and the machines, robots, buffers and products involved, e.g.
    /// `{"t":75.0,"kind":"decision","epoch":3,"robot":"R1","action":5,"machine":"S2","load":"P3"}`.
    pub fn to_json(&self, line: &Line) -> Value {
        let m = |j: usize| Value::from(line.machines[j].name.as_str());
        let p = |l: usize| Value::from(line.products[l].name.as_str());
        let r = |r: usize| Value::from(robot_name(r));
        let mut o = Map::new();
        o.insert("t".into(), json!(self.time_s));
        o.insert("kind".into(), json!(self.kind.name()));
        let mut put = |k: &str, v: Value| {
            o.insert(k.into(), v);
        };
        match self.kind {
            TraceKind::Order { product } => put("product", p(product)),
            TraceKind::Failure { machine } | TraceKind::Repair { machine } => {
                put("machine", m(machine))
            }
            TraceKind::Decision {
                epoch,
                robot,
                action,
                machine,
                load,
            } => {
                put("epoch", json!(epoch));
                put("robot", r(robot));
                put("action", json!(action));
                put("machine", machine.map_or(Value::Null, m));
                put("load", load.map_or(Value::Null, p));
            }
            TraceKind::TravelStart { robot, from, to } => {
                put("robot", r(robot));
                put("from", m(from));
                put("to", m(to));
            }
            TraceKind::Arrival { robot, machine } | TraceKind::TaskEnd { robot, machine } => {
                put("robot", r(robot));
                put("machine", m(machine));
            }
            TraceKind::UnloadStart {
                machine,
                robot,
                product,
            }
            | TraceKind::UnloadEnd {
                machine,
                robot,
                product,
            }
            | TraceKind::LoadStart {
                machine,
                robot,
                product,
            }
            | TraceKind::LoadEnd {
                machine,
                robot,
                product,
            } => {
                put("machine", m(machine));
                put("robot", r(robot));
                put("product", p(product));
            }
            TraceKind::ProcessingStart { machine, product }
            | TraceKind::ProcessingEnd { machine, product } => {
                put("machine", m(machine));
                put("product", p(product));
            }
            TraceKind::IntoBuffer {
                buffer,
                product,
                from,
            } => {
                put("buffer", json!(buffer_name(buffer)));
                put("product", p(product));
                put("from", m(from));
            }
            TraceKind::Produced { product, machine } => {
                put("product", p(product));
                put("machine", m(machine));
            }
            TraceKind::Status { machine, status } => {
                put("machine", m(machine));
                put("status", json!(status.name()));
            }
            TraceKind::End => {}
        }
        Value::Object(o)
    }
}

impl super::Sim {
    /// Forget the events recorded so far and go on recording (a consumer
    /// that takes them call by call, e.g. the C ABI's trace callback, keeps
    /// the recording from growing over the episode).
    pub fn clear_trace(&mut self) {
        if let Some(rec) = self.trace.0.as_deref_mut() {
            rec.events.clear();
        }
    }
}

/// Where a simulator records its trace. Cloning gives an empty slot: a copy
/// of a simulator (a planner's lookahead) does not record.
#[derive(Debug, Default)]
pub(crate) struct Recorder(pub(crate) Option<Box<Recording>>);

/// The events so far and the machine statuses they last recorded.
#[derive(Debug, Default)]
pub(crate) struct Recording {
    pub(crate) events: Vec<TraceEvent>,
    pub(crate) status: Vec<MachineStatus>,
}

impl Clone for Recorder {
    fn clone(&self) -> Self {
        Recorder(None)
    }
}
