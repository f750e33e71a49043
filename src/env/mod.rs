//! What a decision sees: the plant state, observation layouts, the global
//! state and demand input of the critics, the action codec and masks, and the
//! reward of Eq. 6.

mod action;
mod obs;
mod plant;

pub use action::{action_mask, infeasibility, machine_mask_row, Action};
pub use obs::{
    demand_input, demand_len, global_state, observe, reward, scaled_backlog, state_len, ObsLayout,
};
pub use plant::{MachineState, PlantBuf, PlantState};
