//! The action index layout of spec section 3: for machine `j` (0-based) and
//! `L` product types, `j * (L + 1) + l` = unload if needed, then load type `l`;
//! `j * (L + 1) + L` = unload only; `M * (L + 1)` = wait.

use super::plant::PlantState;
use crate::line::Line;

/// A decoded action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Serve machine `machine`: unload it if it holds a finished part, then
    /// load a part of type `load` when given.
    Task { machine: usize, load: Option<usize> },
    /// Do nothing until the next event.
    Wait,
}

impl Action {
    /// Decode an index; `None` when it is out of range.
    pub fn decode(line: &Line, index: usize) -> Option<Action> {
        let lp1 = line.n_products() + 1;
        let wait = line.n_actions() - 1;
        if index == wait {
            Some(Action::Wait)
        } else if index < wait {
            let (machine, k) = (index / lp1, index % lp1);
            Some(Action::Task {
                machine,
                load: (k < line.n_products()).then_some(k),
            })
        } else {
            None
        }
    }

    /// The index of this action.
    pub fn encode(self, line: &Line) -> usize {
        let lp1 = line.n_products() + 1;
        match self {
            Action::Wait => line.n_actions() - 1,
            Action::Task { machine, load } => machine * lp1 + load.unwrap_or(line.n_products()),
        }
    }
}

/// Why a task is infeasible in `state`, or `None` when it is feasible.
pub fn infeasibility(
    line: &Line,
    state: &PlantState<'_>,
    robot: usize,
    action: Action,
) -> Option<&'static str> {
    let (j, load) = match action {
        Action::Wait => return None,
        Action::Task { machine, load } => (machine, load),
    };
    if state.robot_busy[robot] == 1 {
        return Some("the robot is busy with a task");
    }
    let ms = &state.machines[j];
    if ms.up == 0 {
        return Some("the machine is down");
    }
    if ms.assigned == 1 {
        return Some("another robot is assigned to the machine");
    }
    if ms.product >= 0 && ms.finished == 0 {
        return Some("the machine is processing a part");
    }
    if ms.finished == 1 && !state.can_unload(line, j) {
        return Some("the finished part's destination buffer has no free slot");
    }
    match load {
        None if ms.finished == 0 => Some("unload only, but the machine holds no finished part"),
        None => None,
        Some(l) if !line.routed(l, j) => Some("the product type is not routed through the machine"),
        Some(l) if !state.can_load(line, j, l) => {
            Some("no unclaimed part of that type in the upstream buffer")
        }
        Some(_) => None,
    }
}

/// Write the action mask of `robot` into `out` (length `A`): true where
/// feasible. Wait is always feasible. No allocation.
pub fn action_mask(line: &Line, state: &PlantState<'_>, robot: usize, out: &mut [bool]) {
    let lp1 = line.n_products() + 1;
    out.fill(false);
    out[line.n_actions() - 1] = true;
    if state.robot_busy[robot] == 1 {
        return;
    }
    for j in 0..line.n_machines() {
        machine_mask_row(line, state, j, &mut out[j * lp1..(j + 1) * lp1]);
    }
}

/// Write the mask row of machine `j` (`L + 1` entries: load each type, then
/// unload only) for an idle robot into `row`, which must be all false.
#[inline]
pub fn machine_mask_row(line: &Line, state: &PlantState<'_>, j: usize, row: &mut [bool]) {
    if !state.ready(j) {
        return;
    }
    let n_l = line.n_products();
    let finished = state.machines[j].finished == 1;
    if finished && !state.can_unload(line, j) {
        return;
    }
    for (l, slot) in row.iter_mut().enumerate().take(n_l) {
        *slot = state.can_load(line, j, l);
    }
    row[n_l] = finished;
}
