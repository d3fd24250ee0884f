//! Dynamic para-SDMs: the feedback law, the closed-loop simulator, the prescribed motions and
//! the frame-by-frame re-annealing reference.

pub mod frame_by_frame;
pub mod law;
pub mod motion;
pub mod simulate;

pub use simulate::{
    simulate, simulate_constrained, Frame, Integrator, Simulation, SimulationSettings, StepRecord,
    Stop,
};
