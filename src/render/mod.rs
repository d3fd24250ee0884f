//! Pictures of solutions and runs: SVG panels of networks and the 𝒱(t) plot.

pub mod svg;
