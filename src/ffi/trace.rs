//! The event trace through the C ABI: a callback a sim calls with every
//! event, in order, as `fms_sim_reset`, `fms_sim_act`, `fms_sim_act_epoch`
//! and `fms_sim_advance` produce them (the same events as `Sim::trace` and
//! `fmsched simulate --trace`).

use super::{ffi_boundary, req_mut, FmsSim, FmsStatus};
use crate::sim::{TraceEvent, TraceKind};
use std::ffi::{c_char, c_void, CStr};

/// `FmsTraceEvent.kind`; `fms_trace_kind_name` gives the name the JSON
/// trace of `fmsched simulate --trace` uses. New kinds may be appended.
#[repr(C)]
#[allow(non_camel_case_types)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmsTraceKind {
    /// A unit of `product` was ordered.
    FMS_TRACE_ORDER = 0,
    /// `machine` went down.
    FMS_TRACE_FAILURE = 1,
    /// `machine` was repaired.
    FMS_TRACE_REPAIR = 2,
    /// `robot` was given `action` at decision epoch `epoch`: serve
    /// `machine` and load `product` (-1: unload only), or wait (`machine`
    /// -1).
    FMS_TRACE_DECISION = 3,
    /// `robot` left machine `from` for machine `to`.
    FMS_TRACE_TRAVEL_START = 4,
    /// `robot` arrived at `machine`.
    FMS_TRACE_ARRIVAL = 5,
    /// `robot` began unloading `product` from `machine`.
    FMS_TRACE_UNLOAD_START = 6,
    FMS_TRACE_UNLOAD_END = 7,
    /// `robot` began loading `product` onto `machine`.
    FMS_TRACE_LOAD_START = 8,
    FMS_TRACE_LOAD_END = 9,
    /// `machine` began processing `product`.
    FMS_TRACE_PROCESSING_START = 10,
    FMS_TRACE_PROCESSING_END = 11,
    /// A part of `product` unloaded from machine `from` entered `buffer`.
    FMS_TRACE_INTO_BUFFER = 12,
    /// A unit of `product` left the line from `machine`.
    FMS_TRACE_PRODUCED = 13,
    /// `robot`'s task at `machine` ended.
    FMS_TRACE_TASK_END = 14,
    /// `machine`'s status is `status` from now on (0 busy, 1 down, 2
    /// starved, 3 blocked, 4 waiting; the metrics' time shares).
    FMS_TRACE_STATUS = 15,
    /// The shift ended.
    FMS_TRACE_END = 16,
}

/// One event, as the trace callback receives it (valid during the call
/// only). Growable, written by the library: read only the fields within
/// `struct_size`. Indices are 0-based (machines and products in the line's
/// order, buffer `b` in front of machine `b + 1`); a field the kind does
/// not have is -1 (`epoch`: 0).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FmsTraceEvent {
    /// `sizeof(FmsTraceEvent)` of the library.
    pub struct_size: usize,
    /// Seconds since the shift began.
    pub time_s: f64,
    /// An `FmsTraceKind`.
    pub kind: u32,
    pub machine: i32,
    pub robot: i32,
    pub product: i32,
    pub buffer: i32,
    /// Travel: the machine left; into_buffer: the machine unloaded.
    pub from: i32,
    /// Travel: the machine headed for.
    pub to: i32,
    /// Decision: the action index (`FmsLineInfo.n_actions` - 1 is wait).
    pub action: i32,
    /// Status: the machine's new status.
    pub status: i32,
    /// Decision: the epoch, counted from 0 over the episode.
    pub epoch: u64,
}

/// The trace callback: `user_data` as given to `fms_sim_set_trace`, and
/// the event. It must not call functions on the same sim.
pub type FmsTraceFn =
    Option<unsafe extern "C" fn(user_data: *mut c_void, event: *const FmsTraceEvent)>;

/// Where a sim sends its events.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TraceSink {
    callback: unsafe extern "C" fn(*mut c_void, *const FmsTraceEvent),
    user_data: usize,
}

