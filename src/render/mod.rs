//! Pictures of solutions and runs: SVG panels of networks and the 𝒱(t) plot ([`svg`]), and an
//! animated, self-contained HTML viewer of simulations and annealing paths ([`html`], playing
//! an [`animation::Animation`] read from a report).

pub mod animation;
pub mod html;
pub mod svg;