impl FmsTraceEvent {
    pub(crate) fn of(e: &TraceEvent) -> FmsTraceEvent {
        let i = |x: usize| x as i32;
        let mut v = FmsTraceEvent {
            struct_size: std::mem::size_of::<FmsTraceEvent>(),
            time_s: e.time_s,
            kind: 0,
            machine: -1,
            robot: -1,
            product: -1,
            buffer: -1,
            from: -1,
            to: -1,
            action: -1,
            status: -1,
            epoch: 0,
        };
        use FmsTraceKind as K;
        let kind = match e.kind {
            TraceKind::Order { product } => {
                v.product = i(product);
                K::FMS_TRACE_ORDER
            }
            TraceKind::Failure { machine } => {
                v.machine = i(machine);
                K::FMS_TRACE_FAILURE
            }
            TraceKind::Repair { machine } => {
                v.machine = i(machine);
                K::FMS_TRACE_REPAIR
            }
            TraceKind::Decision {
                epoch,
                robot,
                action,
                machine,
                load,
            } => {
                v.epoch = epoch;
                v.robot = i(robot);
                v.action = i(action);
                v.machine = machine.map_or(-1, i);
                v.product = load.map_or(-1, i);
                K::FMS_TRACE_DECISION
            }
            TraceKind::TravelStart { robot, from, to } => {
                (v.robot, v.from, v.to) = (i(robot), i(from), i(to));
                K::FMS_TRACE_TRAVEL_START
            }
            TraceKind::Arrival { robot, machine } => {
                (v.robot, v.machine) = (i(robot), i(machine));
                K::FMS_TRACE_ARRIVAL
            }
            TraceKind::UnloadStart {
                machine,
                robot,
                product,
            } => {
                (v.machine, v.robot, v.product) = (i(machine), i(robot), i(product));
                K::FMS_TRACE_UNLOAD_START
            }
            TraceKind::UnloadEnd {
                machine,
                robot,
                product,
            } => {
                (v.machine, v.robot, v.product) = (i(machine), i(robot), i(product));
                K::FMS_TRACE_UNLOAD_END
            }
            TraceKind::LoadStart {
                machine,
                robot,
                product,
            } => {
                (v.machine, v.robot, v.product) = (i(machine), i(robot), i(product));
                K::FMS_TRACE_LOAD_START
            }
            TraceKind::LoadEnd {
                machine,
                robot,
                product,
            } => {
                (v.machine, v.robot, v.product) = (i(machine), i(robot), i(product));
                K::FMS_TRACE_LOAD_END
            }
            TraceKind::ProcessingStart { machine, product } => {
                (v.machine, v.product) = (i(machine), i(product));
                K::FMS_TRACE_PROCESSING_START
            }
            TraceKind::ProcessingEnd { machine, product } => {
                (v.machine, v.product) = (i(machine), i(product));
                K::FMS_TRACE_PROCESSING_END
            }
            TraceKind::IntoBuffer {
                buffer,
                product,
                from,
            } => {
                (v.buffer, v.product, v.from) = (i(buffer), i(product), i(from));
                K::FMS_TRACE_INTO_BUFFER
            }
            TraceKind::Produced { product, machine } => {
                (v.product, v.machine) = (i(product), i(machine));
                K::FMS_TRACE_PRODUCED
            }
            TraceKind::TaskEnd { robot, machine } => {
                (v.robot, v.machine) = (i(robot), i(machine));
                K::FMS_TRACE_TASK_END
            }
            TraceKind::Status { machine, status } => {
                (v.machine, v.status) = (i(machine), status as i32);
                K::FMS_TRACE_STATUS
            }
            TraceKind::End => K::FMS_TRACE_END,
        };
        v.kind = kind as u32;
        v
    }
}

impl FmsSim {
    /// Send the events recorded since the last delivery to the callback,
    /// in order, and forget them (so the recording never grows beyond one
    /// call's events).
    pub(crate) fn deliver_trace(&mut self) {
        let Some(sink) = self.trace_sink else {
            return;
        };
        for e in self.sim.trace() {
            let ev = FmsTraceEvent::of(e);
            // SAFETY: the caller's callback, with its own `user_data` and a
            // pointer valid during the call.
            unsafe { (sink.callback)(sink.user_data as *mut c_void, &ev) };
        }
        self.sim.clear_trace();
    }
}

/// Call `callback(user_data, &event)` with every event of `sim` from now
/// on, in order, during the call that produces it (`fms_sim_reset`,
/// `fms_sim_act`, `fms_sim_act_epoch`, `fms_sim_advance`): orders,
/// failures, repairs, decisions, travel, unload/load/processing starts and
/// ends, parts into buffers, units produced, tasks ended, machine statuses
/// and the end of the shift (`FmsTraceEvent`), the events `fmsched simulate
/// --trace` writes. For a whole episode set it, then `fms_sim_reset`: the
/// trace opens with every machine's status at time 0. NULL turns tracing
/// off. Tracing never changes the episode; the library keeps no events
/// beyond one call's. The callback runs on the thread of the call and must
/// not call functions on this sim.
#[no_mangle]
pub unsafe extern "C" fn fms_sim_set_trace(
    sim: *mut FmsSim,
    callback: FmsTraceFn,
    user_data: *mut c_void,
) -> FmsStatus {
    ffi_boundary!("fms_sim_set_trace", {
        // SAFETY: the caller passes NULL or a live sim used by no one else.
        let s = unsafe { req_mut(sim, "sim") }?;
        s.trace_sink = callback.map(|callback| TraceSink {
            callback,
            user_data: user_data as usize,
        });
        s.sim.record_trace(s.trace_sink.is_some());
        Ok(())
    })
}

/// The name of a trace kind as the JSON trace spells it (`"order"`,
/// `"decision"`, `"travel_start"`, ...); `"unknown"` for a number that is
/// not a kind. Static; never free it. Thread-safe.
#[no_mangle]
pub extern "C" fn fms_trace_kind_name(kind: u32) -> *const c_char {
    let s: &CStr = match kind {
        0 => c"order",
        1 => c"failure",
        2 => c"repair",
        3 => c"decision",
        4 => c"travel_start",
        5 => c"arrival",
        6 => c"unload_start",
        7 => c"unload_end",
        8 => c"load_start",
        9 => c"load_end",
        10 => c"processing_start",
        11 => c"processing_end",
        12 => c"into_buffer",
        13 => c"produced",
        14 => c"task_end",
        15 => c"status",
        16 => c"end",
        _ => c"unknown",
    };
    s.as_ptr()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::MachineStatus;

    #[test]
    fn kind_names_are_the_json_names() {
        let kinds = [
            TraceKind::Order { product: 1 },
            TraceKind::Failure { machine: 2 },
            TraceKind::Repair { machine: 2 },
            TraceKind::Decision {
                epoch: 4,
                robot: 1,
                action: 7,
                machine: None,
                load: None,
            },
            TraceKind::TravelStart {
                robot: 0,
                from: 0,
                to: 3,
            },
            TraceKind::Arrival {
                robot: 0,
                machine: 3,
            },
            TraceKind::UnloadStart {
                machine: 1,
                robot: 0,
                product: 2,
            },
            TraceKind::UnloadEnd {
                machine: 1,
                robot: 0,
                product: 2,
            },
            TraceKind::LoadStart {
                machine: 1,
                robot: 0,
                product: 2,
            },
            TraceKind::LoadEnd {
                machine: 1,
                robot: 0,
                product: 2,
            },
            TraceKind::ProcessingStart {
                machine: 1,
                product: 2,
            },
            TraceKind::ProcessingEnd {
                machine: 1,
                product: 2,
            },
            TraceKind::IntoBuffer {
                buffer: 0,
                product: 2,
                from: 0,
            },
            TraceKind::Produced {
                product: 2,
                machine: 3,
            },
            TraceKind::TaskEnd {
                robot: 1,
                machine: 3,
            },
            TraceKind::Status {
                machine: 3,
                status: MachineStatus::Blocked,
            },
            TraceKind::End,
        ];
        for (k, kind) in kinds.iter().enumerate() {
            let e = FmsTraceEvent::of(&TraceEvent {
                time_s: 1.5,
                kind: *kind,
            });
            assert_eq!(e.kind, k as u32);
            // SAFETY: a static NUL-terminated string.
            let name = unsafe { CStr::from_ptr(fms_trace_kind_name(e.kind)) };
            assert_eq!(name.to_str().unwrap(), kind.name());
        }
        // SAFETY: as above.
        let unknown = unsafe { CStr::from_ptr(fms_trace_kind_name(17)) };
        assert_eq!(unknown.to_str().unwrap(), "unknown");
        let s = FmsTraceEvent::of(&TraceEvent {
            time_s: 0.0,
            kind: kinds[15],
        });
        assert_eq!((s.machine, s.status, s.robot), (3, 3, -1));
    }
}
